//! A distillation run's `metrics.jsonl` line (`ghostpoint distill`).
use serde::{Deserialize, Serialize};

/// The terms and counts of one distillation step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DistillStats {
    #[serde(rename = "loss.total")]
    pub total: f64,
    #[serde(rename = "loss.sem_vis")]
    pub sem_vis: f64,
    #[serde(rename = "loss.geo_vis")]
    pub geo_vis: f64,
    /// Teacher cells V^o, student cells V^vis, pseudo-instances.
    pub n_o: usize,
    pub n_vis: usize,
    pub n_instances: usize,
    /// Sinkhorn row-marginal error of the teacher targets.
    pub sinkhorn_err: f64,
    /// Fraction of V^vis cells whose most likely prototype is the same under the teacher's
    /// Zipf-Sinkhorn target and the student.
    pub top1_agreement: f64,
    #[serde(rename = "time.teacher_ms")]
    pub teacher_ms: f64,
    #[serde(rename = "time.student_ms")]
    pub student_ms: f64,
}

/// One optimizer step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DistillRow {
    pub step: u64,
    pub lr: f64,
    pub grad_norm: f64,
    #[serde(flatten)]
    pub stats: DistillStats,
    #[serde(rename = "time.load_ms")]
    pub load_ms: f64,
    #[serde(rename = "time.backward_ms")]
    pub backward_ms: f64,
}
