//! `ghostpoint pretrain --config X.yaml`: DOS, PointINS or GhostPoint self-supervised pretraining.
//! Reads top to bottom: resolve config → data → student/teacher → (resume) → loop {schedules, views,
//! loss, backward, clip, AdamW, EMA, log, checkpoint} → export the encoder.
use crate::data::loader::{Loader, Prepare};
pub use crate::data::source::DataSource;
use crate::error::{Error, Result};
pub use crate::jobs::pretrain::PretrainConfig;
use crate::records::pretrain::PretrainRow;
use crate::ssl::model::SslNet;
use crate::ssl::objective::{ssl_loss, ViewInput};
use crate::ssl::views::{make_views, ViewSpec};
use crate::train::adamw::AdamW;
use crate::train::ckpt;
use crate::train::ema::{copy_into, ema_update};
use crate::train::dist::{self, Ranks};
use crate::train::kit::{accumulate, after_step_on, check_finite, optimizer_step, write_checkpoint, TrainState};
use crate::train::schedule::ema_momentum;
use crate::util::progress::timed;
use crate::util::rng::Rng;
use crate::util::rundir::{RunDir, RunInfo, Started};
use crate::util::{files, progress};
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
    let total = cfg.optim.total_steps(Loader::new(source.clone(), cfg.loader.clone(), cfg.seed, prepare.clone()).batches_per_epoch());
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
    let Ranks { world, shard } = ranks;
    let total = state.total_steps;
    let accum = shard.accum;
    let schedules = cfg.ssl.schedules();
    let bar = if run.writes() { progress::bar(total, "pretrain") } else { indicatif::ProgressBar::hidden() };
    bar.set_position(state.step);
    // This rank's micro-batch counter, continued across resumes: the step RNG is derived from
    // (seed, step, the micro-batch's number in the run at any world size: `Shard::micro_key`).
    let mut micro = state.step * accum;
    let mut last: Option<crate::ssl::objective::StepStats> = None;
    // A resumed run's state is its loaded checkpoint: not written again at the same step.
    let mut saved_at = (state.step > 0).then_some(state.step);
    let mut sparse = 0usize;
    'outer: while state.step < total {
        let (step0, micro0, full_epoch) = (state.step, micro, state.batch_in_epoch == 0);
        let mut it = loader.epoch(state.epoch, state.batch_in_epoch);
        loop {
            let _step = tracing::info_span!("step", n = state.step + 1).entered();
            let t_load = timed("load");
            let Some(batch) = it.next() else { break };
            let load_ms = t_load.ms();
            let batch = batch?;
            run.record_skipped(state.step + 1, &loader.take_skipped())?;
            let sparse_now = batch.iter().filter(|v| v.is_empty()).count();
            if sparse_now > 0 {
                sparse += sparse_now;
                tracing::warn!("{sparse} sparse scan(s) so far (< 64 occupied voxels in a view) left out of their batches");
            }
            let views: Vec<ViewInput> = batch.into_iter().flatten().collect();
            state.batch_in_epoch = it.position();
            let step = state.step;
            let branches = schedules.at(step, total);
            let lr = cfg.optim.lr_at(step, total);
            let m = ema_momentum(step, total, cfg.ssl.ema_base);
            let done = if views.is_empty() {
                // Nothing to learn from; a rank still counts the micro-batch so that all ranks step together.
                if !world.distributed() {
                    continue;
                }
                micro += 1;
                micro.is_multiple_of(accum)
            } else {
                let mut rng = Rng::derived(cfg.seed, &[0x5354_4550, step, shard.micro_key(step, micro % accum)]);
                let want_dump = cfg.dump_every > 0 && (step + 1).is_multiple_of(cfg.dump_every) && micro.is_multiple_of(accum);
                let (loss, mut st) = ssl_loss(&student, &teacher, &cfg.ssl, &views, branches, &mut rng, want_dump)?;
                if !st.dump.is_empty() && run.writes() {
                    crate::train::kit::write_dump(&run.path, step + 1, std::mem::take(&mut st.dump))?;
                }
                let l = &st.losses;
                let terms = format!("sem_vis {} geo_vis {} sem_nvis {} geo_nvis {}", l.sem_vis, l.geo_vis, l.sem_nvis, l.geo_nvis);
                check_finite(l.total, step, &terms, &run.join("ckpt"))?;
                let t_bw = timed("backward");
                let done = accumulate(&loss, accum, &mut micro);
                st.timings.backward_ms = t_bw.ms();
                st.timings.load_ms = load_ms;
                last = Some(st);
                done
            };
            if !done {
                continue;
            }
            dist::average_grads(&world, &vs_s, cfg.dist.bucket_mb)?;
            let grad_norm = optimizer_step(&vs_s, &mut opt, lr, &[], cfg.optim.grad_clip);
            ema_update(&vs_t, &vs_s, m);
            dist::broadcast_buffers(&world, &vs_s)?;
            dist::broadcast_buffers(&world, &vs_t)?;
            state.step += 1;
            if cfg.dist.check_every > 0 && state.step.is_multiple_of(cfg.dist.check_every) {
                dist::check_in_step(&world, &vs_t, state.step, "EMA teacher")?;
            }
            let signal = dist::agreed_signal(&world, crate::util::signal::pending())?;
            // This rank's statistics of its last micro-batch with views (rank 0's are logged).
            let Some(st) = last.take() else {
                after_step_on(signal, state.step, cfg.checkpoint_every, &mut saved_at, &run.path, &bar, || save_checkpoint(&run, &vs_s, &vs_t, &opt, &state))?;
                bar.inc(1);
                if state.step >= total {
                    break 'outer;
                }
                continue;
            };
            let c = &st.counts;
            bar.set_message(format!(
                "loss {:.4} sem {:.3} geo {:.3} | Q {}/{}/{} inst {}",
                st.losses.total, st.losses.sem_vis, st.losses.geo_vis, c.q_vis, c.q_mask, c.q_unobs, c.n_instances
            ));
            let row = PretrainRow {
                step: state.step,
                phase: branches.phase(),
                lr,
                momentum: m,
                grad_norm,
                losses: st.losses,
                counts: st.counts,
                quality: st.quality,
                timings: st.timings,
            };
            run.log_metrics(&row)?;
            bar.inc(1);
            after_step_on(signal, state.step, cfg.checkpoint_every, &mut saved_at, &run.path, &bar, || save_checkpoint(&run, &vs_s, &vs_t, &opt, &state))?;
            if state.step >= total {
                break 'outer;
            }
        }
        if full_epoch && state.step == step0 && micro == micro0 {
            return Err(Error::data(
                loader.source().describe(),
                format!(
                    "epoch {}: no usable scan ({sparse} sparse, the others skipped as bad); nothing to train on",
                    state.epoch
                ),
            ));
        }
        state.epoch += 1;
        state.batch_in_epoch = 0;
    }
    bar.finish_and_clear();
    dist::check_in_step(&world, &vs_t, state.step, "EMA teacher")?;
    if !run.writes() {
        return Ok(run.path.clone());
    }
    if saved_at != Some(state.step) {
        save_checkpoint(&run, &vs_s, &vs_t, &opt, &state)?;
    }
    // The EMA teacher's encoder is the pretrained backbone (Pointcept names and layouts).
    teacher.encoder.save(&vs_t, &run.join("encoder.safetensors"))?;
    let _ = &student;
    Ok(run.path.clone())
}
