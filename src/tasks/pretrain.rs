//! `ghostpoint pretrain --config X.yaml`: DOS, PointINS or GhostPoint self-supervised pretraining.
//! Reads top to bottom: resolve config → data → student/teacher → (resume) → loop {schedules, views,
//! loss, backward, clip, AdamW, EMA, log, checkpoint} → export the encoder.
use crate::data::loader::{Loader, Prepare};
pub use crate::data::source::DataSource;
use crate::error::Result;
pub use crate::jobs::pretrain::PretrainConfig;
use crate::records::pretrain::Phase;
use crate::ssl::model::SslNet;
use crate::ssl::objective::{ssl_loss, StepStats, ViewInput};
use crate::ssl::views::{make_views, ViewSpec};
use crate::train::adamw::AdamW;
use crate::train::ckpt;
use crate::train::ema::{copy_into, ema_update};
use crate::train::dist::{self, Ranks};
use crate::train::kit::{write_checkpoint, TrainState};
use crate::train::view_loop::{self, LoopSettings, ViewJob};
use crate::train::schedule::ema_momentum;
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
use crate::util::files;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::nn::VarStore;

/// Write `ckpt/step_N` (rank 0 of a data-parallel run; the other ranks write nothing).
fn save_checkpoint(run: &RunDir, vs_s: &VarStore, vs_t: &VarStore, opt: &AdamW, state: &TrainState) -> Result<()> {
    if !run.writes() {
        return Ok(());
    }
    let stores = [("model.safetensors", vs_s), ("teacher.safetensors", vs_t)];
    write_checkpoint(&run.join("ckpt"), state.step, false, &stores, Some(opt), state).map(|_| ())
}

/// Run pretraining; returns the run directory.
///
/// A new run needs an absent or empty `run_dir` (`force`: its contents are deleted); `resume`
/// continues one (see [`RunDir::check_resume_config`] for what may change); the directory is locked
/// for the run's duration. On resume nothing is rewritten before the checkpoint has loaded.
pub fn run(cfg: PretrainConfig, run_dir: Option<&Path>, resume: Option<&Path>, force: bool) -> Result<PathBuf> {
    // Launched as ranks (torchrun): every rank must hold rank 0's config; rank 0 alone writes.
    let (ranks, Started { run, changed, new_run }, device) = dist::start("pretrain", &cfg, run_dir, resume, force)?;
    let source = cfg.data.open(cfg.loader.on_bad_scan)?;
    if new_run || !run.join("run.json").exists() {
        let mut info = RunInfo::new("pretrain");
        // GhostPoint trained directly on the CNN reads `ghostpoint-cnn` in reports.
        let cnn = if cfg.cnn.is_some() { "-cnn" } else { "" };
        info.method = Some(format!("{:?}{cnn}", cfg.ssl.method).to_lowercase());
        info.dataset = Some(source.describe());
        info.world_size = ranks.world.size;
        run.write_info(&info)?;
    }
    tracing::info!("pretraining {:?} on {}", cfg.ssl.method, source.describe());

    // Data: each scan becomes two masked views on a loader worker.
    let cfg_arc = Arc::new(cfg.clone());
    let c2 = cfg_arc.clone();
    let spec = ViewSpec::new(&c2.model, &c2.ssl, &c2.augments, c2.measure_hallucination)?;
    let prepare: Prepare<Vec<ViewInput>> = Arc::new(move |scan, rng: &mut Rng| make_views(&scan, &spec, rng).map_err(Into::into));
    // The schedule spans the global batches of an epoch, whatever the world size.
    let total = cfg.optim.total_steps(crate::data::loader::batches_per_epoch(source.len(), &cfg.loader));
    let loader = Loader::new(source.clone(), ranks.micro_loader(&cfg.loader), cfg.seed, prepare).with_shard(ranks.world.rank, ranks.world.size);

    // Student and teacher: identical trees in two stores; the teacher starts as a copy.
    tch::manual_seed(cfg.seed as i64);
    let vs_s = VarStore::new(device);
    let student = SslNet::build(&vs_s.root(), &cfg.model, cfg.cnn.as_ref(), &cfg.ssl, cfg.ssl.drop_path_student)?;
    let mut vs_t = VarStore::new(device);
    let teacher = SslNet::build(&vs_t.root(), &cfg.model, cfg.cnn.as_ref(), &cfg.ssl, cfg.ssl.drop_path_teacher)?;
    crate::train::ema::check_same_tree(&vs_t, &vs_s)?;
    copy_into(&vs_t, &vs_s);
    vs_t.freeze();
    let mut opt = AdamW::new(cfg.optim.adamw);
    let mut state = TrainState::new(total, cfg.seed);
    let mut vs_s = vs_s;
    if let Some(r) = resume {
        // The newest valid checkpoint (LATEST, else older ones); none at all (killed before the
        // first): start from step 0 in the same directory.
        match ckpt::find(&r.join("ckpt"), ckpt::LATEST, None)? {
            Some(found) => {
                let ck = found.dir;
                ckpt::load_exact(&mut vs_s, &ck.join("model.safetensors"))?;
                ckpt::load_exact(&mut vs_t, &ck.join("teacher.safetensors"))?;
                opt.load(&ck.join("optim.safetensors"), device)?;
                let saved: TrainState = files::read_json(ck.join("state.json"))?;
                state = TrainState { total_steps: state.total_steps, ..saved };
                // Its place in the epoch at this run's world size (another one keeps the global batch).
                state.batch_in_epoch = dist::resume_position(&saved, cfg.loader.batch_size, &ranks.shard)?;
                eprintln!("resuming from {} at step {}", ck.display(), state.step);
            }
            None => eprintln!("note: {} holds no checkpoint yet; starting from step 0", r.display()),
        }
        if run.writes() {
            crate::util::rundir::trim_jsonl(&run.join("metrics.jsonl"), state.step)?;
            crate::util::rundir::trim_jsonl(&run.join("skipped_scans.jsonl"), state.step)?;
        }
        run.write_config(&cfg)?;
        run.record_resume(state.step, &changed)?;
    }
    state.layout = ranks.layout();
    // DDP's start: rank 0's weights everywhere (they already agree when seeded alike).
    dist::broadcast_params(&ranks.world, &vs_s)?;
    dist::broadcast_params(&ranks.world, &vs_t)?;
    train_loop(cfg, run, loader, vs_s, vs_t, student, teacher, opt, state, ranks)
}


/// Pretraining as the shared view loop sees it: the student's SSL loss, the EMA teacher after each step.
struct Pretraining<'a> {
    cfg: &'a PretrainConfig,
    schedules: crate::ssl::schedules::Schedules,
    student: &'a SslNet,
    teacher: &'a SslNet,
    vs_s: &'a VarStore,
    vs_t: &'a VarStore,
}

impl ViewJob for Pretraining<'_> {
    fn name(&self) -> &'static str {
        "pretrain"
    }

    fn rng_stream(&self) -> u64 {
        0x5354_4550
    }

    fn loss(&self, views: &[ViewInput], step: u64, total: u64, rng: &mut Rng, dump: bool) -> Result<(tch::Tensor, StepStats)> {
        ssl_loss(self.student, self.teacher, &self.cfg.ssl, views, self.schedules.at(step, total), rng, dump)
    }

    fn stepped(&self, ranks: &Ranks, step: u64, total: u64) -> Result<(Phase, f64)> {
        let m = ema_momentum(step, total, self.cfg.ssl.ema_base);
        ema_update(self.vs_t, self.vs_s, m);
        dist::broadcast_buffers(&ranks.world, self.vs_t)?;
        let every = self.cfg.dist.check_every;
        if every > 0 && (step + 1).is_multiple_of(every) {
            dist::check_in_step(&ranks.world, self.vs_t, step + 1, "EMA teacher")?;
        }
        Ok((self.schedules.at(step, total).phase(), m))
    }

    fn save(&self, run: &RunDir, opt: &AdamW, state: &TrainState) -> Result<()> {
        save_checkpoint(run, self.vs_s, self.vs_t, opt, state)
    }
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
    ranks: Ranks,
) -> Result<PathBuf> {
    let job = Pretraining { cfg: &cfg, schedules: cfg.ssl.schedules(), student: &student, teacher: &teacher, vs_s: &vs_s, vs_t: &vs_t };
    let settings = LoopSettings { seed: cfg.seed, optim: &cfg.optim, checkpoint_every: cfg.checkpoint_every, dump_every: cfg.dump_every, dist: &cfg.dist };
    view_loop::run(&job, &settings, &mut run, &loader, &vs_s, &mut opt, &mut state, &ranks)?;
    dist::check_in_step(&ranks.world, &vs_t, state.step, "EMA teacher")?;
    if run.writes() {
        // The EMA teacher's encoder is the pretrained backbone (Pointcept names and layouts).
        teacher.encoder.save(&vs_t, &run.join("encoder.safetensors"))?;
    }
    Ok(run.path.clone())
}
