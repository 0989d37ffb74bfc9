//! `ghostpoint probe --task extent`: train the extent head ([`crate::det::extent`]) on a frozen
//! encoder and score it on every validation scan, separately on cells with and without returns.
//!
//! Reads top to bottom: config → training subset (label fraction) → probe (encoder weights) →
//! (resume) → loop {lr, batch, frozen encoder, head, BCE, backward, clip, AdamW, log, checkpoint}
//! → validation: per-sample score histograms → `eval/extent_metrics.json` + `eval/extent_hist.safetensors`.
use crate::config::Validate;
use crate::data::loader::{Loader, LoaderConfig, OnBadScan, Prepare};
use crate::data::scan::Scan;
use crate::data::source::ScanSource;
use crate::data::transforms::{augment, Augment};
use crate::det::extent::{occupancy, rasterize, ExtentHead, ExtentHistograms, ExtentTargets};
use crate::det::infer::{range_only, sample_points};
use crate::det::targets::Label;
use crate::error::{Error, Result};
use crate::eval::binned_ap::ScoreBins;
use crate::jobs::detect::DetectConfig;
use crate::nn::ptv3::Ptv3;
use crate::records::detect::ExtentRow;
use crate::train::adamw::AdamW;
use crate::nn::span;
use crate::train::dist::{self, Ranks, World};
use crate::train::kit::{check_finite, epoch_loop_on, optimizer_step, start_single, write_checkpoint, LoopRanks, Stepped, TrainState};
use crate::util::progress::{self, timed};
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::nn::VarStore;
use tch::{Device, Kind, Reduction, Tensor};

/// One prepared scan: grid-sampled points and the extent targets.
#[derive(Debug)]
pub struct ExtentSample {
    pub id: String,
    pub points: Vec<crate::data::scan::Point>,
    pub grid: Vec<[i32; 3]>,
    pub targets: ExtentTargets,
}

/// What a CNN config is told it cannot run (the probe scatters PTv3's up-cast voxels itself).
const EXTENT: &str = "probe --task extent";

/// The classes the probe scores: the detection head's, in group order.
pub fn probe_classes(cfg: &DetectConfig) -> Vec<Label> {
    cfg.model.head.groups.iter().flat_map(|g| g.classes.iter().copied()).collect()
}

/// Augment → grid sample → targets (boxes with LiDAR returns) and occupancy of the kept points.
fn prepare(
    mut scan: Scan,
    cfg: &DetectConfig,
    classes: &[Label],
    augs: &[Augment],
    rng: &mut Rng,
) -> Result<Option<ExtentSample>> {
    augment(&mut scan, augs, rng);
    let cell = cfg.model.encoder.ptv3(EXTENT)?.grid_size;
    let Some((points, grid)) = sample_points(&scan, cell, rng)? else { return Ok(None) };
    let bev = cfg.extent.grid(&cfg.model);
    let boxes: Vec<_> = scan.boxes.iter().filter(|a| a.num_lidar_pts != 0).filter_map(|a| a.label.map(|l| (a.bbox, l))).collect();
    let targets = ExtentTargets { inside: rasterize(&boxes, classes, &bev), occupied: occupancy(&points, &bev) };
    Ok(Some(ExtentSample { id: scan.id, points, grid, targets }))
}

/// The frozen encoder and the trained head, under `encoder.*` and `extent.*`.
pub struct ExtentProbe {
    pub encoder: Ptv3,
    pub head: ExtentHead,
    classes: usize,
    hw: (i64, i64),
}

impl ExtentProbe {
    pub fn new(vs: &VarStore, cfg: &DetectConfig) -> Result<ExtentProbe> {
        let enc = cfg.model.encoder.ptv3(EXTENT)?;
        let encoder = Ptv3::new(&(vs.root() / "encoder"), enc)?;
        let c_up = enc.upcast_channels().ok_or_else(|| Error::config("model.encoder.mode", "needs the up-cast mode"))?;
        let classes = probe_classes(cfg).len();
        let head = ExtentHead::new(&(vs.root() / "extent"), c_up, &cfg.model, &cfg.extent, classes)?;
        let g = cfg.extent.grid(&cfg.model);
        Ok(ExtentProbe { encoder, head, classes, hw: (g.height as i64, g.width as i64) })
    }

    /// Logits `[B, K, H, W]` of `samples`, the encoder frozen (eval mode, no gradients), and the
    /// encoder's seconds.
    pub fn forward(&self, samples: &[&ExtentSample], device: Device, rng: &mut Rng, train: bool) -> Result<(Tensor, f64)> {
        let pb = crate::det::infer::batch_of(samples.iter().map(|s| (s.points.as_slice(), s.grid.as_slice())), device)?;
        let t = timed("encoder");
        let up = tch::no_grad(|| self.encoder.forward(&pb, rng, false))?;
        let up = up.upcast.ok_or_else(|| Error::runtime("the encoder returned no up-cast features"))?;
        let t_enc = t.ms() / 1e3;
        let logits =
            self.head.forward(&up.feat.detach().to_kind(Kind::Float), &up.grid, &up.batch, samples.len() as i64, train)?;
        Ok((logits, t_enc))
    }

    /// `[B, K, H, W]` float targets of `samples`.
    fn targets(&self, samples: &[&ExtentSample], device: Device) -> Tensor {
        let flat: Vec<u8> = samples.iter().flat_map(|s| s.targets.inside.iter().copied()).collect();
        Tensor::from_slice(&flat)
            .view([samples.len() as i64, self.classes as i64, self.hw.0, self.hw.1])
            .to_kind(Kind::Float)
            .to(device)
    }
}

/// Score every scan of `val` (range crop only) into per-sample histograms.
pub fn validate(probe: &ExtentProbe, val: Arc<dyn ScanSource>, cfg: &DetectConfig, device: Device) -> Result<ExtentHistograms> {
    let (hist, _) = validate_shard(probe, val, cfg, device, (0, 1))?;
    Ok(hist)
}

/// One rank's share of a validation pass: its histograms and, for each of its samples, the sample's
/// index in the val split.
#[derive(Debug, Serialize, Deserialize)]
struct ShardHistograms {
    index: Vec<usize>,
    samples: Vec<String>,
    counts: Vec<Vec<u32>>,
}

/// Validate as ranks: each scores its shard of the val scans (torch's `DistributedSampler` rule);
/// rank 0 gathers the per-sample histograms, puts them in the val order (dropping the padded
/// repeats) and gets what [`validate`] gives. The other ranks get `None`.
pub fn validate_sharded(
    probe: &ExtentProbe,
    val: Arc<dyn ScanSource>,
    cfg: &DetectConfig,
    device: Device,
    world: &World,
) -> Result<Option<ExtentHistograms>> {
    if !world.distributed() {
        return validate(probe, val, cfg, device).map(Some);
    }
    let (hist, index) = validate_shard(probe, val, cfg, device, (world.rank, world.size))?;
    let counts = (0..hist.samples.len()).map(|s| hist.sample_counts(s).to_vec()).collect();
    let mine = ShardHistograms { index, samples: hist.samples.clone(), counts };
    let Some(parts) = dist::gather_on_main(world, mine)? else { return Ok(None) };
    let mut rows: Vec<(usize, String, Vec<u32>)> =
        parts.into_iter().flat_map(|p| p.index.into_iter().zip(p.samples).zip(p.counts).map(|((i, s), c)| (i, s, c))).collect();
    rows.sort_by_key(|r| r.0);
    rows.dedup_by_key(|r| r.0);
    let mut all = ExtentHistograms::new(hist.classes.clone(), hist.bins, hist.cell);
    for (_, id, c) in &rows {
        all.push_counts(id, c)?;
    }
    Ok(Some(all))
}

/// The histograms of shard `(rank, world)` of `val`, and each sample's index in the split.
fn validate_shard(
    probe: &ExtentProbe,
    val: Arc<dyn ScanSource>,
    cfg: &DetectConfig,
    device: Device,
    (rank, world): (usize, usize),
) -> Result<(ExtentHistograms, Vec<usize>)> {
    let classes = probe_classes(cfg);
    let (c2, augs) = (cfg.clone(), range_only(&cfg.model));
    let cl = classes.clone();
    let prep: Prepare<Option<ExtentSample>> =
        Arc::new(move |scan, rng: &mut Rng| prepare(scan, &c2, &cl, &augs, rng).map_err(Into::into));
    let lcfg =
        LoaderConfig { prefetch: 2, shuffle: false, drop_last: false, on_bad_scan: OnBadScan::Error, ..cfg.loader.clone() };
    let loader = Loader::new(val.clone(), lcfg, 0, prep).with_shard(rank, world);
    // With bad scans as errors every scan of the order yields an item, so item k is order[k].
    let order = loader.order(0);
    let bins = ScoreBins::EXTENT;
    let mut hist = ExtentHistograms::new(classes.iter().map(|c| c.name().to_string()).collect(), bins, cfg.extent.cell);
    let bar = if rank == 0 { progress::bar(order.len() as u64, "extent validation") } else { indicatif::ProgressBar::hidden() };
    let mut rng = Rng::new(0);
    for batch in loader.epoch(0, 0) {
        let batch = batch?;
        let samples: Vec<&ExtentSample> = batch.iter().flatten().collect();
        if samples.len() < batch.len() {
            return Err(Error::runtime(
                "a validation scan has fewer than 16 points in range: the extent probe scores every scan",
            ));
        }
        let logits = tch::no_grad(|| probe.forward(&samples, device, &mut rng, false))?.0.to(Device::Cpu);
        for (i, s) in samples.iter().enumerate() {
            let l = Vec::<f32>::try_from(logits.get(i as i64).flatten(0, -1)).map_err(|e| Error::runtime(e.to_string()))?;
            hist.add_sample(&s.id, &l, &s.targets);
        }
        bar.inc(batch.len() as u64);
    }
    bar.finish_and_clear();
    if hist.samples.len() != order.len() {
        return Err(Error::runtime(format!("rank {rank}: {} scored scans for {} in its shard", hist.samples.len(), order.len())));
    }
    Ok((hist, order))
}

/// What a checkpoint's `state.json` records.
type ExtentState = TrainState;

fn save_at(run: &RunDir, vs: &VarStore, opt: &AdamW, state: &ExtentState) -> Result<()> {
    if !run.writes() {
        return Ok(());
    }
    write_checkpoint(&run.join("ckpt"), state.step, false, &[("model.safetensors", vs)], Some(opt), state).map(|_| ())
}

/// Train and validate an extent probe; returns the run directory. Launched as ranks (torchrun),
/// every rank trains on its shard of each global batch and scores its shard of the val split; rank 0
/// writes the run.
pub fn run(
    cfg: DetectConfig,
    encoder: Option<&Path>,
    run_dir: Option<&Path>,
    resume: Option<&Path>,
    force: bool,
) -> Result<PathBuf> {
    cfg.validate()?;
    cfg.model.encoder.ptv3(EXTENT)?;
    cfg.extent.validate(&cfg.model)?;
    let val_src =
        cfg.val.as_ref().ok_or_else(|| Error::config("val", "the extent probe is scored on the val split: set `val`"))?;
    let (ranks, Started { mut run, changed, new_run }, device) = dist::start("probe-extent", &cfg, run_dir, resume, force)?;
    let train_src = cfg.train.open(cfg.loader.on_bad_scan)?;
    let (method, parent) = super::detect::encoder_method(encoder, super::detect::Protocol::Probe, false);
    let info = RunInfo {
        method: Some(method),
        protocol: Some("extent".into()),
        parent_run: parent,
        world_size: ranks.world.size,
        ..RunInfo::new("probe --task extent")
    };
    let subset = super::detect::record_transfer(&run, new_run, info, train_src.as_ref(), cfg.label_fraction, cfg.seed)?;
    let classes = probe_classes(&cfg);
    let (c2, augs, cl) = (cfg.clone(), cfg.augments.clone(), classes.clone());
    let prep: Prepare<Option<ExtentSample>> = Arc::new(move |scan, rng: &mut Rng| {
        if scan.points.is_empty() {
            return Err(crate::data::loader::empty_scan_error(&scan));
        }
        prepare(scan, &c2, &cl, &augs, rng).map_err(Into::into)
    });
    // The schedule spans the global batches of an epoch, whatever the world size.
    let total = cfg.optim.total_steps(crate::data::loader::batches_per_epoch(subset.len(), &cfg.loader));
    let loader = Loader::new(train_src.clone(), ranks.micro_loader(&cfg.loader), cfg.seed, prep)
        .with_subset(subset)
        .with_shard(ranks.world.rank, ranks.world.size);

    tch::manual_seed(cfg.seed as i64);
    let mut vs = VarStore::new(device);
    let probe = ExtentProbe::new(&vs, &cfg)?;
    if let Some(enc) = encoder {
        crate::det::model::load_encoder(&probe.encoder, enc)?;
    }
    let mut opt = AdamW::new(cfg.optim.adamw);
    let mut state = TrainState::new(total, cfg.seed);
    start_single(&run, resume, &mut vs, &mut opt, &mut state, (&cfg, cfg.loader.batch_size), &changed, device, &ranks)?;
    train(&mut run, &vs, &probe, &mut opt, &mut state, &loader, &cfg, device, &ranks)?;
    dist::check_in_step(&ranks.world, &vs, state.step, "extent probe")?;
    save_at(&run, &vs, &opt, &state)?;
    let hist = validate_sharded(&probe, val_src.open(OnBadScan::Error)?, &cfg, device, &ranks.world)?;
    if let Some(hist) = hist.filter(|_| run.writes()) {
        hist.write(&run.join("eval"))?;
        println!("{}", hist.metrics(None).render());
    }
    // The other ranks return once rank 0 has written the results.
    ranks.world.barrier().map_err(|e| Error::runtime(format!("distributed: waiting for rank 0's extent results: {e}")))?;
    Ok(run.path.clone())
}

/// What the micro-batches of one optimizer step add up to (the logged row's values, over ranks).
#[derive(Default)]
struct StepSums {
    micro: u64,
    with_data: u64,
    loss: f64,
    scans: usize,
    positive: f64,
    cells: f64,
    encoder_s: f64,
    step_ms: f64,
}

/// The optimizer loop from `state` to `state.total_steps` ([`epoch_loop_on`]): a step accumulates
/// `shard.accum` micro-batches of this rank, the gradients averaged over the ranks. The BCE is the
/// mean over every (cell, class) of the global batch; a micro-batch that leaves any rank without a
/// scan is skipped by all (the loss's count is a collective).
#[allow(clippy::too_many_arguments)]
fn train(
    run: &mut RunDir,
    vs: &VarStore,
    probe: &ExtentProbe,
    opt: &mut AdamW,
    state: &mut ExtentState,
    loader: &Loader<Option<ExtentSample>>,
    cfg: &DetectConfig,
    device: Device,
    ranks: &Ranks,
) -> Result<()> {
    let total = state.total_steps;
    let (world, accum) = (&ranks.world, ranks.shard.accum);
    let ckpt_dir = run.join("ckpt");
    let opt = std::cell::RefCell::new(opt);
    let run = std::cell::RefCell::new(run);
    let mut sums = StepSums::default();
    let mut sync = dist::GradSync::new(world, vs, &cfg.dist)?;
    let step = |state: &TrainState, batch: Vec<Option<ExtentSample>>, load_ms: f64| -> Result<Stepped> {
        let samples: Vec<&ExtentSample> = batch.iter().flatten().collect();
        let has = if world.distributed() { dist::every_rank(world, !samples.is_empty())? } else { !samples.is_empty() };
        let lr = cfg.optim.lr_at(state.step, total);
        if has {
            let mut rng = Rng::derived(cfg.seed, &[0x4558_5445, state.step]);
            let t0 = timed("step");
            let (logits, t_enc) = probe.forward(&samples, device, &mut rng, true)?;
            let target = probe.targets(&samples, device);
            let loss = bce_mean(&logits, &target)?;
            // This rank's share of the batch loss, and the batch's totals for the row.
            let v = span::sum_values(&[
                loss.double_value(&[]),
                samples.len() as f64,
                target.sum(Kind::Float).double_value(&[]),
                target.numel() as f64,
            ])?;
            check_finite(v[0], state.step, "extent BCE", &ckpt_dir)?;
            sync.before_backward(sums.micro + 1 == accum)?;
            (loss * (span::size() as f64 / accum as f64)).backward();
            sums.with_data += 1;
            sums.loss += v[0];
            sums.scans += v[1] as usize;
            (sums.positive, sums.cells) = (sums.positive + v[2], sums.cells + v[3]);
            sums.encoder_s += t_enc;
            sums.step_ms += t0.ms();
        }
        sums.micro += 1;
        if sums.micro < accum {
            return Ok(Stepped::Skipped);
        }
        let s = std::mem::take(&mut sums);
        if s.with_data == 0 {
            return Ok(Stepped::Skipped); // every rank agreed: no scan in the whole step
        }
        sync.average(vs)?;
        let grad_norm = optimizer_step(vs, &mut opt.borrow_mut(), lr, &[], cfg.optim.grad_clip);
        dist::broadcast_buffers(world, vs)?;
        if cfg.dist.check_every > 0 && (state.step + 1).is_multiple_of(cfg.dist.check_every) {
            dist::check_in_step(world, vs, state.step + 1, "extent probe")?;
        }
        let lv = s.loss / s.with_data as f64;
        run.borrow_mut().log_metrics(&ExtentRow {
            step: state.step + 1,
            epoch: state.epoch,
            lr,
            loss_total: lv,
            grad_norm,
            scans: s.scans,
            positive_share: s.positive / s.cells.max(1.0),
            load_ms,
            encoder_ms: s.encoder_s * 1e3,
            step_ms: s.step_ms,
        })?;
        Ok(Stepped::Step(format!("loss {lv:.4}")))
    };
    let save = |state: &TrainState| save_at(&run.borrow(), vs, &opt.borrow(), state);
    let signal = || dist::agreed_signal(world, crate::util::signal::pending());
    let looped = LoopRanks { show: world.is_main(), signal: &signal };
    let path = run.borrow().path.clone();
    epoch_loop_on(&looped, state, loader, "extent probe", cfg.checkpoint_every, &path, step, save)
}

/// The BCE's mean over every (cell, class) of the batch: over all ranks' cells when the loss is
/// spread over ranks (this rank's share), else libtorch's own mean.
fn bce_mean(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    if span::size() == 1 {
        return Ok(logits.binary_cross_entropy_with_logits::<Tensor>(target, None, None, Reduction::Mean));
    }
    let per_cell = logits.binary_cross_entropy_with_logits::<Tensor>(target, None, None, Reduction::None);
    span::mean(&per_cell.flatten(0, -1))
}
