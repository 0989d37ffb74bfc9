//! `ghostpoint distill --teacher T --config X.yaml`: a frozen pretrained PTv3 teacher distilled into
//! CenterPoint's sparse CNN (`ssl::distill`). Reads top to bottom: resolve config → teacher (its
//! run's config and EMA network) → data (the teacher's views and masks) → student → (resume) → loop
//! {views, loss, backward, clip, AdamW, log (pretraining's rows), checkpoint} → export the CNN (`encoder.safetensors`,
//! OpenPCDet names: `probe` / `finetune --encoder` with `model.encoder: {type: spunet}` load it).
use crate::data::loader::{Loader, Prepare};
use crate::error::{Error, Result};
pub use crate::jobs::distill::DistillConfig;
use crate::jobs::pretrain::PretrainConfig;
use crate::records::pretrain::PretrainRow;
use crate::ssl::distill::{branches, check_predictor, distill_loss, student as cnn_student};
use crate::ssl::model::SslNet;
use crate::ssl::objective::ViewInput;
use crate::ssl::views::{make_views, ViewSpec};
use crate::train::adamw::AdamW;
use crate::train::ckpt;
use crate::train::kit::{accumulate, after_step, check_finite, optimizer_step, write_checkpoint, TrainState};
use crate::util::progress::timed;
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
use crate::util::{files, progress};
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
    let device = crate::util::device::parse_device(&cfg.device)?;
    let teacher = load_teacher(teacher, device)?;
    let Started { run, changed, new_run } = RunDir::start_training("distill", run_dir, resume, force, &cfg, cfg.threads)?;
    let data = cfg.data.clone().unwrap_or_else(|| teacher.cfg.data.clone());
    let source = data.open(cfg.loader.on_bad_scan)?;
    if new_run || !run.join("run.json").exists() {
        let mut info = RunInfo::new("distill");
        // `distill-ghostpoint`: the detection runs on this encoder inherit the name (reports' "Distill" rows).
        let cnn = if teacher.cfg.cnn.is_some() { "-cnn" } else { "" };
        info.method = Some(format!("distill-{:?}{cnn}", teacher.cfg.ssl.method).to_lowercase());
        info.dataset = Some(source.describe());
        info.parent_run = Some(teacher.run.display().to_string());
        run.write_info(&info)?;
    }
    tracing::info!("distilling the {:?} teacher of {} on {}", teacher.cfg.ssl.method, teacher.run.display(), source.describe());

    // The teacher's views and masks: two per scan, built on a loader worker.
    let t = &teacher.cfg;
    let spec = ViewSpec::new(&t.model, &t.ssl, &t.augments, false)?;
    let prepare: Prepare<Vec<ViewInput>> = Arc::new(move |scan, rng: &mut Rng| make_views(&scan, &spec, rng).map_err(Into::into));
    let loader = Loader::new(source.clone(), cfg.loader.clone(), cfg.seed, prepare);
    let total = cfg.optim.total_steps(loader.batches_per_epoch());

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
                eprintln!("resuming from {} at step {}", found.dir.display(), state.step);
            }
            None => eprintln!("note: {} holds no checkpoint yet; starting from step 0", r.display()),
        }
        crate::util::rundir::trim_jsonl(&run.join("metrics.jsonl"), state.step)?;
        crate::util::rundir::trim_jsonl(&run.join("skipped_scans.jsonl"), state.step)?;
        run.write_config(&cfg)?;
        run.record_resume(state.step, &changed)?;
    }
    let run = train_loop(&cfg, run, &loader, &vs, &student, &teacher, opt, state)?;
    student.encoder.save(&vs, &run.join("encoder.safetensors"))?;
    Ok(run.path.clone())
}

#[allow(clippy::too_many_arguments)]
fn train_loop(
    cfg: &DistillConfig,
    mut run: RunDir,
    loader: &Loader<Vec<ViewInput>>,
    vs: &VarStore,
    student: &SslNet,
    teacher: &Teacher,
    mut opt: AdamW,
    mut state: TrainState,
) -> Result<RunDir> {
    let total = state.total_steps;
    let accum = cfg.optim.accum_steps;
    let bar = progress::bar(total, "distill");
    bar.set_position(state.step);
    let mut micro = state.step * accum;
    let mut saved_at = (state.step > 0).then_some(state.step);
    'outer: while state.step < total {
        let (step0, micro0, full_epoch) = (state.step, micro, state.batch_in_epoch == 0);
        let mut it = loader.epoch(state.epoch, state.batch_in_epoch);
        loop {
            let t_load = timed("load");
            let Some(batch) = it.next() else { break };
            let load_ms = t_load.ms();
            let batch = batch?;
            run.record_skipped(state.step + 1, &loader.take_skipped())?;
            let views: Vec<ViewInput> = batch.into_iter().flatten().collect();
            state.batch_in_epoch = it.position();
            if views.is_empty() {
                continue;
            }
            let step = state.step;
            let lr = cfg.optim.lr_at(step, total);
            let mut rng = Rng::derived(cfg.seed, &[0x4449_5354, step, micro]);
            let want_dump = cfg.dump_every > 0 && (step + 1).is_multiple_of(cfg.dump_every) && micro.is_multiple_of(accum);
            let (loss, mut st) =
                distill_loss(student, &teacher.net, &teacher.cfg.ssl, &views, cfg.predictor, &mut rng, want_dump)?;
            if !st.dump.is_empty() {
                crate::train::kit::write_dump(&run.path, step + 1, std::mem::take(&mut st.dump))?;
            }
            let l = &st.losses;
            let terms = format!("sem_vis {} geo_vis {} sem_nvis {} geo_nvis {}", l.sem_vis, l.geo_vis, l.sem_nvis, l.geo_nvis);
            check_finite(l.total, step, &terms, &run.join("ckpt"))?;
            let t_bw = timed("backward");
            let done = accumulate(&loss, accum, &mut micro);
            (st.timings.backward_ms, st.timings.load_ms) = (t_bw.ms(), load_ms);
            if !done {
                continue;
            }
            let grad_norm = optimizer_step(vs, &mut opt, lr, &[], cfg.optim.grad_clip);
            state.step += 1;
            bar.set_message(format!("loss {:.4} sem {:.3} geo {:.3}", st.losses.total, st.losses.sem_vis, st.losses.geo_vis));
            // Pretraining's row; `momentum` is 0: the teacher is frozen, not an EMA.
            let phase = branches(&teacher.cfg.ssl, cfg.predictor).phase();
            let row = PretrainRow {
                step: state.step,
                phase,
                lr,
                momentum: 0.0,
                grad_norm,
                losses: st.losses,
                counts: st.counts,
                quality: st.quality,
                timings: st.timings,
            };
            run.log_metrics(&row)?;
            bar.inc(1);
            after_step(state.step, cfg.checkpoint_every, &mut saved_at, &run.path, &bar, || save_checkpoint(&run, vs, &opt, &state))?;
            if state.step >= total {
                break 'outer;
            }
        }
        if full_epoch && state.step == step0 && micro == micro0 {
            return Err(Error::data(
                loader.source().describe(),
                format!("epoch {}: no usable scan; nothing to distil on", state.epoch),
            ));
        }
        state.epoch += 1;
        state.batch_in_epoch = 0;
    }
    bar.finish_and_clear();
    if saved_at != Some(state.step) {
        save_checkpoint(&run, vs, &opt, &state)?;
    }
    Ok(run)
}
