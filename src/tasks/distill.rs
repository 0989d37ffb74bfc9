//! `ghostpoint distill --teacher T --config X.yaml`: a frozen pretrained PTv3 teacher distilled into
//! CenterPoint's sparse CNN (`ssl::distill`). Reads top to bottom: resolve config → teacher (its
//! run's config and EMA network) → data (the teacher's views and masks) → student → (resume) → loop
//! {views, loss, backward, clip, AdamW, log (pretraining's rows), checkpoint} → export the CNN (`encoder.safetensors`,
//! OpenPCDet names: `probe` / `finetune --encoder` with `model.encoder: {type: spunet}` load it).
use crate::data::loader::{Loader, Prepare};
use crate::error::{Error, Result};
pub use crate::jobs::distill::DistillConfig;
use crate::jobs::pretrain::PretrainConfig;
use crate::records::pretrain::Phase;
use crate::ssl::distill::{branches, check_predictor, distill_loss, student as cnn_student};
use crate::ssl::model::SslNet;
use crate::ssl::objective::{StepStats, ViewInput};
use crate::ssl::views::{make_views, ViewSpec};
use crate::train::adamw::AdamW;
use crate::train::ckpt;
use crate::train::dist::{self, Ranks};
use crate::train::kit::{write_checkpoint, TrainState};
use crate::train::view_loop::{self, LoopSettings, ViewJob};
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
use crate::util::files;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::nn::VarStore;
use tch::Device;

/// The frozen teacher: its pretraining config and EMA network (encoder + heads), in its own store.
pub struct Teacher {
    pub cfg: PretrainConfig,
    pub net: SslNet,
    pub vs: VarStore,
    /// The pretraining run it came from.
    pub run: PathBuf,
}

/// `path` is a pretraining run directory or its `encoder.safetensors`. The run's `config.yaml`
/// builds the network and its latest checkpoint's `teacher.safetensors` fills it (the heads live
/// only there); given the encoder file, its weights then replace the checkpoint's encoder.
pub fn load_teacher(path: &Path, device: Device) -> Result<Teacher> {
    let (run, encoder) = if path.is_dir() {
        (path.to_path_buf(), None)
    } else if path.is_file() {
        (path.parent().map(Path::to_path_buf).unwrap_or_default(), Some(path))
    } else {
        return Err(Error::data(path, "no such teacher: expected a pretraining run directory or its encoder.safetensors"));
    };
    let config = run.join("config.yaml");
    if !config.is_file() {
        return Err(Error::data(
            path,
            "not a pretraining run (no config.yaml beside it): distillation needs the teacher's Softmap and offset heads, which only its run's ckpt/ holds",
        ));
    }
    let cfg: PretrainConfig = crate::config::load(Some(&config), &[])?;
    let found = ckpt::find(&run.join("ckpt"), ckpt::LATEST, None)?
        .ok_or_else(|| Error::data(run.join("ckpt"), "the teacher's run holds no checkpoint"))?;
    let mut vs = VarStore::new(device);
    let net = SslNet::build(&vs.root(), &cfg.model, cfg.cnn.as_ref(), &cfg.ssl, 0.0)?;
    ckpt::load_exact(&mut vs, &found.dir.join("teacher.safetensors"))?;
    if let Some(file) = encoder {
        net.encoder.load(&vs, file)?;
    }
    vs.freeze();
    let net = SslNet { frozen: true, ..net };
    Ok(Teacher { cfg, net, vs, run })
}

fn save_checkpoint(run: &RunDir, vs: &VarStore, opt: &AdamW, state: &TrainState) -> Result<()> {
    write_checkpoint(&run.join("ckpt"), state.step, false, &[("model.safetensors", vs)], Some(opt), state).map(|_| ())
}

/// Run distillation; returns the run directory. Run-directory rules as `pretrain`.
pub fn run(cfg: DistillConfig, teacher: &Path, run_dir: Option<&Path>, resume: Option<&Path>, force: bool) -> Result<PathBuf> {
    // Launched as ranks (torchrun): every rank must hold rank 0's config; rank 0 alone writes.
    let (ranks, device) = dist::join_ranks(&cfg)?;
    let teacher = load_teacher(teacher, device)?;
    let Started { run, changed, new_run } = dist::open_run(&ranks, "distill", &cfg, run_dir, resume, force)?;
    let data = cfg.data.clone().unwrap_or_else(|| teacher.cfg.data.clone());
    let source = data.open(cfg.loader.on_bad_scan)?;
    if new_run || !run.join("run.json").exists() {
        let mut info = RunInfo::new("distill");
        // `distill-ghostpoint`: the detection runs on this encoder inherit the name (reports' "Distill" rows).
        let cnn = if teacher.cfg.cnn.is_some() { "-cnn" } else { "" };
        info.method = Some(format!("distill-{:?}{cnn}", teacher.cfg.ssl.method).to_lowercase());
        info.dataset = Some(source.describe());
        info.parent_run = Some(teacher.run.display().to_string());
        info.world_size = ranks.world.size;
        run.write_info(&info)?;
    }
    tracing::info!("distilling the {:?} teacher of {} on {}", teacher.cfg.ssl.method, teacher.run.display(), source.describe());

    // The teacher's views and masks: two per scan, built on a loader worker.
    let t = &teacher.cfg;
    let spec = ViewSpec::new(&t.model, &t.ssl, &t.augments, false)?;
    let prepare: Prepare<Vec<ViewInput>> = Arc::new(move |scan, rng: &mut Rng| make_views(&scan, &spec, rng).map_err(Into::into));
    // The schedule spans the global batches of an epoch, whatever the world size.
    let total = cfg.optim.total_steps(crate::data::loader::batches_per_epoch(source.len(), &cfg.loader));
    let loader = Loader::new(source.clone(), ranks.micro_loader(&cfg.loader), cfg.seed, prepare).with_shard(ranks.world.rank, ranks.world.size);

    tch::manual_seed(cfg.seed as i64);
    let mut vs = VarStore::new(device);
    let student = cnn_student(&vs.root(), &cfg.student, &t.model, &t.ssl)?;
    check_predictor(&teacher.net, &t.ssl, cfg.predictor)?;
    let mut opt = AdamW::new(cfg.optim.adamw);
    let mut state = TrainState::new(total, cfg.seed);
    if let Some(r) = resume {
        match ckpt::find(&r.join("ckpt"), ckpt::LATEST, None)? {
            Some(found) => {
                ckpt::load_exact(&mut vs, &found.dir.join("model.safetensors"))?;
                opt.load(&found.dir.join("optim.safetensors"), device)?;
                let saved: TrainState = files::read_json(found.dir.join("state.json"))?;
                state = TrainState { total_steps: state.total_steps, ..saved };
                // Its place in the epoch at this run's world size (another one keeps the global batch).
                state.batch_in_epoch = dist::resume_position(&saved, cfg.loader.batch_size, &ranks.shard)?;
                eprintln!("resuming from {} at step {}", found.dir.display(), state.step);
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
    dist::broadcast_params(&ranks.world, &vs)?;
    let job = Distillation { cfg: &cfg, student: &student, teacher: &teacher, vs: &vs };
    let settings = LoopSettings { seed: cfg.seed, optim: &cfg.optim, checkpoint_every: cfg.checkpoint_every, dump_every: cfg.dump_every, dist: &cfg.dist };
    let mut run = run;
    view_loop::run(&job, &settings, &mut run, &loader, &vs, &mut opt, &mut state, &ranks)?;
    if run.writes() {
        student.encoder.save(&vs, &run.join("encoder.safetensors"))?;
    }
    Ok(run.path.clone())
}

/// Distillation as the shared view loop sees it: the CNN student on the frozen teacher's targets.
struct Distillation<'a> {
    cfg: &'a DistillConfig,
    student: &'a SslNet,
    teacher: &'a Teacher,
    vs: &'a VarStore,
}

impl ViewJob for Distillation<'_> {
    fn name(&self) -> &'static str {
        "distill"
    }

    fn rng_stream(&self) -> u64 {
        0x4449_5354
    }

    fn loss(&self, views: &[ViewInput], _step: u64, _total: u64, rng: &mut Rng, dump: bool) -> Result<(tch::Tensor, StepStats)> {
        distill_loss(self.student, &self.teacher.net, &self.teacher.cfg.ssl, views, self.cfg.predictor, rng, dump)
    }

    /// The teacher is frozen, not an EMA: `momentum` is 0.
    fn stepped(&self, _ranks: &Ranks, _step: u64, _total: u64) -> Result<(Phase, f64)> {
        Ok((branches(&self.teacher.cfg.ssl, self.cfg.predictor).phase(), 0.0))
    }

    fn save(&self, run: &RunDir, opt: &AdamW, state: &TrainState) -> Result<()> {
        save_checkpoint(run, self.vs, opt, state)
    }
}
