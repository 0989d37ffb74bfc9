//! `ghostpoint predict`: a trained detector on a user's data (nuScenes tree, Waymo segments, MCAP
//! logs), writing nuScenes results JSON, a Waymo `Objects` file, or an MCAP with the points and
//! `foxglove.SceneUpdate` boxes.
use crate::cli::PredictArgs;
use crate::data::loader::{LoaderConfig, SkippedScan};
use crate::data::mcap::dataset::{McapDataset, McapOptions};
use crate::data::mcap::write::McapSceneWriter;
use crate::data::nuscenes::source::{NuScenesSource, NuScenesView};
use crate::data::scan::{Annotation, BoxLabel};
use crate::data::source::DataSource;
use crate::data::source::ScanSource;
use crate::data::waymo::dataset::{WaymoDataset, WaymoOptions};
use crate::det::infer::{nuscenes_box, predict_source, waymo_box, waymo_objects};
use crate::error::{Error, Result};
use crate::eval::nuscenes::{self as nus, ResultsMeta, Submission};
use crate::jobs::detect::load_detector;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum InputKind {
    Nuscenes,
    Waymo,
    Mcap,
}

#[derive(Debug)]
pub struct PredictSummary {
    pub scans: usize,
    pub boxes: usize,
    /// Scans left out under `on_bad_scan: skip`, and the file listing them (`OUT.skipped_scans.jsonl`).
    pub skipped: usize,
    pub skipped_list: Option<PathBuf>,
}

fn has_ext(p: &Path, ext: &str) -> bool {
    p.extension().map(|e| e.eq_ignore_ascii_case(ext)).unwrap_or(false)
}

/// The only `v1.0-*` (or any folder holding `sample.json`) under a nuScenes dataroot.
fn nuscenes_version(root: &Path) -> Result<Option<String>> {
    let Ok(rd) = std::fs::read_dir(root) else { return Ok(None) };
    let mut found: Vec<String> = rd
        .flatten()
        .filter(|e| e.path().join("sample.json").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    found.sort();
    match found.len() {
        0 => Ok(None),
        1 => Ok(found.pop()),
        _ => Err(Error::data(root, format!("several table versions {found:?}: choose one with --version"))),
    }
}

fn detect_input(input: &Path) -> Result<InputKind> {
    if input.is_file() {
        if has_ext(input, "mcap") {
            return Ok(InputKind::Mcap);
        }
        if has_ext(input, "tfrecord") {
            return Ok(InputKind::Waymo);
        }
        return Err(Error::data(
            input,
            "expected a .mcap or .tfrecord file, or a nuScenes dataroot / folder of segments or logs",
        ));
    }
    if nuscenes_version(input)?.is_some() {
        return Ok(InputKind::Nuscenes);
    }
    let rd = std::fs::read_dir(input).map_err(|e| Error::io(input, e))?;
    let names: Vec<PathBuf> = rd.flatten().map(|e| e.path()).collect();
    if names.iter().any(|p| has_ext(p, "tfrecord")) {
        return Ok(InputKind::Waymo);
    }
    if names.iter().any(|p| has_ext(p, "mcap")) {
        return Ok(InputKind::Mcap);
    }
    Err(Error::data(input, "no nuScenes tables (v1.0-*/sample.json), .tfrecord segments or .mcap logs found"))
}

fn train_sweeps(src: &DataSource) -> usize {
    match src {
        DataSource::Nuscenes(v) => v.sweeps,
        DataSource::Waymo { sweeps, .. } | DataSource::Mcap { sweeps, .. } => *sweeps,
    }
}

/// What `predict` wrote.
#[derive(Debug)]
pub enum Predicted {
    Boxes(PredictSummary),
    /// A segmentation run: every point of this many keyframes labelled, in the devkit's layout.
    Labels { keyframes: usize, task: crate::tasks::seg::SegTask },
}

/// `ghostpoint predict`: a detection run writes boxes ([`run`]); a segmentation run labels every
/// point of a nuScenes split in the devkit's submission layout ([`crate::tasks::seg::predict`]).
pub fn predict(o: &PredictArgs) -> Result<Predicted> {
    let Some(kind) = crate::tasks::seg::run_kind(&o.checkpoint)? else { return run(o).map(Predicted::Boxes) };
    if o.corrupt.is_some() {
        return Err(Error::config("--corrupt", "corrupted predictions are for detection runs (Robo3D's nuScenes-C detection)"));
    }
    if ["json", "bin", "mcap"].iter().any(|e| has_ext(&o.out, e)) {
        return Err(Error::data(&o.out, "a segmentation run writes a directory (lidarseg/<split>/…, panoptic/<split>/…): give --out a folder"));
    }
    if detect_input(&o.input)? != InputKind::Nuscenes {
        return Err(Error::data(&o.input, "a segmentation run predicts the keyframes of a nuScenes dataroot (the devkit's layouts are keyed by its tokens)"));
    }
    let version = match &o.version {
        Some(v) => v.clone(),
        None => nuscenes_version(&o.input)?.ok_or_else(|| Error::data(&o.input, "no table version folder"))?,
    };
    let device = crate::util::device::parse_device(&o.device)?;
    // Keyframe points only: every prediction covers the rows of the keyframe file.
    let view = NuScenesView { dataroot: o.input.clone(), version, split: o.split.clone(), sweeps: 1, point_labels: false };
    let keyframes = crate::tasks::seg::predict(&o.checkpoint, kind, view, &o.out, device)?;
    Ok(Predicted::Labels { keyframes, task: kind.0 })
}

pub fn run(o: &PredictArgs) -> Result<PredictSummary> {
    let device = crate::util::device::parse_device(&o.device)?;
    let (cfg, _vs, det) = load_detector(&o.checkpoint, o.which, device)?;
    let kind = detect_input(&o.input)?;
    let sweeps = o.sweeps.unwrap_or_else(|| train_sweeps(&cfg.train)).max(1);
    let source: Arc<dyn ScanSource> = match kind {
        InputKind::Nuscenes => {
            let version = match &o.version {
                Some(v) => v.clone(),
                None => nuscenes_version(&o.input)?.ok_or_else(|| Error::data(&o.input, "no table version folder"))?,
            };
            Arc::new(NuScenesSource::open(NuScenesView {
                dataroot: o.input.clone(),
                version,
                split: o.split.clone(),
                sweeps,
                point_labels: false,
            })?)
        }
        InputKind::Waymo => Arc::new(WaymoDataset::open(
            &o.input,
            WaymoOptions { sweeps, every: 1, on_bad_scan: o.on_bad_scan, ..Default::default() },
        )?),
        InputKind::Mcap => {
            Arc::new(McapDataset::open(&o.input, McapOptions { topic: o.topic.clone(), sweeps, on_bad_scan: o.on_bad_scan })?)
        }
    };
    tracing::info!("predicting on {} ({} scans)", source.describe(), source.len());
    let keep_points = has_ext(&o.out, "mcap");
    let loader = LoaderConfig { on_bad_scan: o.on_bad_scan, ..cfg.loader.clone() };
    let (preds, skipped) = predict_source(&det, source.clone(), &loader, device, o.corrupt)?;
    if let Some(c) = o.corrupt {
        tracing::info!("every scan corrupted with {c} (docs/ROBUSTNESS.md)");
    }
    let boxes: usize = preds.iter().map(|(_, d)| d.len()).sum();
    if has_ext(&o.out, "json") {
        if kind != InputKind::Nuscenes {
            return Err(Error::data(
                &o.out,
                "nuScenes results need a nuScenes input (sample tokens and poses); write .bin or .mcap instead",
            ));
        }
        let mut eb: nus::EvalBoxes = (0..source.len()).map(|i| (source.id(i), Vec::new())).collect();
        for (meta, dets) in &preds {
            let v = eb.entry(meta.id.clone()).or_default();
            for d in dets.iter().take(500) {
                v.push(nuscenes_box(meta, d)?);
            }
        }
        nus::write_submission(&o.out, &Submission::new(ResultsMeta::lidar_only(), eb))?;
    } else if has_ext(&o.out, "bin") {
        let mut wb = Vec::new();
        for (meta, dets) in &preds {
            for d in dets {
                wb.push(waymo_box(meta, d).map_err(|_| {
                    Error::data(&o.out, "a Waymo Objects file needs a detector with Waymo types (TYPE_VEHICLE, ...); this one predicts nuScenes classes")
                })?);
            }
        }
        crate::data::waymo::objects::write_objects(&o.out, &waymo_objects(&wb))?;
    } else if keep_points {
        // Points are re-read per scan (the prediction pass keeps only grid-sampled copies).
        let mut w = McapSceneWriter::create(&o.out)?;
        let ids: std::collections::HashMap<String, usize> = (0..source.len()).map(|i| (source.id(i), i)).collect();
        for (k, (meta, dets)) in preds.iter().enumerate() {
            let t_ns = if meta.timestamp_us > 0 { meta.timestamp_us as u64 * 1000 } else { k as u64 * 100_000_000 };
            if let Some(&i) = ids.get(&meta.id) {
                let scan = source.load(i)?;
                w.write_point_cloud("/lidar/points", "lidar", t_ns, &scan.points)?;
            }
            let anns: Vec<Annotation> = dets
                .iter()
                .enumerate()
                .map(|(j, d)| Annotation {
                    bbox: d.bbox,
                    label: Some(d.label),
                    category: format!("{} {:.2}", label_name(d.label), d.score),
                    instance: format!("det{j}"),
                    num_lidar_pts: -1,
                    attribute: String::new(),
                    difficulty: 0,
                })
                .collect();
            w.write_boxes("/detections", "lidar", t_ns, &anns, true)?;
        }
        w.finish()?;
    } else {
        return Err(Error::data(&o.out, "unknown output type: use .json (nuScenes results), .bin (Waymo Objects) or .mcap"));
    }
    let skipped_list = write_skipped(&o.out, &skipped)?;
    Ok(PredictSummary { scans: preds.len(), boxes, skipped: skipped.len(), skipped_list })
}

/// `OUT.skipped_scans.jsonl`: one row per skipped scan (scan id, error naming the file), written
/// atomically; a stale list from an earlier run is removed when none were skipped.
fn write_skipped(out: &Path, skipped: &[SkippedScan]) -> Result<Option<PathBuf>> {
    let mut name = out.as_os_str().to_owned();
    name.push(".skipped_scans.jsonl");
    let path = PathBuf::from(name);
    if skipped.is_empty() {
        if path.exists() {
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
        }
        return Ok(None);
    }
    let mut text = String::new();
    for s in skipped {
        tracing::warn!("skipped bad scan {}: {}", s.scan, s.error);
        text.push_str(&serde_json::to_string(s).map_err(|e| Error::runtime(e.to_string()))?);
        text.push('\n');
    }
    crate::util::files::write_atomic(&path, text.as_bytes())?;
    Ok(Some(path))
}

fn label_name(l: BoxLabel) -> &'static str {
    crate::det::targets::Label(l).name()
}
