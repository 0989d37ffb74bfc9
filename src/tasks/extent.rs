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
use crate::train::kit::{check_finite, epoch_loop, optimizer_step, resume_single, write_checkpoint, Stepped, TrainState};
use crate::util::progress::{self, timed};
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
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
    let classes = probe_classes(cfg);
    let (c2, augs) = (cfg.clone(), range_only(&cfg.model));
    let cl = classes.clone();
    let prep: Prepare<Option<ExtentSample>> =
        Arc::new(move |scan, rng: &mut Rng| prepare(scan, &c2, &cl, &augs, rng).map_err(Into::into));
    let lcfg =
        LoaderConfig { prefetch: 2, shuffle: false, drop_last: false, on_bad_scan: OnBadScan::Error, ..cfg.loader.clone() };
    let loader = Loader::new(val.clone(), lcfg, 0, prep);
    let bins = ScoreBins::EXTENT;
    let mut hist = ExtentHistograms::new(classes.iter().map(|c| c.name().to_string()).collect(), bins, cfg.extent.cell);
    let bar = progress::bar(val.len() as u64, "extent validation");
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
    Ok(hist)
}

/// What a checkpoint's `state.json` records.
type ExtentState = TrainState;

fn save_at(run: &Path, vs: &VarStore, opt: &AdamW, state: &ExtentState) -> Result<()> {
    write_checkpoint(&run.join("ckpt"), state.step, false, &[("model.safetensors", vs)], Some(opt), state).map(|_| ())
}

/// Train and validate an extent probe; returns the run directory.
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
    let device = crate::util::device::parse_device(&cfg.device)?;
    let Started { mut run, changed, new_run } = RunDir::start_training("probe-extent", run_dir, resume, force, &cfg, cfg.threads)?;
    let train_src = cfg.train.open(cfg.loader.on_bad_scan)?;
    let (method, parent) = super::detect::encoder_method(encoder, super::detect::Protocol::Probe, false);
    let info = RunInfo { method: Some(method), protocol: Some("extent".into()), parent_run: parent, ..RunInfo::new("probe --task extent") };
    let subset = super::detect::record_transfer(&run, new_run, info, train_src.as_ref(), cfg.label_fraction, cfg.seed)?;
    let classes = probe_classes(&cfg);
    let (c2, augs, cl) = (cfg.clone(), cfg.augments.clone(), classes.clone());
    let prep: Prepare<Option<ExtentSample>> = Arc::new(move |scan, rng: &mut Rng| {
        if scan.points.is_empty() {
            return Err(crate::data::loader::empty_scan_error(&scan));
        }
        prepare(scan, &c2, &cl, &augs, rng).map_err(Into::into)
    });
    let loader = Loader::new(train_src.clone(), cfg.loader.clone(), cfg.seed, prep).with_subset(subset);
    let total = cfg.optim.total_steps(loader.batches_per_epoch());

    tch::manual_seed(cfg.seed as i64);
    let mut vs = VarStore::new(device);
    let probe = ExtentProbe::new(&vs, &cfg)?;
    if let Some(enc) = encoder {
        crate::det::model::load_encoder(&probe.encoder, enc)?;
    }
    let mut opt = AdamW::new(cfg.optim.adamw);
    let mut state = TrainState::new(total, cfg.seed);
    if let Some(r) = resume {
        resume_single(&run, r, &mut vs, &mut opt, &mut state, &cfg, &changed, device)?;
    }
    train(&mut run, &vs, &probe, &mut opt, &mut state, &loader, &cfg, device)?;
    save_at(&run.path, &vs, &opt, &state)?;
    let hist = validate(&probe, val_src.open(OnBadScan::Error)?, &cfg, device)?;
    let dir = run.join("eval");
    hist.write(&dir)?;
    println!("{}", hist.metrics(None).render());
    Ok(run.path.clone())
}

/// The optimizer loop from `state` to `state.total_steps` ([`epoch_loop`]).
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
) -> Result<()> {
    let total = state.total_steps;
    let path = run.path.clone();
    let opt = std::cell::RefCell::new(opt);
    let step = |state: &TrainState, batch: Vec<Option<ExtentSample>>, load_ms: f64| -> Result<Stepped> {
        let samples: Vec<&ExtentSample> = batch.iter().flatten().collect();
        if samples.is_empty() {
            return Ok(Stepped::Skipped);
        }
        let lr = cfg.optim.lr_at(state.step, total);
        let mut rng = Rng::derived(cfg.seed, &[0x4558_5445, state.step]);
        let t0 = timed("step");
        let (logits, t_enc) = probe.forward(&samples, device, &mut rng, true)?;
        let target = probe.targets(&samples, device);
        let loss = logits.binary_cross_entropy_with_logits::<Tensor>(&target, None, None, Reduction::Mean);
        let lv = loss.double_value(&[]);
        check_finite(lv, state.step, "extent BCE", &path.join("ckpt"))?;
        loss.backward();
        let step_ms = t0.ms();
        let grad_norm = optimizer_step(vs, &mut opt.borrow_mut(), lr, &[], cfg.optim.grad_clip);
        run.log_metrics(&ExtentRow {
            step: state.step + 1,
            epoch: state.epoch,
            lr,
            loss_total: lv,
            grad_norm,
            scans: samples.len(),
            positive_share: target.mean(Kind::Float).double_value(&[]),
            load_ms,
            encoder_ms: t_enc * 1e3,
            step_ms,
        })?;
        Ok(Stepped::Step(format!("loss {lv:.4}")))
    };
    let save_at = |state: &TrainState| save_at(&path, vs, &opt.borrow(), state);
    epoch_loop(state, loader, "extent probe", cfg.checkpoint_every, &path, step, save_at)
}
