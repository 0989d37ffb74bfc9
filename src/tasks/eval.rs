//! `ghostpoint eval nuscenes|waymo`: the official detection metrics on any results file.
//! nuScenes ground truth comes from a dataroot's tables (our loader); Waymo ground truth and
//! predictions are `Objects` files.
use crate::data::classes::{DetClass, WaymoType};
use crate::data::nuscenes::db::NuScenesDb;
use crate::data::nuscenes::source::box_velocity;
use crate::data::waymo::objects::read_objects;
use crate::error::{Error, Result};
use crate::eval::nuscenes::{self as nus, DetectionConfig, GroundTruth, RackBox, SampleInfo};
use crate::eval::waymo::{self, WaymoConfig, WaymoEvalBox, WaymoMetrics};
use crate::geom::boxes::Box3d;
use std::path::Path;

/// The devkit's `load_gt` for the samples of `split`: detection-class boxes with `box_velocity`,
/// num_pts = lidar + radar, the first attribute; bicycle racks and ego positions per sample.
pub fn nuscenes_ground_truth(db: &NuScenesDb, split: &str) -> Result<GroundTruth> {
    let mut gt = GroundTruth::default();
    for si in db.split_samples(split)? {
        let sample = &db.sample[si];
        let sd = db.lidar_of(si)?;
        let ego = db.ego_pose_of(sd);
        let mut info = SampleInfo { ego_translation: ego.translation, bike_racks: Vec::new() };
        let mut boxes = Vec::new();
        for &ai in &db.sample_anns[si] {
            let a = &db.sample_annotation[ai];
            let cat = &db.category_of_instance(&a.instance_token).name;
            if cat == "static_object.bicycle_rack" {
                info.bike_racks.push(RackBox { translation: a.translation, size: a.size, rotation: a.rotation });
            }
            let Some(class) = DetClass::from_category(cat) else { continue };
            let v = box_velocity(db, ai);
            let attr = a.attribute_tokens.first().map(|t| db.attribute[db.idx.attribute[t]].name.clone()).unwrap_or_default();
            let mut b = nus::ground_truth_box(
                &sample.token,
                a.translation,
                a.size,
                a.rotation,
                [v[0], v[1]],
                a.num_lidar_pts,
                a.num_radar_pts,
                class,
                &attr,
            );
            // Visibility tokens are "1" … "4" in the devkit's visibility.json; others count in no bucket.
            b.visibility = a.visibility_token.parse::<u8>().ok().filter(|v| (1..=4).contains(v));
            boxes.push(b);
        }
        gt.samples.insert(sample.token.clone(), info);
        if !boxes.is_empty() {
            gt.boxes.insert(sample.token.clone(), boxes);
        }
    }
    Ok(gt)
}

/// A breakdown of `eval nuscenes` beside the overall metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Breakdown {
    /// AP per ground-truth visibility level (`metrics_by_visibility.json`; see
    /// [`nus::metrics::evaluate_by_visibility`] for how matches across buckets count).
    Visibility,
}

/// `ghostpoint eval nuscenes`: writes metrics_summary.json and metrics_details.json into `out_dir`
/// (and `metrics_by_visibility.json` with `by`).
pub fn eval_nuscenes(
    dataroot: &Path,
    version: &str,
    split: &str,
    results: &Path,
    config: Option<&Path>,
    out_dir: &Path,
    by: Option<Breakdown>,
) -> Result<nus::Evaluation> {
    let db = NuScenesDb::load(dataroot, version)?;
    let gt = nuscenes_ground_truth(&db, split)?;
    let cfg = match config {
        Some(p) => DetectionConfig::from_json_file(p)?,
        None => DetectionConfig::default(),
    };
    cfg.check().map_err(|(k, m)| Error::config(k, m))?;
    let sub = nus::results::load_results(results, gt.samples.keys(), cfg.max_boxes_per_sample)?;
    let ev = nus::evaluate(&gt, &sub, &cfg)?;
    nus::write_outputs(out_dir, &ev)?;
    if by == Some(Breakdown::Visibility) {
        let buckets = nus::metrics::evaluate_by_visibility(&gt, &sub, &cfg)?;
        let bytes = nus::metrics::by_visibility_json(&buckets).map_err(|e| Error::runtime(format!("json: {e}")))?;
        crate::util::fsx::write_atomic(out_dir.join("metrics_by_visibility.json"), &bytes)?;
    }
    Ok(ev)
}

/// Waymo `Objects` → evaluation boxes (Waymo's box: length along the heading, width across).
pub fn waymo_boxes(path: &Path, prediction: bool) -> Result<Vec<WaymoEvalBox>> {
    let objs = read_objects(path)?;
    let mut out = Vec::with_capacity(objs.objects.len());
    for (i, o) in objs.objects.iter().enumerate() {
        let bad = |m: &str| Error::data(path, format!("object {i}: {m}"));
        let label = o.object.as_ref().ok_or_else(|| bad("no label"))?;
        let b = label.r#box.as_ref().ok_or_else(|| bad("no box"))?;
        let t = label.r#type.unwrap_or(0);
        let object_type = WaymoType::from_i32(t).ok_or_else(|| bad(&format!("unknown type {t}")))?;
        let get = |v: Option<f64>, name: &str| {
            v.filter(|x| x.is_finite()).ok_or_else(|| bad(&format!("missing or non-finite box.{name}")))
        };
        let size = |v: Option<f64>, name: &str| {
            get(v, name).and_then(|x| if x > 0.0 { Ok(x) } else { Err(bad(&format!("box.{name} = {x} must be positive"))) })
        };
        let bbox = Box3d::new(
            [get(b.center_x, "center_x")?, get(b.center_y, "center_y")?, get(b.center_z, "center_z")?],
            [size(b.length, "length")?, size(b.width, "width")?, size(b.height, "height")?],
            get(b.heading, "heading")?,
        );
        let score = o.score.unwrap_or(1.0);
        if !score.is_finite() {
            return Err(bad("non-finite score"));
        }
        out.push(WaymoEvalBox {
            context_name: o.context_name.clone().ok_or_else(|| bad("no context_name"))?,
            timestamp_micros: o.frame_timestamp_micros.ok_or_else(|| bad("no frame_timestamp_micros"))?,
            object_type,
            bbox,
            score: if prediction { score } else { 1.0 },
            num_lidar_points_in_box: label.num_lidar_points_in_box.unwrap_or(0),
            detection_difficulty_level: label.detection_difficulty_level.unwrap_or(0),
        });
    }
    Ok(out)
}

/// `ghostpoint eval waymo`.
pub fn eval_waymo(gt: &Path, pred: &Path, config: Option<&Path>) -> Result<WaymoMetrics> {
    let cfg = match config {
        Some(p) => WaymoConfig::from_json_file(p)?,
        None => WaymoConfig::default(),
    };
    waymo::evaluate(&waymo_boxes(gt, false)?, &waymo_boxes(pred, true)?, &cfg).map_err(Into::into)
}
