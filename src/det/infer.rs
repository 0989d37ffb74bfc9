//! Sample preparation and inference for the CenterPoint detector, shared by training, validation and
//! `predict`: a scan becomes grid-sampled points with absolute cells and its targets (`prepare_sample`),
//! samples become a PTv3 batch, a source becomes detections (`predict_source`), and detections become
//! nuScenes / Waymo prediction boxes.
use crate::data::corrupt::Corruption;
use crate::data::loader::{Loader, LoaderConfig, Prepare, SkippedScan};
use crate::data::scan::{BoxLabel, Point, Scan};
use crate::data::source::ScanSource;
use crate::data::transforms::{augment, Augment};
use crate::det::config::{DetectorConfig, EncoderConfig};
use crate::det::decode::{decode, Detection};
use crate::det::model::{DetBatch, Detector, VoxelBatch};
use crate::det::targets::{assign, GroupTargets};
use crate::det::train_set::{GtDatabase, GtSamplingConfig};
use crate::error::{Error, Result};
use crate::eval::nuscenes as nus;
use crate::eval::waymo::WaymoEvalBox;
use crate::geom::voxel::grid_sample;
use crate::nn::ptv3::PointBatch;
use crate::util::progress;
use crate::util::rng::Rng;
use std::sync::Arc;
use tch::Device;

/// One prepared scan: grid-sampled points with absolute grid cells (PTv3) or every point in range
/// (the sparse CNN voxelizes them itself), and its targets.
#[derive(Debug)]
pub struct DetSample {
    pub scan: ScanMeta,
    pub points: Vec<Point>,
    /// `floor(p / grid_size)` in the scan frame (PTv3); empty for the CNN.
    pub grid: Vec<[i32; 3]>,
    pub targets: Vec<GroupTargets>,
    pub pasted: usize,
}

/// What validation and export need of a scan besides its points.
#[derive(Debug, Clone)]
pub struct ScanMeta {
    pub id: String,
    pub scene: String,
    pub timestamp_us: i64,
    pub lidar_to_global: crate::geom::transform::Pose,
    pub lidar_to_ego: crate::geom::transform::Pose,
    pub boxes: Vec<crate::data::scan::Annotation>,
}

/// Grid-sample `scan` (already augmented) at `grid` metres (`model.encoder.grid_size`) with absolute
/// cells; None if too few points; an error naming the scan for implausible coordinates.
pub fn sample_points(scan: &Scan, grid: f64, rng: &mut Rng) -> Result<Option<(Vec<Point>, Vec<[i32; 3]>)>> {
    let gs = grid_sample(scan.points.iter().map(|p| [p[0], p[1], p[2]]), grid as f32, Some(rng))
        .map_err(|e| Error::data(&scan.id, e.to_string()))?;
    if gs.kept.len() < 16 {
        return Ok(None);
    }
    let o = gs.origin;
    let grid = gs.grid_coord.iter().map(|g| [g[0] + o[0] as i32, g[1] + o[1] as i32, g[2] + o[2] as i32]).collect();
    Ok(Some((gs.kept.iter().map(|&i| scan.points[i]).collect(), grid)))
}

pub fn range_only(model: &DetectorConfig) -> Vec<Augment> {
    let r = model.range;
    vec![Augment::RangeFilter { min: [r[0], r[1], r[2]], max: [r[3], r[4], r[5]] }]
}

/// The per-scan preparation: (GT sampling) → augment → grid sample → targets.
pub fn prepare_sample(
    mut scan: Scan,
    cfg: &DetectorConfig,
    augs: &[Augment],
    db: Option<(&GtDatabase, &GtSamplingConfig)>,
    rng: &mut Rng,
) -> Result<Option<DetSample>> {
    let pasted = match db {
        Some((db, gcfg)) => db.paste(&mut scan, gcfg, rng),
        None => 0,
    };
    augment(&mut scan, augs, rng);
    let (points, grid) = match cfg.encoder.grid_size() {
        Some(cell) => match sample_points(&scan, cell, rng)? {
            Some(sampled) => sampled,
            None => return Ok(None),
        },
        None if scan.points.len() < 16 => return Ok(None),
        None => (std::mem::take(&mut scan.points), Vec::new()),
    };
    let labelled: Vec<(crate::geom::boxes::Box3d, BoxLabel)> =
        scan.boxes.iter().filter(|a| a.num_lidar_pts != 0).filter_map(|a| a.label.map(|l| (a.bbox, l))).collect();
    let h = &cfg.head;
    let targets = assign(&labelled, &h.groups, &cfg.grid(), h.gaussian_overlap, h.min_radius, h.max_objs);
    Ok(Some(DetSample {
        scan: ScanMeta {
            id: scan.id,
            scene: scan.scene,
            timestamp_us: scan.timestamp_us,
            lidar_to_global: scan.lidar_to_global,
            lidar_to_ego: scan.lidar_to_ego,
            boxes: scan.boxes,
        },
        points,
        grid,
        targets,
        pasted,
    }))
}

/// Concatenate samples into the encoder's batch: a PTv3 point batch or the CNN's voxels.
pub fn det_batch(cfg: &DetectorConfig, samples: &[&DetSample], device: Device) -> Result<DetBatch> {
    Ok(match &cfg.encoder {
        EncoderConfig::Ptv3(_) => {
            DetBatch::Points(batch_of(samples.iter().map(|s| (s.points.as_slice(), s.grid.as_slice())), device)?)
        }
        EncoderConfig::Spunet(cnn) => {
            DetBatch::Voxels(VoxelBatch::from_scans(cnn, samples.iter().map(|s| s.points.as_slice()), device)?)
        }
    })
}

/// Concatenate (points, absolute cells) of several scans into a PTv3 batch.
pub fn batch_of<'a>(parts: impl Iterator<Item = (&'a [Point], &'a [[i32; 3]])>, device: Device) -> Result<PointBatch> {
    let mut points = Vec::new();
    let mut grid = Vec::new();
    let mut offsets = Vec::new();
    for (p, g) in parts {
        points.extend_from_slice(p);
        grid.extend_from_slice(g);
        offsets.push(points.len());
    }
    PointBatch::from_parts(&points, &grid, &offsets, device)
}

/// A nuScenes prediction from a LiDAR-frame detection.
pub fn nuscenes_box(meta: &ScanMeta, d: &Detection) -> Result<nus::EvalBox> {
    let BoxLabel::NuScenes(class) = d.label else {
        return Err(Error::config("model.head.groups", format!("{:?} is not a nuScenes class", d.label)));
    };
    let ego_to_global = meta.lidar_to_global.compose(&meta.lidar_to_ego.inverse());
    Ok(nus::prediction_from_lidar(&meta.id, &d.bbox, class, d.score as f64, &meta.lidar_to_ego, &ego_to_global))
}

/// A Waymo prediction (vehicle frame) from a detection.
pub fn waymo_box(meta: &ScanMeta, d: &Detection) -> Result<WaymoEvalBox> {
    let BoxLabel::Waymo(t) = d.label else {
        return Err(Error::config("model.head.groups", format!("{:?} is not a Waymo type", d.label)));
    };
    Ok(WaymoEvalBox {
        context_name: meta.scene.clone(),
        timestamp_micros: meta.timestamp_us,
        object_type: t,
        bbox: d.bbox,
        score: d.score,
        num_lidar_points_in_box: 0,
        detection_difficulty_level: 0,
    })
}

/// Run the detector over every scan of `source` (range filter only) and return the detections.
/// Detections for every scan of `source`, in order (batch size, workers, bad-scan policy and size bounds
/// from `loader`; no shuffling). Under `on_bad_scan: skip` a bad scan (unreadable, truncated, empty,
/// too large) is left out and returned in the second list instead of failing the pass.
/// With `corrupt`, every scan is corrupted first (Robo3D's corruptions, `data::corrupt`), with the
/// loader's per-scan generator.
pub fn predict_source(
    det: &Detector,
    source: Arc<dyn ScanSource>,
    loader: &LoaderConfig,
    device: Device,
    corrupt: Option<Corruption>,
) -> Result<(Vec<(ScanMeta, Vec<Detection>)>, Vec<SkippedScan>)> {
    let cfg = det.cfg.clone();
    let augs = range_only(&cfg);
    let prepare: Prepare<Option<DetSample>> = Arc::new(move |mut scan, rng: &mut Rng| {
        if let Some(c) = corrupt {
            crate::data::corrupt::corrupt(&mut scan, c, rng)?;
        }
        prepare_sample(scan, &cfg, &augs, None, rng).map_err(Into::into)
    });
    let loader =
        Loader::new(source.clone(), LoaderConfig { prefetch: 2, shuffle: false, drop_last: false, ..loader.clone() }, 0, prepare);
    let mut skipped = Vec::new();
    let mut out = Vec::with_capacity(source.len());
    let bar = progress::bar(source.len() as u64, "predict");
    let mut rng = Rng::new(0);
    for batch in loader.epoch(0, 0) {
        let batch = batch?;
        let samples: Vec<&DetSample> = batch.iter().flatten().collect();
        if samples.len() < batch.len() {
            tracing::warn!(
                "{} scan(s) of the batch have (almost) no points in range: no detections for them",
                batch.len() - samples.len()
            );
        }
        if !samples.is_empty() {
            let pb = det_batch(&det.cfg, &samples, device)?;
            let dets = tch::no_grad(|| -> Result<Vec<Vec<Detection>>> {
                let o = det.forward(&pb, &mut rng, false, true)?;
                decode(&o, &det.cfg)
            })?;
            for (s, d) in samples.iter().zip(dets) {
                out.push((s.scan.clone(), d));
            }
        }
        skipped.extend(loader.take_skipped());
        bar.inc(batch.len() as u64);
    }
    bar.finish_and_clear();
    skipped.extend(loader.take_skipped());
    Ok((out, skipped))
}

/// Predictions as a Waymo `Objects` message.
pub fn waymo_objects(preds: &[WaymoEvalBox]) -> crate::data::waymo::proto::Objects {
    use crate::data::scan::Annotation;
    let objects = preds
        .iter()
        .map(|p| {
            let ann = Annotation {
                bbox: p.bbox,
                label: Some(BoxLabel::Waymo(p.object_type)),
                category: p.object_type.proto_name().into(),
                instance: String::new(),
                num_lidar_pts: -1,
                attribute: String::new(),
                difficulty: 0,
            };
            crate::data::waymo::objects::object_from_annotation(&p.context_name, p.timestamp_micros, &ann, p.score)
        })
        .collect();
    crate::data::waymo::proto::Objects { objects, ..Default::default() }
}
