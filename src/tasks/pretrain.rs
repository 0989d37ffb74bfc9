//! `ghostpoint pretrain --config X.yaml`: DOS, PointINS or GhostPoint self-supervised pretraining.
//! Reads top to bottom: resolve config → data → student/teacher → (resume) → loop {schedules, views,
//! loss, backward, clip, AdamW, EMA, log, checkpoint} → export the encoder.
use crate::config::{check_positive, check_range, Validate};
use crate::data::loader::{Loader, LoaderConfig, Prepare};
use crate::data::mcap::dataset::{McapDataset, McapOptions};
use crate::data::nuscenes::source::{NuScenesSource, NuScenesView};
use crate::data::source::ScanSource;
use crate::data::transforms::{augment, Augment};
use crate::data::waymo::dataset::{WaymoDataset, WaymoOptions};
use crate::error::{Error, Result};
use crate::geom::voxel::grid_sample;
use crate::nn::ptv3::Ptv3Config;
use crate::ssl::config::SslConfig;
use crate::ssl::masking::block_mask;
use crate::ssl::model::SslNet;
use crate::ssl::schedules::{ema_momentum, phase, warmup_cosine, Phase};
use crate::ssl::step::{ssl_loss, ViewInput, GRID, LOSS_STRIDE};
use crate::train::adamw::{clip_grad_norm, AdamW, AdamWConfig};
use crate::train::ema::{copy_into, ema_update};
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo};
use crate::util::{fsx, progress};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tch::nn::VarStore;

/// Where the unlabeled scans come from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum DataSource {
    Nuscenes(NuScenesView),
    /// A folder of Waymo v1 segments; `every: 5` is the paper's 20 % pretraining subset.
    Waymo {
        root: PathBuf,
        sweeps: usize,
        every: usize,
    },
    /// A folder of .mcap files (or one file); `topic` None takes the only point-cloud topic.
    Mcap {
        root: PathBuf,
        topic: Option<String>,
        sweeps: usize,
    },
}

impl DataSource {
    pub fn open(&self) -> Result<Arc<dyn ScanSource>> {
        Ok(match self {
            DataSource::Nuscenes(v) => Arc::new(NuScenesSource::open(v.clone())?),
            DataSource::Waymo { root, sweeps, every } => {
                Arc::new(WaymoDataset::open(root, WaymoOptions { sweeps: *sweeps, every: *every, ..Default::default() })?)
            }
            DataSource::Mcap { root, topic, sweeps } => {
                Arc::new(McapDataset::open(root, McapOptions { topic: topic.clone(), sweeps: *sweeps })?)
            }
        })
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Peak learning rate (paper: 2e-4).
    pub lr: f64,
    /// Linear warm-up fraction of the steps (paper: 0.05), from lr/10; cosine to lr·1e-4 [assumed].
    pub warmup: f64,
    pub adamw: AdamWConfig,
    /// Gradient-norm clip [assumed 3.0, Sonata].
    pub grad_clip: f64,
    /// Epochs (paper: 50).
    pub epochs: u64,
    /// Optimizer steps at most (overrides epochs when smaller; for short runs and tests).
    pub max_steps: Option<u64>,
    /// Micro-batches accumulated per optimizer step (the paper's batch of 16 scans on a CPU).
    pub accum_steps: u64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            lr: 2e-4,
            warmup: 0.05,
            adamw: AdamWConfig::default(),
            grad_clip: 3.0,
            epochs: 50,
            max_steps: None,
            accum_steps: 1,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PretrainConfig {
    pub seed: u64,
    /// auto | cpu | cuda:N
    pub device: String,
    /// The encoder (encoder-only with up-cast; default nuScenes-base, C = 896 at 0.2 m).
    pub model: Ptv3Config,
    pub ssl: SslConfig,
    pub data: DataSource,
    pub loader: LoaderConfig,
    /// Per-view augmentations (two independent views per scan).
    pub augments: Vec<Augment>,
    pub optim: OptimConfig,
    /// Checkpoint every N optimizer steps (0 = only at the end).
    pub checkpoint_every: u64,
    /// libtorch intra-op threads (0 = libtorch's default). Fix it for bit-identical resumes.
    pub threads: i32,
    /// Measure hallucination quality against ground-truth boxes when the source has them (logged as
    /// `halluc.*`; the boxes never reach the losses).
    pub measure_hallucination: bool,
    /// Write the internals of the first two views every N steps to `dumps/step_N.safetensors` (0 = off).
    pub dump_every: u64,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        PretrainConfig {
            seed: 0,
            device: "auto".into(),
            model: Ptv3Config::default(),
            ssl: SslConfig::default(),
            data: DataSource::Nuscenes(NuScenesView::default()),
            loader: LoaderConfig { batch_size: 16, ..Default::default() },
            augments: crate::tasks::bench::standard_augments(),
            optim: OptimConfig::default(),
            checkpoint_every: 1000,
            threads: 0,
            measure_hallucination: true,
            dump_every: 0,
        }
    }
}

impl Validate for PretrainConfig {
    fn validate(&self) -> Result<()> {
        self.model.validate()?;
        self.ssl.validate("ssl")?;
        self.loader.validate("loader")?;
        for (i, a) in self.augments.iter().enumerate() {
            a.validate(&format!("augments[{i}]"))?;
        }
        check_positive("optim.lr", self.optim.lr)?;
        check_range("optim.warmup", self.optim.warmup, 0.0, 1.0, true, false)?;
        if self.optim.accum_steps == 0 {
            return Err(Error::config("optim.accum_steps", "must be at least 1"));
        }
        if self.model.upcast_channels().is_none() {
            return Err(Error::config("model.mode", "pretraining needs the encoder-only mode with up-cast"));
        }
        crate::util::device::parse_device(&self.device).map(|_| ())
    }
}

/// What a checkpoint's `state.json` records.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub step: u64,
    pub epoch: u64,
    /// Micro-batches of `epoch` already consumed.
    pub batch_in_epoch: usize,
    pub total_steps: u64,
    pub seed: u64,
}

/// Two augmented, grid-sampled, block-masked views of a scan.
pub fn make_views(scan: &crate::data::scan::Scan, cfg: &PretrainConfig, rng: &mut Rng) -> Result<Vec<ViewInput>> {
    let cell = (cfg.ssl.mask_size / GRID as f64).round() as i32;
    (0..2)
        .map(|_| {
            let mut s = scan.clone();
            augment(&mut s, &cfg.augments, rng);
            let gs = grid_sample(s.points.iter().map(|p| [p[0], p[1], p[2]]), GRID, Some(rng));
            if gs.kept.len() < 64 {
                return Err(Error::data(&scan.id, format!("only {} occupied voxels after grid sampling", gs.kept.len())));
            }
            let mask = block_mask(&gs.grid_coord, cell, LOSS_STRIDE, cfg.ssl.mask_ratio, rng)?;
            Ok(ViewInput {
                points: gs.kept.iter().map(|&i| s.points[i]).collect(),
                grid: gs.grid_coord,
                origin: gs.origin,
                visible: mask.visible,
                boxes: if cfg.measure_hallucination {
                    s.boxes.iter().filter(|a| a.label.is_some()).map(|a| a.bbox).collect()
                } else {
                    Vec::new()
                },
            })
        })
        .collect()
}

fn latest_checkpoint(run: &Path) -> Option<PathBuf> {
    let rd = std::fs::read_dir(run.join("ckpt")).ok()?;
    rd.flatten()
        .filter_map(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_prefix("step_"))
                .and_then(|n| n.parse::<u64>().ok())
                .map(|s| (s, e.path()))
        })
        .max_by_key(|(s, _)| *s)
        .map(|(_, p)| p)
}

fn save_checkpoint(run: &RunDir, vs_s: &VarStore, vs_t: &VarStore, opt: &AdamW, state: &TrainState) -> Result<()> {
    let dir = run.join(format!("ckpt/step_{}", state.step));
    fsx::write_dir_atomic(&dir, |d| {
        vs_s.save(d.join("model.safetensors"))?;
        vs_t.save(d.join("teacher.safetensors"))?;
        opt.save(&d.join("optim.safetensors"))?;
        fsx::write_json_atomic(d.join("state.json"), state)
    })
}

/// Run pretraining; returns the run directory.
pub fn run(cfg: PretrainConfig, run_dir: Option<&Path>, resume: Option<&Path>) -> Result<PathBuf> {
    if cfg.threads > 0 {
        tch::set_num_threads(cfg.threads);
    }
    let device = crate::util::device::parse_device(&cfg.device)?;
    let run = RunDir::create("pretrain", resume.or(run_dir))?;
    run.write_config(&cfg)?;
    let source = cfg.data.open()?;
    let mut info = RunInfo::new("pretrain");
    info.method = Some(format!("{:?}", cfg.ssl.method).to_lowercase());
    info.dataset = Some(source.describe());
    run.write_info(&info)?;
    tracing::info!("pretraining {:?} on {}", cfg.ssl.method, source.describe());

    // Data: each scan becomes two masked views on a loader worker.
    let cfg_arc = Arc::new(cfg.clone());
    let c2 = cfg_arc.clone();
    let prepare: Prepare<Vec<ViewInput>> = Arc::new(move |scan, rng: &mut Rng| make_views(&scan, &c2, rng));
    let loader = Loader::new(source.clone(), cfg.loader.clone(), cfg.seed, prepare);
    let per_epoch = (loader.batches_per_epoch() as u64 / cfg.optim.accum_steps).max(1);
    let total = cfg.optim.max_steps.map(|m| m.min(per_epoch * cfg.optim.epochs)).unwrap_or(per_epoch * cfg.optim.epochs).max(1);

    // Student and teacher: identical trees in two stores; the teacher starts as a copy.
    tch::manual_seed(cfg.seed as i64);
    let vs_s = VarStore::new(device);
    let student = SslNet::new(&vs_s.root(), &cfg.model, &cfg.ssl, cfg.ssl.drop_path_student)?;
    let mut vs_t = VarStore::new(device);
    let teacher = SslNet::new(&vs_t.root(), &cfg.model, &cfg.ssl, cfg.ssl.drop_path_teacher)?;
    crate::train::ema::check_same_tree(&vs_t, &vs_s)?;
    copy_into(&vs_t, &vs_s);
    vs_t.freeze();
    let mut opt = AdamW::new(cfg.optim.adamw);
    let mut state = TrainState { step: 0, epoch: 0, batch_in_epoch: 0, total_steps: total, seed: cfg.seed };
    if let Some(r) = resume {
        let ck = latest_checkpoint(r).ok_or_else(|| Error::data(r, "no ckpt/step_N checkpoint to resume from"))?;
        let mut vs_s_mut = vs_s;
        vs_s_mut.load(ck.join("model.safetensors")).map_err(|e| Error::data(ck.join("model.safetensors"), e.to_string()))?;
        vs_t.load(ck.join("teacher.safetensors")).map_err(|e| Error::data(ck.join("teacher.safetensors"), e.to_string()))?;
        opt.load(&ck.join("optim.safetensors"), device)?;
        state = fsx::read_json(ck.join("state.json"))?;
        tracing::info!("resumed from {} at step {}", ck.display(), state.step);
        return train_loop(cfg, run, loader, vs_s_mut, vs_t, student, teacher, opt, state);
    }
    train_loop(cfg, run, loader, vs_s, vs_t, student, teacher, opt, state)
}

#[allow(clippy::too_many_arguments)]
fn train_loop(
    cfg: PretrainConfig,
    mut run: RunDir,
    loader: Loader<Vec<ViewInput>>,
    vs_s: VarStore,
    vs_t: VarStore,
    student: SslNet,
    teacher: SslNet,
    mut opt: AdamW,
    mut state: TrainState,
) -> Result<PathBuf> {
    let total = state.total_steps;
    let accum = cfg.optim.accum_steps;
    let warmup_steps = (cfg.optim.warmup * total as f64).round() as u64;
    let bar = progress::bar(total, "pretrain");
    bar.set_position(state.step);
    // Micro-batch counter, continued across resumes: the step RNG is derived from (seed, step, micro).
    let mut micro = state.step * accum;
    'outer: while state.step < total {
        let mut it = loader.epoch(state.epoch, state.batch_in_epoch);
        loop {
            let t_load = Instant::now();
            let Some(batch) = it.next() else { break };
            let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
            let views: Vec<ViewInput> = batch?.into_iter().flatten().collect();
            state.batch_in_epoch = it.position();
            let step = state.step;
            let ph = phase(step, total, cfg.ssl.warmup, cfg.ssl.warmup_geo, cfg.ssl.warmup_predictor);
            let lr = warmup_cosine(step, total, warmup_steps, cfg.optim.lr / 10.0, cfg.optim.lr, cfg.optim.lr * 1e-4);
            let m = ema_momentum(step, total, cfg.ssl.ema_base);
            let mut rng = Rng::derived(cfg.seed, &[0x5354_4550, step, micro]);
            let want_dump = cfg.dump_every > 0 && (step + 1) % cfg.dump_every == 0 && micro % accum == 0;
            let (loss, mut st) = ssl_loss(&student, &teacher, &cfg.ssl, &views, ph, &mut rng, want_dump)?;
            if !st.dump.is_empty() {
                let dump = std::mem::take(&mut st.dump);
                let path = run.join(format!("dumps/step_{}.safetensors", step + 1));
                std::fs::create_dir_all(run.join("dumps")).map_err(|e| Error::io(run.join("dumps"), e))?;
                let refs: Vec<(&str, &tch::Tensor)> = dump.iter().map(|(k, t)| (k.as_str(), t)).collect();
                let tmp = path.with_extension("safetensors.tmp");
                tch::Tensor::write_safetensors(&refs, &tmp)?;
                std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
            }
            let lv = loss.double_value(&[]);
            if !lv.is_finite() {
                return Err(Error::runtime(format!(
                    "loss is {lv} at step {step} (sem_vis {} geo_vis {} sem_nvis {} geo_nvis {}); stopping — the last good checkpoint in {} is kept",
                    st.sem_vis,
                    st.geo_vis,
                    st.sem_nvis,
                    st.geo_nvis,
                    run.join("ckpt").display()
                )));
            }
            let t_bw = Instant::now();
            (loss / accum as f64).backward();
            micro += 1;
            let backward_ms = t_bw.elapsed().as_secs_f64() * 1e3;
            if micro % accum != 0 {
                continue;
            }
            let grad_norm = clip_grad_norm(&vs_s, cfg.optim.grad_clip);
            opt.step(&vs_s, lr, &[]);
            for v in vs_s.trainable_variables() {
                let mut g = v.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
            ema_update(&vs_t, &vs_s, m);
            state.step += 1;
            let phase_name = match ph {
                Phase::SoftmapOnly => "softmap_only",
                Phase::Detached => "detached",
                Phase::Joint => "joint",
            };
            run.log_metrics(&json!({
                "step": state.step, "phase": phase_name, "lr": lr, "momentum": m,
                "loss.total": lv, "loss.sem_vis": st.sem_vis, "loss.geo_vis": st.geo_vis, "loss.sem_nvis": st.sem_nvis, "loss.geo_nvis": st.geo_nvis,
                "loss.box": st.box_reg, "n_boxes": st.n_boxes,
                "q.vis": st.q_vis, "q.mask": st.q_mask, "q.unobs": st.q_unobs, "n_instances": st.n_instances, "sinkhorn_err": st.sinkhorn_err,
                "grad_norm": grad_norm,
                "halluc.unobs_in_box": st.quality.as_ref().map(|q| q.unobs_in_box),
                "halluc.objects": st.quality.as_ref().map(|q| q.objects),
                "halluc.visible_centroid_err": st.quality.as_ref().map(|q| q.visible_centroid_err).filter(|v| v.is_finite()),
                "halluc.halluc_centroid_err": st.quality.as_ref().map(|q| q.halluc_centroid_err).filter(|v| v.is_finite()),
                "time.load_ms": load_ms, "time.teacher_ms": st.t_teacher * 1e3, "time.student_ms": st.t_student * 1e3,
                "time.cluster_ms": st.t_cluster * 1e3, "time.sample_ms": st.t_sample * 1e3, "time.predictor_ms": st.t_predictor * 1e3,
                "time.quality_ms": st.t_quality * 1e3,
                "time.backward_ms": backward_ms,
            }))?;
            bar.set_message(format!(
                "loss {lv:.4} sem {:.3} geo {:.3} | Q {}/{}/{} inst {}",
                st.sem_vis, st.geo_vis, st.q_vis, st.q_mask, st.q_unobs, st.n_instances
            ));
            bar.inc(1);
            if cfg.checkpoint_every > 0 && state.step % cfg.checkpoint_every == 0 {
                save_checkpoint(&run, &vs_s, &vs_t, &opt, &state)?;
            }
            if state.step >= total {
                break 'outer;
            }
        }
        state.epoch += 1;
        state.batch_in_epoch = 0;
    }
    bar.finish_and_clear();
    save_checkpoint(&run, &vs_s, &vs_t, &opt, &state)?;
    // The EMA teacher's encoder is the pretrained backbone (Pointcept names and layouts).
    teacher.encoder.save_pointcept(&run.join("encoder.safetensors"))?;
    let _ = &student;
    Ok(run.path.clone())
}
