//! Official detection metrics, reimplemented in Rust with the reference implementations' semantics:
//!
//! * [`nuscenes`]: the nuscenes-devkit's mAP, TP errors and NDS (`detection_cvpr_2019`), with the
//!   devkit's `metrics_summary.json` / `metrics_details.json` layout and printed summary. Checked
//!   against nuscenes-devkit 1.2.0 on a random scenario (`nuscenes/testdata`): every number agrees to
//!   1e-12, the summary file line by line.
//! * [`waymo`]: Waymo Open Dataset 3-D detection AP / APH at LEVEL_1 / LEVEL_2 by object type and
//!   range, as `compute_detection_metrics_main` computes them. Checked against Waymo's own metrics op
//!   on random frames (`waymo/testdata`): all 32 values agree bit for bit.
//!
//! * [`seg`]: nuScenes-lidarseg mIoU and Panoptic nuScenes PQ / SQ / RQ, as `nuscenes.eval.lidarseg`
//!   and `nuscenes.eval.panoptic` compute them; checked against nuscenes-devkit 1.2.0 (`seg/testdata`).
//!
//! [`binned_ap`] is the extent probe's AP from score histograms and [`bootstrap`] the paired
//! resampling of validation samples behind the evidence report's intervals.
//!
//! [`numpy`] and [`pyjson`] hold the NumPy and Python-`json` behaviour the nuScenes numbers and files
//! depend on. NaN in our JSON outputs is written as `null` (Python would write `NaN`).
pub mod binned_ap;
pub mod bootstrap;
pub mod numpy;
pub mod nuscenes;
pub mod pyjson;
pub mod seg;
pub mod waymo;
