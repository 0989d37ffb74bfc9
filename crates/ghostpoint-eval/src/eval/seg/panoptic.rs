//! Panoptic nuScenes' PQ / SQ / RQ and mIoU as `nuscenes.eval.panoptic` computes them (its
//! `PanopticEval`, from the SemanticKITTI API, with `min_points = 15`, ignore = [0], and
//! `NuScenesPanopticEval.wrap_result_segmentation`):
//!
//! * A point's ground truth is its 16-class label (the fine class of `panoptic // 1000` merged) and
//!   its *segment* the whole panoptic value (`fine class × 1000 + instance`); a prediction's class is
//!   `value // 1000` and its segment the value. Stuff is therefore one segment a class and scan (its
//!   instance is 0), and so are predicted things whose instance is 0.
//! * Points whose ground truth is ignore are dropped before matching. In each class, a predicted and a
//!   ground-truth segment match when their IoU over the class's points exceeds 0.5 (unique by
//!   construction); matched pairs are TP and add their IoU. Unmatched segments count as FN / FP only if
//!   they have at least `min_points` points: small ones are neither matched nor penalised.
//! * SQ = ΣIoU / TP, RQ = TP / (TP + FP/2 + FN/2), PQ = SQ · RQ per class (0 where the denominator is 0,
//!   through the devkit's ε = 1e-15); the means run over the 16 classes, empty ones included as 0.
//! * mIoU comes from a (pred × gt) confusion matrix over every point, the ignore *ground-truth* column
//!   zeroed (a prediction of ignore on a labelled point still counts as that class's FN); an empty
//!   class has IoU 0 and is in the mean (unlike lidarseg's NaN-skipping mIoU).
//! * PQ† averages PQ over the 10 things and IoU over the 6 stuff classes.
use super::lidarseg::N;
use crate::eval::numpy;
use ghostpoint_formats::data::classes::{lidarseg_is_thing, LIDARSEG_CLASSES, LIDARSEG_IGNORE};
use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};
use std::collections::{HashMap, HashSet};

/// The devkit's default `--min_inst_points`.
pub const MIN_INST_POINTS: u64 = 15;
const EPS: f64 = 1e-15;

/// Running sums of `PanopticEval` over the split.
#[derive(Debug, Clone)]
pub struct PanopticAccumulator {
    pub min_points: u64,
    /// `conf[pred][gt]` point counts over every point.
    pub conf: [[u64; N]; N],
    pub tp: [u64; N],
    pub fp: [u64; N],
    pub fn_: [u64; N],
    pub iou_sum: [f64; N],
}

/// One scan: per point the 16-class ground truth, the ground-truth segment (the panoptic value), the
/// predicted class and the predicted segment (the predicted value).
pub struct PanopticScan<'a> {
    pub gt_class: &'a [u8],
    pub gt_segment: &'a [u32],
    pub pred_class: &'a [u8],
    pub pred_segment: &'a [u32],
}

#[derive(Default)]
struct Areas {
    pred: HashMap<u32, u64>,
    gt: HashMap<u32, u64>,
    both: HashMap<(u32, u32), u64>,
}

impl PanopticAccumulator {
    pub fn new(min_points: u64) -> Self {
        Self { min_points, conf: [[0; N]; N], tp: [0; N], fp: [0; N], fn_: [0; N], iou_sum: [0.0; N] }
    }

    /// `PanopticEval.addBatch`.
    pub fn add(&mut self, scan: &PanopticScan) {
        for (&p, &g) in scan.pred_class.iter().zip(scan.gt_class) {
            self.conf[p as usize][g as usize] += 1;
        }
        // Segment areas and intersections per class, over the points whose ground truth is not ignore.
        let mut areas: Vec<Areas> = (0..N).map(|_| Areas::default()).collect();
        for i in 0..scan.gt_class.len() {
            let (g, p) = (scan.gt_class[i], scan.pred_class[i]);
            if g == LIDARSEG_IGNORE {
                continue;
            }
            let (gs, ps) = (scan.gt_segment[i], scan.pred_segment[i]);
            *areas[g as usize].gt.entry(gs).or_default() += 1;
            *areas[p as usize].pred.entry(ps).or_default() += 1;
            if g == p {
                *areas[g as usize].both.entry((gs, ps)).or_default() += 1;
            }
        }
        for (cl, a) in areas.iter().enumerate().skip(1) {
            self.add_class(cl, a);
        }
    }

    fn add_class(&mut self, cl: usize, a: &Areas) {
        // The devkit sums the matched IoUs in (gt, pred) order.
        let mut pairs: Vec<(&(u32, u32), &u64)> = a.both.iter().collect();
        pairs.sort_unstable_by_key(|(k, _)| **k);
        let (mut matched_gt, mut matched_pred) = (HashSet::new(), HashSet::new());
        let mut ious = Vec::new();
        for (&(gs, ps), &inter) in pairs {
            let union = a.gt[&gs] + a.pred[&ps] - inter;
            let iou = inter as f64 / union as f64;
            if iou > 0.5 {
                ious.push(iou);
                matched_gt.insert(gs);
                matched_pred.insert(ps);
            }
        }
        self.tp[cl] += ious.len() as u64;
        self.iou_sum[cl] += numpy::sum(&ious);
        let unmatched = |m: &HashMap<u32, u64>, matched: &HashSet<u32>| {
            m.iter().filter(|(id, &n)| n >= self.min_points && !matched.contains(id)).count() as u64
        };
        self.fn_[cl] += unmatched(&a.gt, &matched_gt);
        self.fp[cl] += unmatched(&a.pred, &matched_pred);
    }

    /// `getPQ`, `getSemIoU` and the PQ† of `wrap_result_segmentation`.
    pub fn metrics(&self) -> PanopticMetrics {
        let mut classes = Vec::with_capacity(N);
        for c in 0..N {
            let tp = self.tp[c] as f64;
            let sq = self.iou_sum[c] / tp.max(EPS);
            let rq = tp / (tp + 0.5 * self.fp[c] as f64 + 0.5 * self.fn_[c] as f64).max(EPS);
            classes.push(ClassPanoptic { pq: sq * rq, sq, rq, iou: self.sem_iou(c) });
        }
        let dagger: Vec<f64> =
            (1..N).map(|c| if lidarseg_is_thing(c as u8) { classes[c].pq } else { classes[c].iou }).collect();
        let all = PanopticAll { means: GroupMeans::of(&classes[1..]), pq_dagger: numpy::mean(&dagger) };
        PanopticMetrics { all, classes }
    }

    /// `getSemIoU` for one class: TP / max(TP + FP + FN, ε) with the ignore ground-truth column zeroed.
    fn sem_iou(&self, c: usize) -> f64 {
        let ig = LIDARSEG_IGNORE as usize;
        let tp = if c == ig { 0 } else { self.conf[c][c] };
        let row: u64 = (0..N).filter(|&g| g != ig).map(|g| self.conf[c][g]).sum();
        let col: u64 = if c == ig { 0 } else { (0..N).map(|p| self.conf[p][c]).sum() };
        let (fp, fn_) = (row - tp, col - tp);
        tp as f64 / ((tp + fp + fn_) as f64).max(EPS)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassPanoptic {
    #[serde(rename = "PQ")]
    pub pq: f64,
    #[serde(rename = "SQ")]
    pub sq: f64,
    #[serde(rename = "RQ")]
    pub rq: f64,
    #[serde(rename = "IoU")]
    pub iou: f64,
}

/// The devkit's `all`: the means over the 16 classes and PQ†.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PanopticAll {
    #[serde(flatten)]
    pub means: GroupMeans,
    #[serde(rename = "PQ_dagger")]
    pub pq_dagger: f64,
}

/// The devkit's segmentation result: `all` and one entry a class (0 = ignore), by class index.
#[derive(Debug, Clone, PartialEq)]
pub struct PanopticMetrics {
    pub all: PanopticAll,
    pub classes: Vec<ClassPanoptic>,
}

/// Means of PQ, SQ, RQ and IoU over a set of classes: all 16 (the devkit's `all`), or the things
/// (1–10) or stuff classes (11–16) (not written by the devkit).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GroupMeans {
    #[serde(rename = "PQ")]
    pub pq: f64,
    #[serde(rename = "SQ")]
    pub sq: f64,
    #[serde(rename = "RQ")]
    pub rq: f64,
    #[serde(rename = "mIoU")]
    pub miou: f64,
}

impl GroupMeans {
    fn of(members: &[ClassPanoptic]) -> GroupMeans {
        let mean = |f: fn(&ClassPanoptic) -> f64| numpy::mean(&members.iter().map(f).collect::<Vec<_>>());
        GroupMeans { pq: mean(|c| c.pq), sq: mean(|c| c.sq), rq: mean(|c| c.rq), miou: mean(|c| c.iou) }
    }
}

impl PanopticMetrics {
    pub fn group(&self, things: bool) -> GroupMeans {
        let members: Vec<ClassPanoptic> =
            (1..N).filter(|&c| lidarseg_is_thing(c as u8) == things).map(|c| self.classes[c]).collect();
        GroupMeans::of(&members)
    }

    /// `panoptic_metrics.json`: `{"segmentation": {"all": …, "<class>": …}}` in the key order of the
    /// devkit's `segmentation-result.json`, then our `things` / `stuff` means under `groups`.
    pub fn file(&self) -> PanopticFile<'_> {
        PanopticFile(self)
    }
}

/// See [`PanopticMetrics::file`].
pub struct PanopticFile<'a>(&'a PanopticMetrics);

impl Serialize for PanopticFile<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        struct Segmentation<'a>(&'a PanopticMetrics);
        impl Serialize for Segmentation<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut m = s.serialize_map(Some(N + 1))?;
                m.serialize_entry("all", &self.0.all)?;
                for (name, c) in LIDARSEG_CLASSES.iter().zip(&self.0.classes) {
                    m.serialize_entry(name, c)?;
                }
                m.end()
            }
        }
        #[derive(Serialize)]
        struct Groups {
            things: GroupMeans,
            stuff: GroupMeans,
        }
        let mut m = s.serialize_map(Some(2))?;
        m.serialize_entry("segmentation", &Segmentation(self.0))?;
        m.serialize_entry("groups", &Groups { things: self.0.group(true), stuff: self.0.group(false) })?;
        m.end()
    }
}
