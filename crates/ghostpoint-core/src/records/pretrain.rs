//! The pretraining metrics row (`metrics.jsonl`), one typed struct written by `pretrain` and read by
//! `report` and `viz curves`: loss terms, counters and spec checks, hallucination quality, timings.
//! The JSON keys are the ones users' scripts read (`loss.total`, `q.vis`, `halluc.*`, `time.*`, …);
//! optional terms (the cross-view ones) are written only by the methods that have them.
use serde::{Deserialize, Serialize};

/// Training phase of a step, as logged: the summary of the step's branches (`ssl::schedules::Branches`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Only the encoder Softmap loss.
    SoftmapOnly,
    /// Some branch is on with its gradients detached from the student encoder.
    Detached,
    /// Every branch that is on trains end to end.
    Joint,
}

/// The loss terms of one step (host values).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LossValues {
    #[serde(rename = "loss.total")]
    pub total: f64,
    #[serde(rename = "loss.sem_vis")]
    pub sem_vis: f64,
    #[serde(rename = "loss.geo_vis")]
    pub geo_vis: f64,
    /// DOS / PointINS cross-view terms (absent for GhostPoint, which distils within one view).
    #[serde(rename = "loss.sem_cross", skip_serializing_if = "Option::is_none")]
    pub sem_cross: Option<f64>,
    #[serde(rename = "loss.geo_cross", skip_serializing_if = "Option::is_none")]
    pub geo_cross: Option<f64>,
    #[serde(rename = "loss.sem_nvis")]
    pub sem_nvis: f64,
    #[serde(rename = "loss.geo_nvis")]
    pub geo_nvis: f64,
    /// "+Box regression" term (0 when off).
    #[serde(rename = "loss.box")]
    pub box_reg: f64,
}

impl LossValues {
    /// (name, value) of every term that is present, `loss.total` first (for plots and tables).
    pub fn terms(&self) -> Vec<(&'static str, f64)> {
        let mut v = vec![("total", self.total), ("sem_vis", self.sem_vis), ("geo_vis", self.geo_vis)];
        if let Some(x) = self.sem_cross {
            v.push(("sem_cross", x));
        }
        if let Some(x) = self.geo_cross {
            v.push(("geo_cross", x));
        }
        v.extend([("sem_nvis", self.sem_nvis), ("geo_nvis", self.geo_nvis), ("box", self.box_reg)]);
        v
    }
}

/// Sizes, counters and spec checks of one step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Counts {
    #[serde(rename = "q.vis")]
    pub q_vis: usize,
    #[serde(rename = "q.mask")]
    pub q_mask: usize,
    #[serde(rename = "q.unobs")]
    pub q_unobs: usize,
    pub n_instances: usize,
    /// Boxes fitted to pseudo-instances ("+Box regression").
    pub n_boxes: usize,
    /// Mean |N · row mass − 1| of the L_sem,vis Zipf-Sinkhorn plan.
    pub sinkhorn_err: f64,
    /// Teacher cells V^o and student cells V^vis of the step.
    pub n_o: usize,
    pub n_vis: usize,
    /// Fraction of V^vis cells whose most likely prototype is the same under the teacher's
    /// Zipf-Sinkhorn target and the student (rows of older builds: absent).
    pub top1_agreement: Option<f64>,
    /// Mean PIT-remapped offset magnitude (m) of the clustered voxels: the spec check of the
    /// LogNormal(μ, σ) unit (exp(μ + σ²/2) = 5.6 m at the paper's values if the unit is metres).
    pub mean_pit_magnitude: Option<f64>,
    /// Mean offset-target length ‖δ̃‖ (m) on V^vis and on Q_unobs.
    pub offset_target_len_vis: Option<f64>,
    pub offset_target_len_unobs: Option<f64>,
    /// Cross-view matches (DOS / PointINS).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cross_matched: Option<usize>,
}

/// Hallucination quality against ground-truth boxes (all None without boxes or Q_unobs).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Quality {
    /// Fraction of the sampled unobserved voxels (Q_unobs) whose centre lies in a ground-truth box.
    #[serde(rename = "halluc.unobs_in_box")]
    pub unobs_in_box: Option<f64>,
    /// Ground-truth objects compared (≥ 5 points and a pseudo-instance overlapping the box).
    #[serde(rename = "halluc.objects")]
    pub objects: Option<usize>,
    /// Mean BEV distance (m) from the centroid of an object's points to its box centre.
    #[serde(rename = "halluc.visible_centroid_err")]
    pub visible_centroid_err: Option<f64>,
    /// Mean BEV distance (m) from the centroid of the overlapping pseudo-instance plus its
    /// hallucinated (Q_unobs) voxels to the box centre.
    #[serde(rename = "halluc.halluc_centroid_err")]
    pub halluc_centroid_err: Option<f64>,
    /// Voxel-weighted purity of the pseudo-instances against the ground-truth boxes: Σ_i max_b
    /// |I_i ∩ B_b| / Σ_i |I_i| (voxels outside every box are impure). PointINS and GhostPoint alike.
    #[serde(rename = "halluc.instance_purity")]
    pub instance_purity: Option<f64>,
}

/// Milliseconds of the parts of one step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Timings {
    #[serde(rename = "time.load_ms")]
    pub load_ms: f64,
    #[serde(rename = "time.teacher_ms")]
    pub teacher_ms: f64,
    #[serde(rename = "time.student_ms")]
    pub student_ms: f64,
    #[serde(rename = "time.cluster_ms")]
    pub cluster_ms: f64,
    #[serde(rename = "time.sample_ms")]
    pub sample_ms: f64,
    #[serde(rename = "time.predictor_ms")]
    pub predictor_ms: f64,
    /// Measuring hallucination quality (a diagnostic).
    #[serde(rename = "time.quality_ms")]
    pub quality_ms: f64,
    #[serde(rename = "time.backward_ms")]
    pub backward_ms: f64,
}

impl Timings {
    /// (name, ms) of every part.
    pub fn parts(&self) -> [(&'static str, f64); 8] {
        [
            ("load_ms", self.load_ms),
            ("teacher_ms", self.teacher_ms),
            ("student_ms", self.student_ms),
            ("cluster_ms", self.cluster_ms),
            ("sample_ms", self.sample_ms),
            ("predictor_ms", self.predictor_ms),
            ("quality_ms", self.quality_ms),
            ("backward_ms", self.backward_ms),
        ]
    }

    /// The step's measured milliseconds (every part).
    pub fn total_ms(&self) -> f64 {
        self.parts().iter().map(|p| p.1).sum()
    }
}

/// One line of a pretraining run's `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainRow {
    pub step: u64,
    pub phase: Phase,
    pub lr: f64,
    pub momentum: f64,
    #[serde(default)]
    pub grad_norm: f64,
    #[serde(flatten)]
    pub losses: LossValues,
    #[serde(flatten)]
    pub counts: Counts,
    #[serde(flatten)]
    pub quality: Quality,
    #[serde(flatten)]
    pub timings: Timings,
}

impl PretrainRow {
    /// Parse one `metrics.jsonl` line (None: not a pretraining row).
    pub fn parse(line: &str) -> Option<PretrainRow> {
        serde_json::from_str(line).ok()
    }
}

/// Every pretraining row of a `metrics.jsonl` (blank lines skipped), or an error naming the line.
pub fn read_rows(path: &std::path::Path) -> crate::error::Result<Vec<PretrainRow>> {
    super::read_jsonl(path, "a pretraining metrics row")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row keeps today's keys (`ghostpoint report`, `viz curves` and users' scripts read them), reads
    /// rows written before the cross-view and spec-check fields existed, and omits the cross-view keys
    /// for methods without them.
    #[test]
    fn keys_are_stable_and_old_rows_read() {
        let row = PretrainRow {
            step: 3,
            phase: Phase::Joint,
            lr: 1e-4,
            momentum: 0.995,
            grad_norm: 1.5,
            losses: LossValues { total: 2.0, sem_vis: 1.0, ..Default::default() },
            counts: Counts { q_vis: 5, ..Default::default() },
            quality: Quality::default(),
            timings: Timings { teacher_ms: 10.0, backward_ms: 5.0, ..Default::default() },
        };
        let v = serde_json::to_value(&row).unwrap();
        for k in [
            "step", "phase", "lr", "momentum", "grad_norm", "loss.total", "loss.sem_vis", "loss.geo_vis", "loss.sem_nvis",
            "loss.geo_nvis", "loss.box", "q.vis", "q.mask", "q.unobs", "n_instances", "n_boxes", "sinkhorn_err",
            "halluc.unobs_in_box", "halluc.objects", "halluc.visible_centroid_err", "halluc.halluc_centroid_err",
            "time.load_ms", "time.teacher_ms", "time.student_ms", "time.cluster_ms", "time.sample_ms", "time.predictor_ms",
            "time.quality_ms", "time.backward_ms", "mean_pit_magnitude",
        ] {
            assert!(v.get(k).is_some(), "row lacks {k}: {v}");
        }
        assert!(v.get("loss.sem_cross").is_none() && v.get("cross_matched").is_none());
        assert_eq!(v["phase"], "joint");
        assert_eq!(row.timings.total_ms(), 15.0);
        // A row of the previous layout (no cross-view keys, no spec checks) reads.
        let old = r#"{"step":1,"phase":"softmap_only","lr":1e-5,"momentum":0.994,"loss.total":3.5,"loss.sem_vis":3.5,"loss.geo_vis":0.0,"loss.sem_nvis":0.0,"loss.geo_nvis":0.0,"loss.box":0.0,"n_boxes":0,"q.vis":0,"q.mask":0,"q.unobs":0,"n_instances":0,"sinkhorn_err":0.1,"grad_norm":2.0,"halluc.unobs_in_box":null,"halluc.objects":null,"time.load_ms":1.0,"time.teacher_ms":2.0}"#;
        let r = PretrainRow::parse(old).unwrap();
        assert_eq!((r.step, r.losses.total, r.losses.sem_cross, r.timings.teacher_ms), (1, 3.5, None, 2.0));
        let back: PretrainRow = serde_json::from_value(v).unwrap();
        assert_eq!(back, row);
        // A detection row is not a pretraining row.
        assert!(PretrainRow::parse(r#"{"step":1,"epoch":0,"lr":0.001,"loss.total":1.0,"loss.heatmap":0.5}"#).is_none());
    }
}
