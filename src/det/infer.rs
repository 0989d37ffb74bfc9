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
    /// The scan's random key, from its loader stream: PTv3's drop path draws its rows from it, so a
    /// scan's masks do not depend on its batch-mates or its rank.
    pub key: u64,
}

/// What validation and export need of a scan besides its points.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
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
        key: rng.next_u64(),
    }))
}

/// Concatenate samples into the encoder's batch: a PTv3 point batch or the CNN's voxels.
pub fn det_batch(cfg: &DetectorConfig, samples: &[&DetSample], device: Device) -> Result<DetBatch> {
    Ok(match &cfg.encoder {
        EncoderConfig::Ptv3(_) => {
            let keys: Vec<u64> = samples.iter().map(|s| s.key).collect();
            DetBatch::Points(batch_of(samples.iter().map(|s| (s.points.as_slice(), s.grid.as_slice())), device)?.with_keys(&keys)?)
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

/// One scan's detections as a rank predicted them (`index`: its place in the source).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ShardPrediction {
    pub index: usize,
    pub meta: ScanMeta,
    pub dets: Vec<Detection>,
}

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
    let loader = predict_loader(det, source, loader, corrupt, None);
    let (items, skipped) = predict_items(det, &loader, device, true)?;
    Ok((items.into_iter().flatten().collect(), skipped))
}

/// Rank `rank` of `world`'s share of `source` (torch's `DistributedSampler` rule, the start repeated
/// to pad), every bad scan an error; each prediction with its source index (a padded repeat comes
/// twice). Scans with (almost) no points in range have no entry.
pub fn predict_shard(
    det: &Detector,
    source: Arc<dyn ScanSource>,
    loader: &LoaderConfig,
    device: Device,
    (rank, world): (usize, usize),
) -> Result<Vec<ShardPrediction>> {
    let cfg = LoaderConfig { on_bad_scan: crate::data::loader::OnBadScan::Error, ..loader.clone() };
    let loader = predict_loader(det, source, &cfg, None, Some((rank, world)));
    // With bad scans as errors every scan of the order yields an item, so item k is order[k].
    let order = loader.order(0);
    let (items, _) = predict_items(det, &loader, device, rank == 0)?;
    if items.len() != order.len() {
        return Err(Error::runtime(format!("rank {rank}: {} predicted scans for {} in its shard", items.len(), order.len())));
    }
    Ok(order.into_iter().zip(items).filter_map(|(index, p)| p.map(|(meta, dets)| ShardPrediction { index, meta, dets })).collect())
}

fn predict_loader(
    det: &Detector,
    source: Arc<dyn ScanSource>,
    loader: &LoaderConfig,
    corrupt: Option<Corruption>,
    shard: Option<(usize, usize)>,
) -> Loader<Option<DetSample>> {
    let cfg = det.cfg.clone();
    let augs = range_only(&cfg);
    let prepare: Prepare<Option<DetSample>> = Arc::new(move |mut scan, rng: &mut Rng| {
        if let Some(c) = corrupt {
            crate::data::corrupt::corrupt(&mut scan, c, rng)?;
        }
        prepare_sample(scan, &cfg, &augs, None, rng).map_err(Into::into)
    });
    let l = Loader::new(source, LoaderConfig { prefetch: 2, shuffle: false, drop_last: false, ..loader.clone() }, 0, prepare);
    match shard {
        Some((rank, world)) => l.with_shard(rank, world),
        None => l,
    }
}

/// Every loaded item of one pass in order: its detections, or None for a scan with (almost) no
/// points in range.
type Predicted = Option<(ScanMeta, Vec<Detection>)>;

fn predict_items(det: &Detector, loader: &Loader<Option<DetSample>>, device: Device, show: bool) -> Result<(Vec<Predicted>, Vec<SkippedScan>)> {
    let mut skipped = Vec::new();
    let mut out = Vec::with_capacity(loader.num_scans());
    let bar = if show { progress::bar(loader.num_scans() as u64, "predict") } else { indicatif::ProgressBar::hidden() };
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
        let mut dets = if samples.is_empty() {
            Vec::new()
        } else {
            let pb = det_batch(&det.cfg, &samples, device)?;
            tch::no_grad(|| -> Result<Vec<Vec<Detection>>> {
                let o = det.forward(&pb, &mut rng, false, true)?;
                decode(&o, &det.cfg)
            })?
        }
        .into_iter();
        for item in &batch {
            out.push(match item {
                Some(s) => Some((s.scan.clone(), dets.next().ok_or_else(|| Error::runtime("decode: fewer outputs than scans"))?)),
                None => None,
            });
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
