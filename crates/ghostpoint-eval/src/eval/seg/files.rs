//! The devkit's submission layouts read against a dataroot's ground truth, with the devkit's
//! submission checks as errors that name the file and the rule:
//!
//! * lidarseg: `DIR/lidarseg/<split>/<lidar_sample_data_token>_lidarseg.bin`, uint8, one label 1–16 a
//!   point of the keyframe file, in file order (`validate_submission.py`: the file exists, as many
//!   labels as ground-truth points, every label in 1–16);
//! * panoptic: `DIR/panoptic/<split>/<token>_panoptic.npz` with a uint16 `data` array of
//!   `class16 × 1000 + instance`, one a point; the class must be 1–16 (a file of the 32 fine classes
//!   is refused by that rule);
//! * `DIR/<split>/submission.json`, read and checked when present: `meta` with the five boolean
//!   `use_*` flags, and for panoptic an optional `task` (only `segmentation` is evaluated).
//!
//! The samples are those of the split's scenes in scene and time order (our `split_samples`, which is
//! `create_splits_scenes` for the official splits); ground truth is the fine lidarseg / panoptic
//! label file of each keyframe merged to the 16 classes through `category.json`'s `index` field, as
//! the devkit's `LidarsegClassMapper` does.
use super::lidarseg::{ConfusionMatrix, LidarsegMetrics};
use super::panoptic::{PanopticAccumulator, PanopticMetrics, PanopticScan};
use crate::data::classes::{lidarseg_class, LIDARSEG_CLASSES};
use crate::data::nuscenes::db::NuScenesDb;
use crate::error::{Error, Result};
use crate::util::npz::read_npz_u16;
use std::path::{Path, PathBuf};

/// Which submission is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    Lidarseg,
    Panoptic,
}

impl Task {
    fn dir(self) -> &'static str {
        match self {
            Task::Lidarseg => "lidarseg",
            Task::Panoptic => "panoptic",
        }
    }

    /// The prediction file of one lidar sample_data token.
    pub fn prediction_path(self, predictions: &Path, split: &str, sd_token: &str) -> PathBuf {
        let name = match self {
            Task::Lidarseg => format!("{sd_token}_lidarseg.bin"),
            Task::Panoptic => format!("{sd_token}_panoptic.npz"),
        };
        predictions.join(self.dir()).join(split).join(name)
    }
}

/// Fine label index → challenge class, from the tree's `category.json`.
pub struct FineMap {
    coarse: Vec<Option<u8>>,
}

impl FineMap {
    pub fn of(db: &NuScenesDb) -> Result<FineMap> {
        let mut coarse = vec![None; 256];
        for c in &db.category {
            let Some(i) = c.index else { continue };
            let class = lidarseg_class(&c.name).ok_or_else(|| {
                Error::data(
                    db.version_dir().join("category.json"),
                    format!("category '{}' (index {i}) is not a nuScenes category: the lidarseg classes cannot be merged", c.name),
                )
            })?;
            let slot = coarse.get_mut(i as usize).ok_or_else(|| {
                Error::data(db.version_dir().join("category.json"), format!("category '{}' has index {i}, above 255", c.name))
            })?;
            *slot = Some(class);
        }
        Ok(FineMap { coarse })
    }

    /// The challenge class of a fine label read from `path`.
    fn merge(&self, fine: u32, path: &Path) -> Result<u8> {
        self.coarse.get(fine as usize).copied().flatten().ok_or_else(|| {
            Error::data(path, format!("ground-truth label {fine} is not the index of a category in category.json"))
        })
    }
}

/// One keyframe of the split: its lidar sample_data token and ground-truth label file.
struct Keyframe {
    sd_token: String,
    gt: PathBuf,
}

fn keyframes(db: &NuScenesDb, split: &str, task: Task) -> Result<Vec<Keyframe>> {
    let (rows, by_sd) = match task {
        Task::Lidarseg => (&db.lidarseg, &db.lidarseg_by_sd),
        Task::Panoptic => (&db.panoptic, &db.panoptic_by_sd),
    };
    if rows.is_empty() {
        return Err(Error::data(
            db.version_dir().join(format!("{}.json", task.dir())),
            format!("no {} ground truth in {} (the table is missing or empty)", task.dir(), db.version),
        ));
    }
    let mut out = Vec::new();
    for si in db.split_samples(split)? {
        let sd = db.lidar_of(si)?;
        let row = by_sd.get(&sd.token).ok_or_else(|| {
            Error::data(
                db.version_dir().join(format!("{}.json", task.dir())),
                format!("no {} row for the LIDAR_TOP keyframe {} of sample {}", task.dir(), sd.token, db.sample[si].token),
            )
        })?;
        out.push(Keyframe { sd_token: sd.token.clone(), gt: db.dataroot.join(&rows[*row].filename) });
    }
    Ok(out)
}

fn existing(path: PathBuf) -> Result<PathBuf> {
    if path.is_file() {
        Ok(path)
    } else {
        Err(Error::data(&path, "the prediction file does not exist (every keyframe of the split needs one)"))
    }
}

fn check_length(path: &Path, got: usize, points: usize, sd_token: &str) -> Result<()> {
    if got == points {
        return Ok(());
    }
    Err(Error::data(
        path,
        format!("{got} predictions for lidar sample_data {sd_token}, whose point cloud has {points} points (one label a point, in file order)"),
    ))
}

/// `submission.json` beside the predictions, when there is one.
pub fn check_submission_meta(predictions: &Path, split: &str, task: Task) -> Result<()> {
    let path = predictions.join(split).join("submission.json");
    if !path.exists() {
        return Ok(());
    }
    let v: serde_json::Value = crate::util::files::read_json(&path)?;
    let meta = v.get("meta").and_then(|m| m.as_object()).ok_or_else(|| Error::data(&path, "no 'meta' object"))?;
    for key in ["use_camera", "use_lidar", "use_radar", "use_map", "use_external"] {
        match meta.get(key) {
            Some(serde_json::Value::Bool(_)) => {}
            Some(other) => return Err(Error::data(&path, format!("meta.{key} must be a bool, not {other}"))),
            None => return Err(Error::data(&path, format!("meta.{key} is missing (the five use_* flags are required)"))),
        }
    }
    if task == Task::Panoptic {
        match meta.get("task").map(|t| t.as_str()) {
            None | Some(Some("segmentation")) => {}
            Some(Some("tracking")) => {
                return Err(Error::data(
                    &path,
                    "meta.task is 'tracking': panoptic tracking (PAT, LSTQ) is not implemented; only segmentation is evaluated",
                ))
            }
            Some(t) => return Err(Error::data(&path, format!("meta.task must be 'segmentation' or 'tracking', not {t:?}"))),
        }
    }
    Ok(())
}

/// `LidarSegEval.evaluate` over the split. Returns the metrics and the number of keyframes.
pub fn evaluate_lidarseg(db: &NuScenesDb, split: &str, predictions: &Path) -> Result<(LidarsegMetrics, usize)> {
    check_submission_meta(predictions, split, Task::Lidarseg)?;
    let map = FineMap::of(db)?;
    let frames = keyframes(db, split, Task::Lidarseg)?;
    let mut cm = ConfusionMatrix::default();
    for f in &frames {
        let gt = crate::util::files::read(&f.gt)?
            .into_iter()
            .map(|l| map.merge(l as u32, &f.gt))
            .collect::<Result<Vec<u8>>>()?;
        let path = existing(Task::Lidarseg.prediction_path(predictions, split, &f.sd_token))?;
        let pred = crate::util::files::read(&path)?;
        check_length(&path, pred.len(), gt.len(), &f.sd_token)?;
        if let Some(bad) = pred.iter().find(|&&p| !(1..=16).contains(&p)) {
            return Err(Error::data(&path, format!("label {bad}: every prediction must be a class 1–16 (0 is ignore)")));
        }
        cm.update(&gt, &pred);
    }
    Ok((cm.metrics(), frames.len()))
}

/// `NuScenesPanopticEval.evaluate_segmentation` over the split. Returns the metrics and the number of
/// keyframes.
pub fn evaluate_panoptic(db: &NuScenesDb, split: &str, predictions: &Path, min_points: u64) -> Result<(PanopticMetrics, usize)> {
    check_submission_meta(predictions, split, Task::Panoptic)?;
    let map = FineMap::of(db)?;
    let frames = keyframes(db, split, Task::Panoptic)?;
    let mut acc = PanopticAccumulator::new(min_points);
    for f in &frames {
        let gt_segment: Vec<u32> = read_npz_u16(&f.gt)?.into_iter().map(u32::from).collect();
        let gt_class = gt_segment.iter().map(|&v| map.merge(v / 1000, &f.gt)).collect::<Result<Vec<u8>>>()?;
        let path = existing(Task::Panoptic.prediction_path(predictions, split, &f.sd_token))?;
        let pred_segment: Vec<u32> = read_npz_u16(&path)?.into_iter().map(u32::from).collect();
        check_length(&path, pred_segment.len(), gt_segment.len(), &f.sd_token)?;
        let pred_class = pred_classes(&pred_segment, &path)?;
        acc.add(&PanopticScan { gt_class: &gt_class, gt_segment: &gt_segment, pred_class: &pred_class, pred_segment: &pred_segment });
    }
    Ok((acc.metrics(), frames.len()))
}

/// `value // 1000`, each in 1–16.
fn pred_classes(values: &[u32], path: &Path) -> Result<Vec<u8>> {
    values
        .iter()
        .map(|&v| match v / 1000 {
            c @ 1..=16 => Ok(c as u8),
            c => Err(Error::data(
                path,
                format!(
                    "value {v} has class {c}: panoptic predictions are class × 1000 + instance with a class 1–16 \
                     of the challenge ({}–{}), not the 32 fine classes",
                    LIDARSEG_CLASSES[1], LIDARSEG_CLASSES[16]
                ),
            )),
        })
        .collect()
}
