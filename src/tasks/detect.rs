//! `ghostpoint probe | finetune`: train a CenterPoint detector on a (pretrained) PTv3 encoder and
//! validate it with the official metrics.
//!
//! Reads top to bottom: resolve config → training subset (label fraction) → one pass over it for the
//! GT database and CBGS → detector (+ encoder weights) → (resume) → loop {lr, batch, loss, backward,
//! clip, AdamW, log, validate, checkpoint} → final validation written to `eval/`.
//!
//! Protocols (paper §4): `probe` freezes the encoder (eval mode, no gradients) and trains everything
//! after it from scratch; `finetune` trains end to end from the encoder weights (an optional lower
//! encoder lr); `finetune` without weights is the supervised-from-scratch row and `probe` without
//! weights the frozen-random-encoder control.
use crate::config::Validate;
use crate::data::loader::{Loader, LoaderConfig, OnBadScan, Prepare};
use crate::data::nuscenes::source::NuScenesSource;
use crate::data::scan::BoxLabel;
use crate::data::source::ScanSource;
use crate::det::decode::Detection;
use crate::det::infer::{det_batch, predict_shard, predict_source, prepare_sample, waymo_box, waymo_objects, DetSample, ShardPrediction};
use crate::det::loss::{collate_targets, detection_loss};
use crate::det::model::Detector;
use crate::det::targets::{GroupTargets, Label};
use crate::det::train_set::{cbgs_resample, label_subset, GtDatabase};
use crate::error::{Error, Result};
use crate::eval::nuscenes::{self as nus, DetectionConfig, GroundTruth, ResultsMeta, Submission};
use crate::eval::waymo::{self, WaymoConfig, WaymoEvalBox};
pub use crate::jobs::detect::{DetectConfig, Protocol};
use crate::records::detect::{DetectRow, LabelSubset, ValRow};
// Re-exported for `predict` and library users.
use crate::data::source::DataSource;
pub use crate::det::infer::{nuscenes_box, ScanMeta};
use crate::train::adamw::AdamW;
use crate::train::ckpt;
use crate::train::dist::{self, Ranks, World};
use crate::train::kit::{check_finite, optimizer_step, write_checkpoint, TrainState};
use crate::util::progress::timed;
use crate::nn::span;
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
use crate::util::{files, progress};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tch::nn::VarStore;
use tch::Device;

/// What a checkpoint's `state.json` records.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DetState {
    #[serde(flatten)]
    pub train: TrainState,
    /// Best validation score so far (NDS on nuScenes, L2 mAPH on Waymo) and its step.
    pub best_score: Option<f64>,
    pub best_step: Option<u64>,
}

/// Validation data: the source and (nuScenes) its ground truth.
pub struct ValSet {
    pub source: Arc<dyn ScanSource>,
    pub nuscenes_gt: Option<GroundTruth>,
    pub kind: ValKind,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValKind {
    Nuscenes,
    Waymo,
}

impl ValSet {
    pub fn open(src: &DataSource) -> Result<ValSet> {
        match src {
            DataSource::Nuscenes(view) => {
                let s = NuScenesSource::open(view.clone())?;
                let gt = crate::eval::nuscenes::ground_truth::nuscenes_ground_truth(&s.db, &view.split)?;
                Ok(ValSet { source: Arc::new(s), nuscenes_gt: Some(gt), kind: ValKind::Nuscenes })
            }
            // Validation scores every scan: a cut-off segment is an error, never skipped.
            DataSource::Waymo { .. } => {
                Ok(ValSet { source: src.open(OnBadScan::Error)?, nuscenes_gt: None, kind: ValKind::Waymo })
            }
            DataSource::Mcap { .. } => Err(Error::config("val", "MCAP logs have no labels to validate against")),
        }
    }
}

/// The result of one validation pass.
#[derive(Debug)]
pub struct Validation {
    /// NDS (nuScenes) or LEVEL_2 mAPH (Waymo): the model-selection score.
    pub score: f64,
    pub row: ValRow,
    pub nuscenes: Option<(Submission, nus::Evaluation)>,
    pub waymo: Option<(Vec<WaymoEvalBox>, waymo::WaymoMetrics)>,
}

/// Validate: predict every val scan and compute the official metrics.
pub fn validate(det: &Detector, val: &ValSet, cfg: &DetectConfig, device: Device) -> Result<Validation> {
    let t0 = Instant::now();
    // Validation scores every scan: a bad one is an error whatever `loader.on_bad_scan` says.
    let (preds, _) =
        predict_source(det, val.source.clone(), &LoaderConfig { on_bad_scan: OnBadScan::Error, ..cfg.loader.clone() }, device, None)?;
    score(preds, val, cfg, t0)
}

/// Validate as ranks: each predicts its shard of the val scans (torch's `DistributedSampler` rule);
/// rank 0 gathers the predictions, puts them in the val order (dropping the padded repeats) and
/// scores them as [`validate`] does. The other ranks get `None`.
pub fn validate_sharded(det: &Detector, val: &ValSet, cfg: &DetectConfig, device: Device, world: &World) -> Result<Option<Validation>> {
    if !world.distributed() {
        return validate(det, val, cfg, device).map(Some);
    }
    let t0 = Instant::now();
    let mine = predict_shard(det, val.source.clone(), &cfg.loader, device, (world.rank, world.size))?;
    let Some(parts) = dist::gather_on_main(world, mine)? else { return Ok(None) };
    let mut all: Vec<ShardPrediction> = parts.into_iter().flatten().collect();
    all.sort_by_key(|p| p.index);
    all.dedup_by_key(|p| p.index);
    score(all.into_iter().map(|p| (p.meta, p.dets)).collect(), val, cfg, t0).map(Some)
}

/// The official metrics of `preds` (in the val order) and the validation row.
fn score(preds: Vec<(ScanMeta, Vec<Detection>)>, val: &ValSet, cfg: &DetectConfig, t0: Instant) -> Result<Validation> {
    match val.kind {
        ValKind::Nuscenes => {
            let gt = val.nuscenes_gt.as_ref().ok_or_else(|| Error::runtime("nuScenes validation without ground truth"))?;
            let dcfg = match &cfg.nuscenes_eval {
                Some(p) => DetectionConfig::from_json_file(p)?,
                None => DetectionConfig::default(),
            };
            let mut boxes: nus::EvalBoxes = gt.samples.keys().map(|k| (k.clone(), Vec::new())).collect();
            for (meta, dets) in &preds {
                let v = boxes.entry(meta.id.clone()).or_default();
                for d in dets.iter().take(dcfg.max_boxes_per_sample) {
                    v.push(nuscenes_box(meta, d)?);
                }
            }
            let sub = Submission::new(ResultsMeta::lidar_only(), boxes);
            let ev = nus::evaluate(gt, &sub, &dcfg)?;
            let m = &ev.metrics;
            let car = m
                .label_aps
                .get(&crate::data::classes::DetClass::Car)
                .and_then(|aps| dcfg.dist_ths.iter().position(|t| (*t - 2.0).abs() < 1e-9).map(|i| aps[i]));
            let row = ValRow {
                map: Some(m.mean_ap()),
                nds: Some(m.nd_score()),
                car_ap_2m: car,
                class_ap: m.mean_dist_aps().into_iter().map(|(c, ap)| (c.name().to_string(), ap)).collect(),
                scans: preds.len(),
                time_s: t0.elapsed().as_secs_f64(),
                ..Default::default()
            };
            Ok(Validation { score: m.nd_score(), row, nuscenes: Some((sub, ev)), waymo: None })
        }
        ValKind::Waymo => {
            let mut gt = Vec::new();
            let mut pr = Vec::new();
            for (meta, dets) in &preds {
                for a in &meta.boxes {
                    if let Some(BoxLabel::Waymo(t)) = a.label {
                        gt.push(WaymoEvalBox {
                            context_name: meta.scene.clone(),
                            timestamp_micros: meta.timestamp_us,
                            object_type: t,
                            bbox: a.bbox,
                            score: 1.0,
                            num_lidar_points_in_box: a.num_lidar_pts.clamp(0, i32::MAX as i64) as i32,
                            detection_difficulty_level: a.difficulty,
                        });
                    }
                }
                for d in dets {
                    pr.push(waymo_box(meta, d)?);
                }
            }
            let metrics = waymo::evaluate(&gt, &pr, &WaymoConfig::default())?;
            let (l1, l2) = (metrics.all_ns(waymo::Level::L1), metrics.all_ns(waymo::Level::L2));
            let row = ValRow {
                map_l1: l1.map(|v| v.0),
                maph_l1: l1.map(|v| v.1),
                map_l2: l2.map(|v| v.0),
                maph_l2: l2.map(|v| v.1),
                scans: preds.len(),
                time_s: t0.elapsed().as_secs_f64(),
                ..Default::default()
            };
            Ok(Validation { score: l2.map(|v| v.1).unwrap_or(0.0), row, nuscenes: None, waymo: Some((pr, metrics)) })
        }
    }
}

/// Write a validation's official outputs into `dir`: nuScenes `results_nusc.json`,
/// `metrics_summary.json`, `metrics_details.json`; Waymo `pred.bin` (Objects) and `waymo_metrics.json`.
pub fn write_validation(dir: &Path, v: &Validation) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    if let Some((sub, ev)) = &v.nuscenes {
        nus::write_submission(dir.join("results_nusc.json"), sub)?;
        nus::write_outputs(dir, ev)?;
    }
    if let Some((preds, metrics)) = &v.waymo {
        crate::data::waymo::objects::write_objects(dir.join("pred.bin"), &waymo_objects(preds))?;
        metrics.write_json(dir.join("waymo_metrics.json"))?;
    }
    Ok(())
}

/// How the encoder is initialised and trained.
#[derive(Debug, Clone)]
pub struct DetectArgs {
    pub protocol: Protocol,
    pub encoder: Option<PathBuf>,
}

/// The pretraining method recorded beside an encoder (its run's `run.json`), for reports.
/// Without one: `scratch` / `random`, with `-cnn` for the sparse CNN (`cnn`).
pub(crate) fn encoder_method(encoder: Option<&Path>, protocol: Protocol, cnn: bool) -> (String, Option<String>) {
    let suffix = if cnn { "-cnn" } else { "" };
    match encoder {
        None => (format!("{}{suffix}", if protocol == Protocol::Probe { "random" } else { "scratch" }), None),
        Some(p) => {
            let run = p.parent().map(|d| d.to_path_buf()).unwrap_or_default();
            let method = files::read_json::<RunInfo>(run.join("run.json"))
                .ok()
                .and_then(|i| i.method)
                .unwrap_or_else(|| "pretrained".into());
            (method, Some(run.display().to_string()))
        }
    }
}

/// What a transfer run (detection, extent or segmentation) records when it starts, each file once:
/// `run.json` (`info` with the label fraction and the dataset filled in) and `label_subset.json`, the
/// labelled scans by id (the same on resume: seed and fraction cannot change). Returns the labelled
/// subset (label efficiency: max(1, round(f·N)) scans chosen with the seed).
pub(crate) fn record_transfer(run: &RunDir, new_run: bool, info: RunInfo, train_src: &dyn ScanSource, fraction: f64, seed: u64) -> Result<Vec<usize>> {
    if new_run || !run.join("run.json").exists() {
        run.write_info(&RunInfo { label_fraction: Some(fraction), dataset: Some(train_src.describe()), ..info })?;
    }
    let subset = label_subset(train_src.len(), fraction, seed);
    if new_run || !run.join("label_subset.json").exists() {
        let ids: Vec<String> = subset.iter().map(|&i| train_src.id(i)).collect();
        let rec = LabelSubset { fraction, seed, of: train_src.len(), count: ids.len(), sample_tokens: ids };
        files::write_json_atomic(run.join("label_subset.json"), &rec)?;
    }
    Ok(subset)
}

/// Write `ckpt/step_N` for the current step (LATEST points at it; BEST too when `best`).
fn save_checkpoint(run: &RunDir, vs: &VarStore, opt: &AdamW, state: &DetState, best: bool) -> Result<()> {
    if !run.writes() {
        return Ok(());
    }
    write_checkpoint(&run.join("ckpt"), state.train.step, best, &[("model.safetensors", vs)], Some(opt), state).map(|_| ())
}

/// One pass over the labelled scans `subset`: the GT database (with GT sampling) and the epoch order
/// (CBGS-resampled, or `subset` itself).
fn gt_pass(cfg: &DetectConfig, train_src: &dyn ScanSource, subset: &[usize], show: bool) -> Result<(GtDatabase, Vec<usize>)> {
    let mut db = GtDatabase::default();
    let mut order = subset.to_vec();
    if cfg.gt_sampling.is_none() && !cfg.cbgs {
        return Ok((db, order));
    }
    let all: Vec<Label> = cfg.model.head.groups.iter().flat_map(|g| g.classes.iter().copied()).collect();
    let mut classes = Vec::with_capacity(subset.len());
    let bar = if show { progress::bar(subset.len() as u64, "gt database") } else { indicatif::ProgressBar::hidden() };
    for &i in subset {
        let scan = train_src.load(i)?;
        if let Some(g) = &cfg.gt_sampling {
            db.add_scan(&scan, g);
        }
        classes.push(scan.boxes.iter().filter(|a| a.num_lidar_pts != 0).filter_map(|a| a.label.map(Label)).collect::<Vec<_>>());
        bar.inc(1);
    }
    bar.finish_and_clear();
    if cfg.cbgs {
        order = cbgs_resample(subset, &classes, &all, cfg.seed);
        tracing::info!("CBGS: {} → {} scans an epoch", subset.len(), order.len());
    }
    if cfg.gt_sampling.is_some() {
        tracing::info!("GT database: {} objects", db.len());
    }
    Ok((db, order))
}

/// One micro-batch's loss and backward: the batch's terms (total, heatmap, bbox: summed over ranks
/// when the loss is spread over them) and the timings (s: encoder, BEV + head, backward).
struct MicroOut {
    terms: [f64; 3],
    t_enc: f64,
    t_head: f64,
    t_bw: f64,
}

#[allow(clippy::too_many_arguments)]
fn micro_step(
    det: &Detector,
    cfg: &DetectConfig,
    samples: &[&DetSample],
    rng: &mut Rng,
    frozen: bool,
    scale: f64,
    step: u64,
    ckpt_dir: &Path,
    device: Device,
) -> Result<MicroOut> {
    let grid = cfg.model.grid();
    let pb = det_batch(&det.cfg, samples, device)?;
    let out = det.forward(&pb, rng, true, frozen)?;
    let targets: Vec<&[GroupTargets]> = samples.iter().map(|s| s.targets.as_slice()).collect();
    let tb = collate_targets(&targets, &cfg.model.head, grid.height, grid.width, device)?;
    let loss = detection_loss(&out, &tb, &cfg.model.head)?;
    // This rank's shares of the batch loss, and the batch's terms for the row.
    let v = span::sum_values(&[loss.total.double_value(&[]), loss.heatmap, loss.bbox])?;
    check_finite(v[0], step, &format!("heatmap {} bbox {}", v[1], v[2]), ckpt_dir)?;
    let t = timed("backward");
    (loss.total * scale).backward();
    Ok(MicroOut { terms: [v[0], v[1], v[2]], t_enc: out.t_encoder, t_head: out.t_bev_head, t_bw: t.ms() / 1e3 })
}

/// Load the newest valid checkpoint of run `r` (LATEST, else older ones, else a pre-manifest
/// `ckpt/last`) into the detector, optimizer and state, its place in the epoch converted to this
/// world size; none at all (killed before the first): step 0 in the same directory.
fn resume_from(
    r: &Path,
    vs: &mut VarStore,
    opt: &mut AdamW,
    state: &mut DetState,
    ranks: &Ranks,
    cfg: &DetectConfig,
    device: Device,
) -> Result<()> {
    match ckpt::find(&r.join("ckpt"), ckpt::LATEST, Some("last"))? {
        Some(found) => {
            let ck = found.dir;
            ckpt::load_exact(vs, &ck.join("model.safetensors"))?;
            opt.load(&ck.join("optim.safetensors"), device)?;
            *state = files::read_json(ck.join("state.json"))?;
            state.train.batch_in_epoch = dist::resume_position(&state.train, cfg.loader.batch_size, &ranks.shard)?;
            eprintln!("resuming from {} at step {}", ck.display(), state.train.step);
        }
        None => eprintln!("note: {} holds no checkpoint yet; starting from step 0", r.display()),
    }
    Ok(())
}

/// Train a detector; returns the run directory.
///
/// Run directories follow pretraining's rules (fresh / `force` / `resume`, locked; on resume only the
/// settings of `RESUME_MAY_CHANGE` may differ and nothing is rewritten before the checkpoint loads).
pub fn run(cfg: DetectConfig, args: DetectArgs, run_dir: Option<&Path>, resume: Option<&Path>, force: bool) -> Result<PathBuf> {
    cfg.validate()?;
    // Launched as ranks (torchrun): rank 0 writes the run and validates; every rank trains its shard.
    let (ranks, Started { run, changed, new_run }, device) = dist::start(args.protocol.name(), &cfg, run_dir, resume, force)?;
    let train_src = cfg.train.open(cfg.loader.on_bad_scan)?;
    let cnn = matches!(cfg.model.encoder, crate::det::config::EncoderConfig::Spunet(_));
    let (method, parent) = encoder_method(args.encoder.as_deref(), args.protocol, cnn);
    let info = RunInfo {
        method: Some(method.clone()),
        protocol: Some(args.protocol.name().into()),
        parent_run: parent,
        world_size: ranks.world.size,
        ..RunInfo::new(args.protocol.name())
    };
    let subset = record_transfer(&run, new_run, info, train_src.as_ref(), cfg.label_fraction, cfg.seed)?;
    tracing::info!("{} on {} labelled scans of {} ({method} encoder)", args.protocol.name(), subset.len(), train_src.describe());

    let (db, order) = gt_pass(&cfg, train_src.as_ref(), &subset, run.writes())?;
    let db = Arc::new(db);

    let (mcfg, augs, gcfg) = (cfg.model.clone(), cfg.augments.clone(), cfg.gt_sampling.clone());
    let db2 = db.clone();
    // An empty scan is bad (error or skip, by `loader.on_bad_scan`); a sparse one (< 16 voxels)
    // is left out of its batch and counted.
    let prepare: Prepare<Option<DetSample>> = Arc::new(move |scan, rng: &mut Rng| {
        if scan.points.is_empty() {
            return Err(crate::data::loader::empty_scan_error(&scan));
        }
        prepare_sample(scan, &mcfg, &augs, gcfg.as_ref().map(|g| (db2.as_ref(), g)), rng).map_err(Into::into)
    });
    // The schedule spans the global batches of an epoch, whatever the world size.
    let total = cfg.optim.total_steps(crate::data::loader::batches_per_epoch(order.len(), &cfg.loader));
    let loader = Loader::new(train_src.clone(), ranks.micro_loader(&cfg.loader), cfg.seed, prepare)
        .with_subset(order)
        .with_shard(ranks.world.rank, ranks.world.size);
    let val = cfg.val.as_ref().map(ValSet::open).transpose()?;

    tch::manual_seed(cfg.seed as i64);
    let mut vs = VarStore::new(device);
    let det = Detector::new(&vs.root(), &cfg.model)?;
    if let Some(enc) = &args.encoder {
        let rep = det.load_encoder(&vs, enc)?;
        tracing::info!("encoder weights from {} ({} unused entries)", enc.display(), rep.unexpected.len());
    }
    let mut opt = AdamW::new(cfg.optim.adamw);
    let mut state = DetState { train: TrainState::new(total, cfg.seed), best_score: None, best_step: None };
    if let Some(r) = resume {
        resume_from(r, &mut vs, &mut opt, &mut state, &ranks, &cfg, device)?;
        if run.writes() {
            for f in ["metrics.jsonl", "val.jsonl", "skipped_scans.jsonl"] {
                crate::util::rundir::trim_jsonl(&run.join(f), state.train.step)?;
            }
        }
        run.write_config(&cfg)?;
        run.record_resume(state.train.step, &changed)?;
    }
    state.train.layout = ranks.layout();
    // DDP's start: rank 0's weights everywhere (they already agree when seeded alike).
    dist::broadcast_params(&ranks.world, &vs)?;
    let Ranks { world, shard } = ranks;
    let frozen = args.protocol == Protocol::Probe;
    let lr_scale: Vec<(&str, f64)> = if frozen { vec![] } else { vec![("encoder.", cfg.optim.encoder_lr_scale)] };
    let accum = shard.accum;
    let mut run = run;
    let bar = if run.writes() { progress::bar(total, args.protocol.name()) } else { indicatif::ProgressBar::hidden() };
    bar.set_position(state.train.step);
    let mut micro = state.train.step * accum;
    let mut skipped = 0usize;
    let start_step = state.train.step;
    let collective_loss = world.distributed() && (cfg.dist.sync_bn || cfg.dist.sync_marginals);
    let mut saved_at = None;
    // Validate; returns the validation and whether it is the best so far (the caller's checkpoint
    // then becomes BEST). Every rank predicts its shard; rank 0 scores and records, the others wait
    // for it at a barrier.
    let do_validate = |det: &Detector, state: &mut DetState, run: &RunDir| -> Result<(Option<Validation>, bool)> {
        let Some(val) = &val else { return Ok((None, false)) };
        let v = {
            let _span = tracing::info_span!("validate", step = state.train.step).entered();
            validate_sharded(det, val, &cfg, device, &world)?
        };
        let Some(v) = v.filter(|_| run.writes()) else {
            world.barrier().map_err(|e| Error::runtime(format!("distributed: waiting for rank 0's validation: {e}")))?;
            return Ok((None, false));
        };
        let row = ValRow { step: state.train.step, ..v.row.clone() };
        append_jsonl(&run.join("val.jsonl"), &row)?;
        let best = state.best_score.is_none_or(|b| v.score > b);
        if best {
            state.best_score = Some(v.score);
            state.best_step = Some(state.train.step);
        }
        tracing::info!("validation at step {}: {:?}", state.train.step, row.headline());
        world.barrier().map_err(|e| Error::runtime(format!("distributed: after validation: {e}")))?;
        Ok((Some(v), best))
    };
    let mut sync = dist::GradSync::new(&world, &vs, &cfg.dist)?;
    'outer: while state.train.step < total {
        let mut it = loader.epoch(state.train.epoch, state.train.batch_in_epoch);
        loop {
            let _step = tracing::info_span!("step", n = state.train.step + 1).entered();
            let t_load = timed("load");
            let Some(batch) = it.next() else { break };
            let load_ms = t_load.ms();
            let batch = batch?;
            run.record_skipped(state.train.step + 1, &loader.take_skipped())?;
            state.train.batch_in_epoch = it.position();
            let samples: Vec<&DetSample> = batch.iter().flatten().collect();
            skipped += batch.len() - samples.len();
            let step = state.train.step;
            let lr = cfg.optim.lr_at(step, total);
            // The step's generator, the same in every micro-batch and on every rank; each scan's
            // drop-path rows come from its own key (`DetSample::key`).
            let mut rng = Rng::derived(cfg.seed, &[0x4445_5443, step]);
            let t_fw = Instant::now();
            let (mut t_enc, mut t_head, mut t_bw) = (0.0, 0.0, 0.0);
            // With collectives inside the loss every rank must run it: all skip a micro-batch that
            // left any rank without a scan.
            let skip = if collective_loss { !dist::every_rank(&world, !samples.is_empty())? } else { samples.is_empty() };
            let (lv, hm, bx) = if skip {
                (0.0, 0.0, 0.0)
            } else {
                let scale = span::size() as f64 / accum as f64;
                sync.before_backward((micro + 1) % accum == 0)?;
                let m = micro_step(&det, &cfg, &samples, &mut rng, frozen, scale, step, &run.join("ckpt"), device)?;
                (t_enc, t_head, t_bw) = (m.t_enc, m.t_head, m.t_bw);
                (m.terms[0], m.terms[1], m.terms[2])
            };
            let fwbw_ms = t_fw.elapsed().as_secs_f64() * 1e3;
            micro += 1;
            if micro % accum != 0 {
                continue;
            }
            sync.average(&vs)?;
            let grad_norm = optimizer_step(&vs, &mut opt, lr, &lr_scale, cfg.optim.grad_clip);
            dist::broadcast_buffers(&world, &vs)?;
            state.train.step += 1;
            if cfg.dist.check_every > 0 && state.train.step.is_multiple_of(cfg.dist.check_every) {
                dist::check_in_step(&world, &vs, state.train.step, "detector")?;
            }
            let pasted: usize = samples.iter().map(|s| s.pasted).sum();
            run.log_metrics(&DetectRow {
                step: state.train.step,
                epoch: state.train.epoch,
                lr,
                loss_total: lv,
                loss_heatmap: hm,
                loss_bbox: bx,
                grad_norm,
                scans: samples.len(),
                gt_pasted: pasted,
                skipped_scans: skipped,
                load_ms,
                step_ms: fwbw_ms,
                encoder_ms: t_enc * 1e3,
                bev_head_ms: t_head * 1e3,
                backward_ms: t_bw * 1e3,
            })?;
            bar.set_message(format!("loss {lv:.3} hm {hm:.3} box {bx:.3}"));
            bar.inc(1);
            let val_now = cfg.val_every > 0 && state.train.step % cfg.val_every == 0 && state.train.step < total;
            let best = val_now && bar.suspend(|| do_validate(&det, &mut state, &run))?.1;
            if val_now || (cfg.checkpoint_every > 0 && state.train.step % cfg.checkpoint_every == 0) {
                save_checkpoint(&run, &vs, &opt, &state, best)?;
                saved_at = Some(state.train.step);
            }
            if let Some(sig) = dist::agreed_signal(&world, crate::util::signal::pending())? {
                bar.finish_and_clear();
                if saved_at != Some(state.train.step) {
                    save_checkpoint(&run, &vs, &opt, &state, false)?;
                }
                return Err(crate::util::signal::interrupted(sig, state.train.step, &run.path).into());
            }
            if state.train.step >= total {
                break 'outer;
            }
            if cfg.stop_after.is_some_and(|n| state.train.step - start_step >= n) {
                bar.finish_and_clear();
                if saved_at != Some(state.train.step) {
                    save_checkpoint(&run, &vs, &opt, &state, false)?;
                }
                println!(
                    "stopped after {} steps at step {} of {total} (stop_after); continue with --resume {}",
                    state.train.step - start_step,
                    state.train.step,
                    run.path.display()
                );
                return Ok(run.path.clone());
            }
        }
        state.train.epoch += 1;
        state.train.batch_in_epoch = 0;
    }
    bar.finish_and_clear();
    if skipped > 0 {
        tracing::warn!("{skipped} training scan(s) had fewer than 16 voxels in range and were skipped");
    }
    dist::check_in_step(&world, &vs, state.train.step, "detector")?;
    let (final_val, best) = do_validate(&det, &mut state, &run)?;
    save_checkpoint(&run, &vs, &opt, &state, best)?;
    if let Some(v) = &final_val {
        write_validation(&run.join("eval"), v)?;
        if let Some((_, ev)) = &v.nuscenes {
            println!("{}", nus::render_summary(&ev.metrics));
        }
        if let Some((_, m)) = &v.waymo {
            println!("{}", m.render());
        }
    }
    Ok(run.path.clone())
}

fn append_jsonl<T: Serialize>(path: &Path, row: &T) -> Result<()> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| Error::io(path, e))?;
    let line = serde_json::to_string(row).map_err(|e| Error::runtime(format!("{}: {e}", path.display())))?;
    writeln!(f, "{line}").map_err(|e| Error::io(path, e))
}
