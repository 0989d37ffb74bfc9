//! `ghostpoint probe --task semseg|panoptic` (frozen encoder) and `finetune --task semseg|panoptic`
//! (end to end): train the segmentation head ([`crate::seg`]) on the lidarseg (and panoptic) labels
//! of a nuScenes tree, predict every keyframe of the val split in the devkit's submission layouts,
//! and score them with `eval lidarseg` (and `eval panoptic`).
//!
//! Reads top to bottom: config → training subset (label fraction) → model (encoder weights) →
//! (resume) → loop {lr, batch, encoder, head, CE + Lovász, backward, clip, AdamW, log, checkpoint}
//! → validation: per keyframe crop → grid sample → encoder → head (→ offsets → instances) → a label
//! for every file point → `eval/predictions/lidarseg/<split>/<token>_lidarseg.bin` (and
//! `panoptic/<split>/<token>_panoptic.npz`) → `eval/lidarseg_metrics.json` (and `panoptic_metrics.json`).
use crate::config::Validate;
use crate::data::loader::{Loader, OnBadScan, Prepare};
use crate::data::nuscenes::db::NuScenesDb;
use crate::data::scan::{Point, Scan};
use crate::data::source::DataSource;
use crate::data::transforms::{augment, inside, Augment};
use crate::det::infer::batch_of;
use crate::error::{Error, Result};
use crate::geom::voxel::grid_sample;
use crate::jobs::detect::Protocol;
use crate::jobs::seg::SegConfig;
use crate::nn::ptv3::Ptv3;
use crate::records::detect::SegRow;
use crate::seg::head::{SegHead, SegOutput};
use crate::seg::labels::{labels_for_every_point, merge_table, panoptic_values};
use crate::seg::loss::seg_loss;
use crate::train::adamw::AdamW;
use crate::nn::span;
use crate::train::dist::{self, Ranks};
use crate::train::kit::{check_finite, epoch_loop_on, optimizer_step, start_single, write_checkpoint, LoopRanks, Stepped, TrainState};
use crate::util::progress::{self, timed};
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Which segmentation is trained and scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegTask {
    Semseg,
    Panoptic,
}

impl SegTask {
    pub fn name(self) -> &'static str {
        match self {
            SegTask::Semseg => "semseg",
            SegTask::Panoptic => "panoptic",
        }
    }
}

/// One prepared training scan: grid-sampled points, their challenge classes (0 = ignore) and, for
/// panoptic, each thing point's offset to its instance centre (None elsewhere).
#[derive(Debug)]
pub struct SegSample {
    pub points: Vec<Point>,
    pub grid: Vec<[i32; 3]>,
    pub labels: Vec<u8>,
    pub offsets: Option<Vec<Option<[f32; 3]>>>,
    /// The scan's random key, from its loader stream: PTv3's drop path draws its rows from it, so a
    /// scan's draw does not depend on its batch-mates (or on which rank holds it).
    pub key: u64,
}

/// Grid sample (one random point a voxel, as Pointcept's training GridSample) `points`; the kept rows
/// and their grid cells, or None under 16 points.
fn sample(points: &[Point], cell: f64, rng: Option<&mut Rng>, id: &str) -> Result<Option<(Vec<usize>, Vec<[i32; 3]>, Vec<u32>)>> {
    let gs = grid_sample(points.iter().map(|p| [p[0], p[1], p[2]]), cell as f32, rng).map_err(|e| Error::data(id, e.to_string()))?;
    if gs.kept.len() < 16 {
        return Ok(None);
    }
    let o = gs.origin;
    let grid = gs.grid_coord.iter().map(|g| [g[0] + o[0] as i32, g[1] + o[1] as i32, g[2] + o[2] as i32]).collect();
    Ok(Some((gs.kept, grid, gs.inverse)))
}

/// Augment → grid sample → merged labels (and instance-centre offsets) of the kept points.
fn prepare(mut scan: Scan, cfg: &SegConfig, task: SegTask, merge: &[u8; 256], augs: &[Augment], rng: &mut Rng) -> Result<Option<SegSample>> {
    if scan.semantic.is_none() {
        return Err(Error::data(&scan.id, "no lidarseg labels: the tree needs lidarseg.json and its label files"));
    }
    if task == SegTask::Panoptic && scan.panoptic.is_none() {
        return Err(Error::data(&scan.id, "no panoptic labels: the tree needs panoptic.json and its label files"));
    }
    augment(&mut scan, augs, rng);
    let Some((kept, grid, _)) = sample(&scan.points, cfg.encoder.grid_size, Some(rng), &scan.id)? else { return Ok(None) };
    let sem = scan.semantic.as_ref().expect("checked above");
    let labels: Vec<u8> = kept.iter().map(|&i| merge[sem[i] as usize]).collect();
    let offsets = match task {
        SegTask::Semseg => None,
        SegTask::Panoptic => Some(centre_offsets(&scan, merge, &kept)),
    };
    Ok(Some(SegSample { points: kept.iter().map(|&i| scan.points[i]).collect(), labels, grid, offsets, key: rng.next_u64() }))
}

/// For each kept point of a thing instance (panoptic instance > 0, merged class 1–10), the vector to
/// the mean of that instance's points in the scan.
fn centre_offsets(scan: &Scan, merge: &[u8; 256], kept: &[usize]) -> Vec<Option<[f32; 3]>> {
    let pan = scan.panoptic.as_ref().expect("checked by prepare");
    let is_instance = |v: u16| v % 1000 > 0 && crate::data::classes::lidarseg_is_thing(merge[(v / 1000) as usize % 256]);
    let mut sums: std::collections::HashMap<u16, ([f64; 3], f64)> = Default::default();
    for (p, &v) in scan.points.iter().zip(pan) {
        if is_instance(v) {
            let e = sums.entry(v).or_default();
            (0..3).for_each(|a| e.0[a] += p[a] as f64);
            e.1 += 1.0;
        }
    }
    kept.iter()
        .map(|&i| {
            let v = pan[i];
            let (s, n) = sums.get(&v).filter(|_| is_instance(v))?;
            let p = &scan.points[i];
            Some([(s[0] / n) as f32 - p[0], (s[1] / n) as f32 - p[1], (s[2] / n) as f32 - p[2]])
        })
        .collect()
}

/// The encoder and the head, under `encoder.*` and `seg.*`.
pub struct SegProbe {
    pub encoder: Ptv3,
    pub head: SegHead,
    /// Whether the encoder is trained (finetune) or frozen in eval mode (probe).
    pub train_encoder: bool,
}

impl SegProbe {
    pub fn new(vs: &VarStore, cfg: &SegConfig, protocol: Protocol, task: SegTask) -> Result<SegProbe> {
        let (c_up, c_emb) = cfg.channels()?;
        let encoder = Ptv3::new(&(vs.root() / "encoder"), &cfg.encoder)?;
        let head = SegHead::new(&(vs.root() / "seg"), cfg.head, c_up, c_emb, task == SegTask::Panoptic);
        Ok(SegProbe { encoder, head, train_encoder: protocol == Protocol::Finetune })
    }

    /// Whether the head has the offset branch.
    pub fn panoptic(&self) -> bool {
        self.head.has_offset()
    }

    /// The head's outputs for the batch's grid-sampled points and the encoder's seconds; `keys`
    /// (one a scan) give each scan its own drop-path rows when the encoder trains.
    pub fn forward<'a>(
        &self,
        parts: impl Iterator<Item = (&'a [Point], &'a [[i32; 3]])>,
        keys: Option<&[u64]>,
        device: Device,
        rng: &mut Rng,
        train: bool,
    ) -> Result<(SegOutput, f64)> {
        let pb = batch_of(parts, device)?;
        let pb = match keys {
            Some(k) => pb.with_keys(k)?,
            None => pb,
        };
        let t = timed("encoder");
        let out = if self.train_encoder && train {
            self.encoder.forward(&pb, rng, true)?
        } else {
            tch::no_grad(|| self.encoder.forward(&pb, rng, false))?
        };
        let t_enc = t.ms() / 1e3;
        Ok((self.head.forward(&out)?, t_enc))
    }
}

/// Where a nuScenes source's keyframes are: for each sample token, its LIDAR_TOP sample_data token
/// and the number of points of its file.
struct Keyframes {
    db: NuScenesDb,
    split: String,
}

impl Keyframes {
    fn open(src: &DataSource) -> Result<Keyframes> {
        let DataSource::Nuscenes(v) = src else { return Err(Error::config("val", "segmentation validates on a nuScenes tree")) };
        Ok(Keyframes { db: NuScenesDb::load(&v.dataroot, &v.version)?, split: v.split.clone() })
    }

    /// (sample_data token, points of the keyframe file) of sample `token`.
    fn of(&self, token: &str) -> Result<(String, usize)> {
        let si = *self.db.idx.sample.get(token).ok_or_else(|| Error::data(self.db.version_dir().join("sample.json"), format!("no sample {token}")))?;
        let sd = self.db.lidar_of(si)?;
        let path = self.db.dataroot.join(&sd.filename);
        let bytes = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?.len() as usize;
        Ok((sd.token.clone(), bytes / 20))
    }
}

/// Predict the keyframes of `val` that shard `(rank, world)` holds (every `world`-th from `rank`;
/// all of them for one process) into `dir/lidarseg/<split>/` (and `dir/panoptic/<split>/`); returns
/// the number predicted. Each keyframe's files are its own, so ranks write side by side.
fn predict_split(
    probe: &SegProbe,
    cfg: &SegConfig,
    val: &DataSource,
    frames: &Keyframes,
    dir: &Path,
    device: Device,
    (rank, world): (usize, usize),
) -> Result<usize> {
    let src = val.open(OnBadScan::Error)?;
    let seg_dir = dir.join("lidarseg").join(&frames.split);
    let pan_dir = dir.join("panoptic").join(&frames.split);
    for d in [&seg_dir, &pan_dir].into_iter().take(if probe.panoptic() { 2 } else { 1 }) {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    let mine: Vec<usize> = (rank..src.len()).step_by(world).collect();
    let bar = if rank == 0 { progress::bar(mine.len() as u64, "segmentation validation") } else { indicatif::ProgressBar::hidden() };
    let mut overflow = 0;
    for &i in &mine {
        let scan = src.load(i)?;
        let (sd, rows) = frames.of(&scan.id)?;
        let key: Vec<Point> = scan.points.iter().take(rows).copied().collect();
        if key.len() != rows || key.iter().any(|p| p[4] != 0.0) {
            return Err(Error::data(
                src.file(i).unwrap_or(scan.id.clone()),
                format!("the loader kept {} keyframe points of the file's {rows} (non-finite rows dropped): a prediction must cover every row", key.iter().filter(|p| p[4] == 0.0).count()),
            ));
        }
        let pred = predict_scan(probe, cfg, &key, device, &scan.id)?;
        crate::util::files::write_atomic(seg_dir.join(format!("{sd}_lidarseg.bin")), &pred.classes)?;
        if let Some(values) = pred.panoptic {
            crate::util::files::write_atomic(pan_dir.join(format!("{sd}_panoptic.npz")), &crate::util::npz::npz_u16(&values)?)?;
        }
        overflow += pred.overflow;
        bar.inc(1);
    }
    bar.finish_and_clear();
    if overflow > 0 {
        tracing::warn!("{overflow} thing points beyond a scan's 999 instances were written as instance 0");
    }
    Ok(mine.len())
}

/// One keyframe's predictions, one entry a file point.
struct ScanPrediction {
    classes: Vec<u8>,
    panoptic: Option<Vec<u16>>,
    overflow: usize,
}

/// Classes 1–16 (and panoptic values) for every point of one keyframe, in file order.
fn predict_scan(probe: &SegProbe, cfg: &SegConfig, points: &[Point], device: Device, id: &str) -> Result<ScanPrediction> {
    let r = cfg.range;
    let inside_mask: Vec<bool> = points.iter().map(|p| inside(p, [r[0], r[1], r[2]], [r[3], r[4], r[5]])).collect();
    let cropped: Vec<Point> = points.iter().zip(&inside_mask).filter(|(_, &k)| k).map(|(p, _)| *p).collect();
    let xyz: Vec<[f32; 3]> = points.iter().map(|p| [p[0], p[1], p[2]]).collect();
    // Without rng the first point of each voxel is kept (deterministic validation).
    let Some((kept, grid, inverse)) = sample(&cropped, cfg.encoder.grid_size, None, id)? else {
        return Err(Error::data(id, "fewer than 16 voxels inside `range`: the keyframe cannot be segmented"));
    };
    let pts: Vec<Point> = kept.iter().map(|&i| cropped[i]).collect();
    let mut rng = Rng::new(0);
    let (out, _) = tch::no_grad(|| probe.forward(std::iter::once((pts.as_slice(), grid.as_slice())), None, device, &mut rng, false))?;
    let cls = out.logits.argmax(1, false).to(Device::Cpu) + 1;
    let sampled: Vec<u8> = Vec::<i64>::try_from(&cls).map_err(|e| Error::runtime(e.to_string()))?.into_iter().map(|c| c as u8).collect();
    let classes = labels_for_every_point(&xyz, &inside_mask, &inverse, &sampled);
    let (mut panoptic, mut overflow) = (None, 0);
    if let Some(off) = out.offset {
        let off = Vec::<f32>::try_from(off.to(Device::Cpu).flatten(0, -1)).map_err(|e| Error::runtime(e.to_string()))?;
        let centres: Vec<[f32; 3]> = pts.iter().enumerate().map(|(j, p)| [p[0] + off[3 * j], p[1] + off[3 * j + 1], p[2] + off[3 * j + 2]]).collect();
        let (values, n) = panoptic_values(&sampled, &centres, cfg.panoptic.k, cfg.panoptic.radius as f32);
        panoptic = Some(labels_for_every_point(&xyz, &inside_mask, &inverse, &values));
        overflow = n;
    }
    Ok(ScanPrediction { classes, panoptic, overflow })
}

type SegState = TrainState;

fn save_parts(run: &RunDir, vs: &VarStore, opt: &AdamW, state: &SegState) -> Result<()> {
    if !run.writes() {
        return Ok(());
    }
    write_checkpoint(&run.join("ckpt"), state.step, false, &[("model.safetensors", vs)], Some(opt), state).map(|_| ())
}

/// Where a run comes from and goes.
pub struct SegArgs<'a> {
    pub protocol: Protocol,
    pub task: SegTask,
    pub encoder: Option<&'a Path>,
}

/// Train and validate a segmentation probe / fine-tune; returns the run directory. Launched as ranks
/// (torchrun), every rank trains on its shard of each global batch and predicts its share of the
/// val keyframes; rank 0 writes the run and scores the predictions.
pub fn run(cfg: SegConfig, args: SegArgs, run_dir: Option<&Path>, resume: Option<&Path>, force: bool) -> Result<PathBuf> {
    let SegArgs { protocol, task, encoder } = args;
    cfg.validate()?;
    let command = format!("{}-{}", protocol.name(), task.name());
    let (ranks, Started { mut run, changed, new_run }, device) = dist::start(&command, &cfg, run_dir, resume, force)?;
    let train_src = cfg.train.open(cfg.loader.on_bad_scan)?;
    let (method, parent) = super::detect::encoder_method(encoder, protocol, false);
    let protocol_name = format!("{}-{}", task.name(), protocol.name());
    let info = RunInfo {
        method: Some(method),
        protocol: Some(protocol_name),
        parent_run: parent,
        world_size: ranks.world.size,
        ..RunInfo::new(&format!("{} --task {}", protocol.name(), task.name()))
    };
    let subset = super::detect::record_transfer(&run, new_run, info, train_src.as_ref(), cfg.label_fraction, cfg.seed)?;
    let (c2, augs, merge) = (cfg.clone(), cfg.augments.clone(), merge_table());
    let prep: Prepare<Option<SegSample>> = Arc::new(move |scan, rng: &mut Rng| {
        if scan.points.is_empty() {
            return Err(crate::data::loader::empty_scan_error(&scan));
        }
        prepare(scan, &c2, task, &merge, &augs, rng).map_err(Into::into)
    });
    // The schedule spans the global batches of an epoch, whatever the world size.
    let total = cfg.optim.total_steps(crate::data::loader::batches_per_epoch(subset.len(), &cfg.loader));
    let loader = Loader::new(train_src.clone(), ranks.micro_loader(&cfg.loader), cfg.seed, prep)
        .with_subset(subset)
        .with_shard(ranks.world.rank, ranks.world.size);

    tch::manual_seed(cfg.seed as i64);
    let mut vs = VarStore::new(device);
    let probe = SegProbe::new(&vs, &cfg, protocol, task)?;
    if let Some(enc) = encoder {
        crate::det::model::load_encoder(&probe.encoder, enc)?;
    }
    let mut opt = AdamW::new(cfg.optim.adamw);
    let mut state = TrainState::new(total, cfg.seed);
    start_single(&run, resume, &mut vs, &mut opt, &mut state, (&cfg, cfg.loader.batch_size), &changed, device, &ranks)?;
    train(&mut run, &vs, &probe, &mut opt, &mut state, &loader, &cfg, device, &ranks)?;
    dist::check_in_step(&ranks.world, &vs, state.step, "segmentation")?;
    save_parts(&run, &vs, &opt, &state)?;
    if let Some(val) = &cfg.val {
        let preds = run.join("eval").join("predictions");
        let frames = Keyframes::open(val)?;
        let world = &ranks.world;
        predict_split(&probe, &cfg, val, &frames, &preds, device, (world.rank, world.size))?;
        world.barrier().map_err(|e| Error::runtime(format!("distributed: waiting for every rank's predictions: {e}")))?;
        if run.writes() {
            score(val, &frames, &preds, &run.join("eval"), task)?;
        }
        world.barrier().map_err(|e| Error::runtime(format!("distributed: waiting for rank 0's scores: {e}")))?;
    }
    Ok(run.path.clone())
}

/// The segmentation task and protocol of a run directory (its `run.json` `protocol`, e.g.
/// `panoptic-probe`); None for a run of another kind (detection).
pub fn run_kind(run_dir: &Path) -> Result<Option<(SegTask, Protocol)>> {
    let path = run_dir.join("run.json");
    if !path.exists() {
        return Ok(None);
    }
    let info: RunInfo = crate::util::files::read_json(&path)?;
    let Some((task, protocol)) = info.protocol.as_deref().and_then(|p| p.split_once('-')) else { return Ok(None) };
    let task = match task {
        "semseg" => SegTask::Semseg,
        "panoptic" => SegTask::Panoptic,
        _ => return Ok(None),
    };
    let protocol = match protocol {
        "probe" => Protocol::Probe,
        "finetune" => Protocol::Finetune,
        other => return Err(Error::data(&path, format!("protocol {:?}: {other:?} is neither probe nor finetune", info.protocol))),
    };
    Ok(Some((task, protocol)))
}

/// `ghostpoint predict --checkpoint <segmentation run>`: the run's last checkpoint labels every
/// point of the keyframes of a nuScenes dataroot's split, written in the devkit's submission layout
/// under `out` (`lidarseg/<split>/<token>_lidarseg.bin`, for panoptic runs also
/// `panoptic/<split>/<token>_panoptic.npz`, and `<split>/submission.json`); returns the number of
/// keyframes. `eval lidarseg` / `eval panoptic --predictions out` score it.
pub fn predict(run_dir: &Path, (task, protocol): (SegTask, Protocol), view: crate::data::nuscenes::source::NuScenesView, out: &Path, device: Device) -> Result<usize> {
    let cfg: SegConfig = crate::config::load(Some(&run_dir.join("config.yaml")), &[])?;
    let mut vs = VarStore::new(device);
    let probe = SegProbe::new(&vs, &cfg, protocol, task)?;
    let root = run_dir.join("ckpt");
    let found = crate::train::ckpt::find(&root, crate::train::ckpt::LATEST, None)?
        .ok_or_else(|| Error::data(&root, "no checkpoint (ckpt/LATEST names none)"))?;
    crate::train::ckpt::load_exact(&mut vs, &found.dir.join("model.safetensors"))?;
    let src = DataSource::Nuscenes(view);
    let frames = Keyframes::open(&src)?;
    let n = predict_split(&probe, &cfg, &src, &frames, out, device, (0, 1))?;
    let mut meta = serde_json::json!({"use_camera": false, "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false});
    if task == SegTask::Panoptic {
        meta["task"] = "segmentation".into();
    }
    crate::util::files::write_json_atomic(out.join(&frames.split).join("submission.json"), &serde_json::json!({ "meta": meta }))?;
    Ok(n)
}

/// `eval lidarseg` (and `eval panoptic`) of the predictions in `preds`, written into `out`.
fn score(val: &DataSource, frames: &Keyframes, preds: &Path, out: &Path, task: SegTask) -> Result<()> {
    use crate::eval::seg::{files, output};
    let DataSource::Nuscenes(v) = val else { unreachable!("Keyframes::open takes nuScenes only") };
    let (m, n) = files::evaluate_lidarseg(&frames.db, &frames.split, preds)?;
    output::write_lidarseg(out, &m, &output::SegMeta::new(&v.dataroot, &v.version, &v.split, n, None))?;
    print!("{}", output::render_lidarseg(&m));
    if task == SegTask::Panoptic {
        let min_points = crate::eval::seg::panoptic::MIN_INST_POINTS;
        let (m, n) = files::evaluate_panoptic(&frames.db, &frames.split, preds, min_points)?;
        output::write_panoptic(out, &m, &output::SegMeta::new(&v.dataroot, &v.version, &v.split, n, Some(min_points)))?;
        print!("{}", output::render_panoptic(&m));
    }
    Ok(())
}

/// What the micro-batches of one optimizer step add up to (the logged row's values, over ranks).
#[derive(Default)]
struct StepSums {
    micro: u64,
    with_data: u64,
    /// total, CE, Lovász, offset L1 (batch values, summed over the step's micro-batches)
    loss: [f64; 4],
    scans: usize,
    labelled: usize,
    correct: f64,
    encoder_s: f64,
    step_ms: f64,
}

/// The optimizer loop from `state` to `state.total_steps` ([`epoch_loop_on`]): a step accumulates
/// `shard.accum` micro-batches of this rank, the gradients averaged over the ranks; the loss is the
/// global batch's ([`seg_loss`], [`offset_loss`]). A micro-batch that leaves any rank without a
/// labelled point is skipped by all (the loss's reductions are collectives).
#[allow(clippy::too_many_arguments)]
fn train(
    run: &mut RunDir,
    vs: &VarStore,
    probe: &SegProbe,
    opt: &mut AdamW,
    state: &mut SegState,
    loader: &Loader<Option<SegSample>>,
    cfg: &SegConfig,
    device: Device,
    ranks: &Ranks,
) -> Result<()> {
    let total = state.total_steps;
    let lr_scale = [("encoder.", cfg.optim.encoder_lr_scale)];
    let (world, accum) = (&ranks.world, ranks.shard.accum);
    let ckpt_dir = run.join("ckpt");
    let opt = std::cell::RefCell::new(opt);
    let run = std::cell::RefCell::new(run);
    let mut sums = StepSums::default();
    let mut sync = dist::GradSync::new(world, vs, &cfg.dist)?;
    let step = |state: &TrainState, batch: Vec<Option<SegSample>>, load_ms: f64| -> Result<Stepped> {
        let samples: Vec<&SegSample> = batch.iter().flatten().collect();
        let labels: Vec<i64> = samples.iter().flat_map(|s| s.labels.iter().map(|&l| l as i64 - 1)).collect();
        let labelled: Vec<i64> = (0..labels.len() as i64).filter(|&i| labels[i as usize] >= 0).collect();
        let has = if world.distributed() { dist::every_rank(world, !labelled.is_empty())? } else { !labelled.is_empty() };
        let lr = cfg.optim.lr_at(state.step, total);
        if has {
            let mut rng = Rng::derived(cfg.seed, &[0x5345_4753, state.step]);
            let t0 = timed("step");
            let parts = samples.iter().map(|s| (s.points.as_slice(), s.grid.as_slice()));
            let keys: Vec<u64> = samples.iter().map(|s| s.key).collect();
            let (out, t_enc) = probe.forward(parts, Some(&keys), device, &mut rng, true)?;
            let idx = Tensor::from_slice(&labelled).to(device);
            let logits = out.logits.index_select(0, &idx);
            let target = Tensor::from_slice(&labels).to(device).index_select(0, &idx);
            let loss = seg_loss(&logits, &target, &cfg.loss)?;
            let offset_l1 = out.offset.as_ref().map(|pred| offset_loss(pred, &samples, device)).transpose()?;
            let total_loss = match &offset_l1 {
                Some(l1) => &loss.total + l1 * cfg.panoptic.offset_weight,
                None => loss.total.shallow_clone(),
            };
            let correct = logits.argmax(1, false).eq_tensor(&target).to_kind(Kind::Float).sum(Kind::Float).double_value(&[]);
            // This rank's shares of the batch loss, and the batch's totals for the row.
            let l1 = offset_l1.as_ref().map_or(0.0, |l| l.double_value(&[]));
            let v = span::sum_values(&[
                total_loss.double_value(&[]),
                loss.ce,
                loss.lovasz,
                l1,
                samples.len() as f64,
                labelled.len() as f64,
                correct,
            ])?;
            check_finite(v[0], state.step, "segmentation loss", &ckpt_dir)?;
            sync.before_backward(sums.micro + 1 == accum)?;
            (total_loss * (span::size() as f64 / accum as f64)).backward();
            sums.with_data += 1;
            (0..4).for_each(|k| sums.loss[k] += v[k]);
            (sums.scans, sums.labelled, sums.correct) = (sums.scans + v[4] as usize, sums.labelled + v[5] as usize, sums.correct + v[6]);
            sums.encoder_s += t_enc;
            sums.step_ms += t0.ms();
        }
        sums.micro += 1;
        if sums.micro < accum {
            return Ok(Stepped::Skipped);
        }
        let s = std::mem::take(&mut sums);
        if s.with_data == 0 {
            return Ok(Stepped::Skipped); // every rank agreed: no labelled point in the whole step
        }
        sync.average(vs)?;
        let grad_norm = optimizer_step(vs, &mut opt.borrow_mut(), lr, &lr_scale, cfg.optim.grad_clip);
        dist::broadcast_buffers(world, vs)?;
        if cfg.dist.check_every > 0 && (state.step + 1).is_multiple_of(cfg.dist.check_every) {
            dist::check_in_step(world, vs, state.step + 1, "segmentation")?;
        }
        let per = |k: usize| s.loss[k] / s.with_data as f64;
        run.borrow_mut().log_metrics(&SegRow {
            step: state.step + 1,
            epoch: state.epoch,
            lr,
            loss_total: per(0),
            loss_ce: per(1),
            loss_lovasz: per(2),
            loss_offset: probe.panoptic().then(|| per(3)),
            grad_norm,
            scans: s.scans,
            labelled_points: s.labelled,
            accuracy: s.correct / s.labelled.max(1) as f64,
            load_ms,
            encoder_ms: s.encoder_s * 1e3,
            step_ms: s.step_ms,
        })?;
        Ok(Stepped::Step(format!("loss {:.4}", per(0))))
    };
    let save = |state: &TrainState| save_parts(&run.borrow(), vs, &opt.borrow(), state);
    let signal = || dist::agreed_signal(world, crate::util::signal::pending());
    let looped = LoopRanks { show: world.is_main(), signal: &signal };
    let path = run.borrow().path.clone();
    epoch_loop_on(&looped, state, loader, "segmentation", cfg.checkpoint_every, &path, step, save)
}

/// Mean L1 (over the 3 axes) between the predicted offsets and the thing points' offsets to their
/// instance centres, over the thing points of every rank (this rank's share); 0 for a batch without
/// thing points.
fn offset_loss(pred: &Tensor, samples: &[&SegSample], device: Device) -> Result<Tensor> {
    let mut rows = Vec::new();
    let mut target = Vec::new();
    let mut base = 0i64;
    for s in samples {
        let offsets = s.offsets.as_ref().ok_or_else(|| Error::runtime("a panoptic sample without centre offsets"))?;
        for (j, o) in offsets.iter().enumerate() {
            if let Some(o) = o {
                rows.push(base + j as i64);
                target.extend_from_slice(o);
            }
        }
        base += s.points.len() as i64;
    }
    let n_all = span::count(rows.len())?;
    if rows.is_empty() || n_all == 0 {
        return Ok(pred.sum(Kind::Float) * 0.0);
    }
    let n = rows.len() as i64;
    let p = pred.index_select(0, &Tensor::from_slice(&rows).to(device));
    let t = Tensor::from_slice(&target).view([n, 3]).to(device);
    Ok((p - t).abs().sum(Kind::Float) / (3 * n_all) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Offsets point from each kept point of a thing instance to the mean of all its points in the
    /// scan; stuff, ignore and instance-0 points get none.
    #[test]
    fn centre_offsets_by_hand() {
        let mut scan = crate::data::scan::Scan::default();
        // A car (fine 17, instance 3) of points x = 0, 2, 4 → centre x = 2; a driveable point; a
        // car point with instance 0 (void); a stroller (ignore-mapped) instance.
        scan.points = [0.0f32, 2.0, 4.0, 9.0, 7.0, 5.0].iter().map(|&x| [x, 1.0, 0.5, 0.0, 0.0]).collect();
        scan.panoptic = Some(vec![17003, 17003, 17003, 24000, 17000, 7004]);
        let off = centre_offsets(&scan, &merge_table(), &[0, 2, 3, 4, 5]);
        assert_eq!(off, vec![Some([2.0, 0.0, 0.0]), Some([-2.0, 0.0, 0.0]), None, None, None]);
    }
}
