//! nuScenes-lidarseg's mIoU as `nuscenes.eval.lidarseg` computes it (`ConfusionMatrix`,
//! `LidarSegEval.evaluate`): one 17 × 17 confusion matrix over every point of the split (rows ground
//! truth, columns prediction), the ignore row and column zeroed, IoU = TP / (TP + FP + FN) per class
//! with the union cast to float32 as the devkit does, mIoU the NaN-skipping mean over the classes (a
//! class with neither ground truth nor predictions is NaN and left out, ignore always is), and the
//! frequency-weighted IoU weighting each IoU by the class's ground-truth point count.
use crate::eval::numpy;
use ghostpoint_formats::data::classes::{LIDARSEG_CLASSES, LIDARSEG_IGNORE};
use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};

/// Number of challenge classes including ignore.
pub const N: usize = LIDARSEG_CLASSES.len();

/// The split's confusion matrix: `cm[gt][pred]` point counts.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfusionMatrix {
    pub cm: [[u64; N]; N],
}

impl Default for ConfusionMatrix {
    fn default() -> Self {
        Self { cm: [[0; N]; N] }
    }
}

impl ConfusionMatrix {
    /// Adds one point cloud: `gt` challenge classes 0–16, `pred` 1–16 (checked by the caller; see
    /// [`super::files`]). Both have one entry a point.
    pub fn update(&mut self, gt: &[u8], pred: &[u8]) {
        debug_assert_eq!(gt.len(), pred.len());
        for (&g, &p) in gt.iter().zip(pred) {
            self.cm[g as usize][p as usize] += 1;
        }
        let ig = LIDARSEG_IGNORE as usize;
        for i in 0..N {
            self.cm[ig][i] = 0;
            self.cm[i][ig] = 0;
        }
    }

    /// `get_per_class_iou`: intersection / float32(union); NaN where the union is 0.
    pub fn per_class_iou(&self) -> [f64; N] {
        let mut iou = [0.0; N];
        for (c, v) in iou.iter_mut().enumerate() {
            let inter = self.cm[c][c];
            let gt: u64 = self.cm[c].iter().sum();
            let pred: u64 = self.cm.iter().map(|row| row[c]).sum();
            let union = (gt + pred - inter) as f32;
            *v = inter as f64 / union as f64;
        }
        iou
    }

    pub fn metrics(&self) -> LidarsegMetrics {
        let iou = self.per_class_iou();
        let per_class_points: Vec<u64> = self.cm.iter().map(|row| row.iter().sum()).collect();
        let total: u64 = per_class_points.iter().sum();
        let weighted: Vec<f64> =
            per_class_points.iter().zip(&iou).map(|(&n, &i)| if i.is_nan() { 0.0 } else { n as f64 * i }).collect();
        LidarsegMetrics { iou_per_class: iou, miou: numpy::nanmean(&iou), freq_weighted_iou: numpy::sum(&weighted) / total as f64 }
    }
}

/// `lidarseg_metrics.json`: the dict `LidarSegEval.evaluate` returns, in its key order, NaN as null.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarsegMetrics {
    /// By challenge class index (0 = ignore).
    pub iou_per_class: [f64; N],
    pub miou: f64,
    pub freq_weighted_iou: f64,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

impl Serialize for LidarsegMetrics {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        struct PerClass<'a>(&'a [f64; N]);
        impl Serialize for PerClass<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut m = s.serialize_map(Some(N))?;
                for (name, v) in LIDARSEG_CLASSES.iter().zip(self.0) {
                    m.serialize_entry(name, &finite(*v))?;
                }
                m.end()
            }
        }
        let mut m = s.serialize_map(Some(3))?;
        m.serialize_entry("iou_per_class", &PerClass(&self.iou_per_class))?;
        m.serialize_entry("miou", &finite(self.miou))?;
        m.serialize_entry("freq_weighted_iou", &finite(self.freq_weighted_iou))?;
        m.end()
    }
}
