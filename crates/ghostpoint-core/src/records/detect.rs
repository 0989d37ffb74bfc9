//! The rows of a probe / finetune run: `metrics.jsonl` (one per optimizer step) and `val.jsonl` (one
//! per validation), written by the detection job and read by `report` and `viz curves`.
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One optimizer step of a detection run (`metrics.jsonl`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DetectRow {
    pub step: u64,
    pub epoch: u64,
    pub lr: f64,
    #[serde(rename = "loss.total")]
    pub loss_total: f64,
    /// Focal heatmap term (summed over the head groups).
    #[serde(rename = "loss.heatmap")]
    pub loss_heatmap: f64,
    /// L1 box-regression term (weighted, summed over the head groups).
    #[serde(rename = "loss.bbox")]
    pub loss_bbox: f64,
    pub grad_norm: f64,
    /// Scans in the step's batch (after bad scans were skipped).
    pub scans: usize,
    /// Ground-truth boxes pasted by GT sampling.
    pub gt_pasted: usize,
    /// Bad scans skipped so far in this invocation.
    pub skipped_scans: usize,
    #[serde(rename = "time.load_ms")]
    pub load_ms: f64,
    /// Forward + backward of the step.
    #[serde(rename = "time.step_ms")]
    pub step_ms: f64,
    #[serde(rename = "time.encoder_ms")]
    pub encoder_ms: f64,
    #[serde(rename = "time.bev_head_ms")]
    pub bev_head_ms: f64,
    #[serde(rename = "time.backward_ms")]
    pub backward_ms: f64,
}

impl DetectRow {
    /// (name, value) of the loss terms, the total first (for plots).
    pub fn losses(&self) -> [(&'static str, f64); 3] {
        [("total", self.loss_total), ("heatmap", self.loss_heatmap), ("bbox", self.loss_bbox)]
    }

    /// (name, ms) of the timed parts (for plots).
    pub fn times(&self) -> [(&'static str, f64); 5] {
        [
            ("load_ms", self.load_ms),
            ("step_ms", self.step_ms),
            ("encoder_ms", self.encoder_ms),
            ("bev_head_ms", self.bev_head_ms),
            ("backward_ms", self.backward_ms),
        ]
    }
}

/// One optimizer step of an extent probe (`probe --task extent`, `metrics.jsonl`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ExtentRow {
    pub step: u64,
    pub epoch: u64,
    pub lr: f64,
    /// Binary cross-entropy over every cell and class.
    #[serde(rename = "loss.total")]
    pub loss_total: f64,
    pub grad_norm: f64,
    pub scans: usize,
    /// Share of (cell, class) targets that are inside a box.
    pub positive_share: f64,
    #[serde(rename = "time.load_ms")]
    pub load_ms: f64,
    #[serde(rename = "time.encoder_ms")]
    pub encoder_ms: f64,
    /// Forward + backward of the step.
    #[serde(rename = "time.step_ms")]
    pub step_ms: f64,
}

/// One validation of a detection run (`val.jsonl`): the official nuScenes or Waymo metrics of the
/// validation split at `step`. The fields of the other dataset are absent.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ValRow {
    pub step: u64,
    /// nuScenes mean AP over classes and distance thresholds.
    #[serde(rename = "mAP", skip_serializing_if = "Option::is_none")]
    pub map: Option<f64>,
    /// nuScenes detection score.
    #[serde(rename = "NDS", skip_serializing_if = "Option::is_none")]
    pub nds: Option<f64>,
    /// nuScenes car AP at the 2 m threshold (None when the config has no 2 m threshold).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub car_ap_2m: Option<f64>,
    /// nuScenes AP by class, averaged over the distance thresholds.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub class_ap: BTreeMap<String, f64>,
    /// Waymo mAP / mAPH over vehicle, pedestrian and cyclist at LEVEL_1 / LEVEL_2.
    #[serde(rename = "mAP_L1", skip_serializing_if = "Option::is_none")]
    pub map_l1: Option<f64>,
    #[serde(rename = "mAPH_L1", skip_serializing_if = "Option::is_none")]
    pub maph_l1: Option<f64>,
    #[serde(rename = "mAP_L2", skip_serializing_if = "Option::is_none")]
    pub map_l2: Option<f64>,
    #[serde(rename = "mAPH_L2", skip_serializing_if = "Option::is_none")]
    pub maph_l2: Option<f64>,
    /// Scans predicted.
    pub scans: usize,
    /// Seconds of the validation (prediction + evaluation).
    pub time_s: f64,
}

impl ValRow {
    /// (name, value) of the headline metrics present (for plots and tables).
    pub fn headline(&self) -> Vec<(&'static str, f64)> {
        [("mAP", self.map), ("NDS", self.nds), ("car_ap_2m", self.car_ap_2m), ("mAPH_L2", self.maph_l2)]
            .into_iter()
            .filter_map(|(k, v)| v.map(|v| (k, v)))
            .collect()
    }
}

/// The labelled training subset of a detection run (`label_subset.json`): max(1, round(f·N)) keyframes
/// chosen with the seed, so that a run's labels can be reproduced and compared across methods.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelSubset {
    pub fraction: f64,
    pub seed: u64,
    /// Training keyframes available.
    pub of: usize,
    pub count: usize,
    pub sample_tokens: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The keys users' scripts and the tests read, spelled as the detection job wrote them before the
    /// rows were typed; a Waymo row carries no nuScenes key and the other way round.
    #[test]
    fn keys_are_the_published_ones() {
        let r = DetectRow { step: 2, loss_total: 1.5, encoder_ms: 3.0, ..Default::default() };
        let v = serde_json::to_value(&r).unwrap();
        for k in [
            "step",
            "epoch",
            "lr",
            "loss.total",
            "loss.heatmap",
            "loss.bbox",
            "grad_norm",
            "scans",
            "gt_pasted",
            "skipped_scans",
            "time.load_ms",
            "time.step_ms",
            "time.encoder_ms",
            "time.bev_head_ms",
            "time.backward_ms",
        ] {
            assert!(v.get(k).is_some(), "row lacks {k}: {v}");
        }
        assert_eq!((v["loss.total"].as_f64(), v["time.encoder_ms"].as_f64()), (Some(1.5), Some(3.0)));
        let nus =
            ValRow { step: 4, map: Some(0.2), nds: Some(0.3), class_ap: [("car".to_string(), 0.5)].into(), ..Default::default() };
        let v = serde_json::to_value(&nus).unwrap();
        assert_eq!(v["mAP"], 0.2);
        assert_eq!(v["class_ap"]["car"], 0.5);
        assert!(v.get("mAPH_L2").is_none() && v.get("car_ap_2m").is_none());
        // A row of the untyped writer (nulls where a metric was missing) reads.
        let old: ValRow =
            serde_json::from_str(r#"{"mAP":0.1,"NDS":0.2,"car_ap_2m":null,"class_ap":{},"scans":3,"time_s":1.0,"step":2}"#)
                .unwrap();
        assert_eq!((old.step, old.map, old.car_ap_2m, old.scans), (2, Some(0.1), None, 3));
        assert_eq!(old.headline(), vec![("mAP", 0.1), ("NDS", 0.2)]);
        let way: ValRow =
            serde_json::from_str(r#"{"mAP_L1":0.3,"mAPH_L1":0.2,"mAP_L2":0.25,"mAPH_L2":0.15,"scans":2,"time_s":0.5,"step":1}"#)
                .unwrap();
        assert_eq!((way.maph_l2, way.map), (Some(0.15), None));
    }
}

/// One optimizer step of a segmentation probe or fine-tune (`--task semseg`, `metrics.jsonl`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SegRow {
    pub step: u64,
    pub epoch: u64,
    pub lr: f64,
    #[serde(rename = "loss.total")]
    pub loss_total: f64,
    #[serde(rename = "loss.ce")]
    pub loss_ce: f64,
    #[serde(rename = "loss.lovasz")]
    pub loss_lovasz: f64,
    /// Panoptic: mean L1 of the thing points' centre offsets (before its weight).
    #[serde(rename = "loss.offset", skip_serializing_if = "Option::is_none")]
    pub loss_offset: Option<f64>,
    pub grad_norm: f64,
    pub scans: usize,
    /// Grid-sampled points with a label other than ignore.
    pub labelled_points: usize,
    /// Share of those the head classifies right (argmax).
    pub accuracy: f64,
    #[serde(rename = "time.load_ms")]
    pub load_ms: f64,
    #[serde(rename = "time.encoder_ms")]
    pub encoder_ms: f64,
    #[serde(rename = "time.step_ms")]
    pub step_ms: f64,
}
