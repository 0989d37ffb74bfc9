//! The optimizer loop pretraining and distillation share: micro-batches of two masked views a scan
//! in the loader's deterministic order (resuming mid-epoch), one loss a micro-batch, accumulation,
//! the gradient average over ranks, clip → AdamW, the job's own after-step (the EMA teacher), a
//! `PretrainRow` a step (rank 0), checkpoints and the agreed stop on a signal.
//!
//! The step RNG is derived from (seed, the job's stream, step) alone: every micro-batch and rank of a
//! step shares it, and what is drawn per scan comes from the view's own key
//! ([`crate::ssl::objective::StepRng`]). With the batch spread over ranks ([`crate::nn::span`]) a
//! rank's loss is its share of the batch loss, scaled by the world size before the backward (the
//! gradient average divides by it), and the logged terms are the batch's (summed over ranks).
use crate::data::loader::Loader;
use crate::error::{Error, Result};
use crate::records::pretrain::{PretrainRow, Phase};
use crate::records::pretrain::LossValues;
use crate::ssl::objective::{StepStats, ViewInput};
use crate::nn::span;
use crate::train::adamw::AdamW;
use crate::train::dist::{self, Ranks};
use crate::train::kit::{accumulate, after_step_on, check_finite, optimizer_step, OptimConfig, TrainState};
use crate::util::progress::{self, timed};
use crate::util::rng::Rng;
use crate::util::rundir::RunDir;
use tch::nn::VarStore;
use tch::Tensor;

/// What a job plugs into [`run`].
pub trait ViewJob {
    /// The progress bar's name and the error's word for the job ("pretrain", "distil").
    fn name(&self) -> &'static str;
    /// The step RNG's stream id (so the jobs never share draws).
    fn rng_stream(&self) -> u64;
    /// The loss of one micro-batch at optimizer step `step` of `total` (with a dump when `dump`).
    fn loss(&self, views: &[ViewInput], step: u64, total: u64, rng: &mut Rng, dump: bool) -> Result<(Tensor, StepStats)>;
    /// After the optimizer step that ends step `step`: the job's own update (the EMA teacher);
    /// returns the row's (phase, momentum).
    fn stepped(&self, ranks: &Ranks, step: u64, total: u64) -> Result<(Phase, f64)>;
    /// Write `ckpt/step_N` (called on rank 0 only).
    fn save(&self, run: &RunDir, opt: &AdamW, state: &TrainState) -> Result<()>;
}

/// The loop's settings, from the job's config.
pub struct LoopSettings<'a> {
    pub seed: u64,
    pub optim: &'a OptimConfig,
    pub checkpoint_every: u64,
    pub dump_every: u64,
    pub dist: &'a dist::DistConfig,
}

/// Train `vs` (the student) from `state` to `state.total_steps`.
#[allow(clippy::too_many_arguments)]
pub fn run(
    job: &impl ViewJob,
    s: &LoopSettings,
    run: &mut RunDir,
    loader: &Loader<Vec<ViewInput>>,
    vs: &VarStore,
    opt: &mut AdamW,
    state: &mut TrainState,
    ranks: &Ranks,
) -> Result<()> {
    let (world, shard) = (&ranks.world, &ranks.shard);
    let (total, accum) = (state.total_steps, shard.accum);
    let bar = if run.writes() { progress::bar(total, job.name()) } else { indicatif::ProgressBar::hidden() };
    bar.set_position(state.step);
    // This rank's micro-batch counter, continued across resumes.
    let mut micro = state.step * accum;
    let mut last: Option<StepStats> = None;
    // A resumed run's state is its loaded checkpoint: not written again at the same step.
    let mut saved_at = (state.step > 0).then_some(state.step);
    let mut sparse = 0usize;
    let collective_loss = world.distributed() && (s.dist.sync_bn || s.dist.sync_marginals);
    let mut sync = dist::GradSync::new(world, vs, s.dist)?;
    let save = |run: &RunDir, opt: &AdamW, state: &TrainState| if run.writes() { job.save(run, opt, state) } else { Ok(()) };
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
            // With collectives inside the loss every rank must run it: all skip a micro-batch that
            // left any rank without a view.
            let skip = if collective_loss { !dist::every_rank(world, !views.is_empty())? } else { views.is_empty() };
            let done = if skip {
                // Nothing to learn from; a rank still counts the micro-batch so that all ranks step together.
                if !world.distributed() {
                    continue;
                }
                micro += 1;
                micro.is_multiple_of(accum)
            } else {
                let mut rng = Rng::derived(s.seed, &[job.rng_stream(), step]);
                let want_dump = s.dump_every > 0 && (step + 1).is_multiple_of(s.dump_every) && micro.is_multiple_of(accum);
                let (loss, mut st) = job.loss(&views, step, total, &mut rng, want_dump)?;
                if !st.dump.is_empty() && run.writes() {
                    crate::train::kit::write_dump(&run.path, step + 1, std::mem::take(&mut st.dump))?;
                }
                batch_values(&mut st.losses)?;
                let l = &st.losses;
                let terms = format!("sem_vis {} geo_vis {} sem_nvis {} geo_nvis {}", l.sem_vis, l.geo_vis, l.sem_nvis, l.geo_nvis);
                check_finite(l.total, step, &terms, &run.join("ckpt"))?;
                let t_bw = timed("backward");
                sync.before_backward((micro + 1).is_multiple_of(accum))?;
                let done = accumulate(&(loss * span::size() as f64), accum, &mut micro);
                (st.timings.backward_ms, st.timings.load_ms) = (t_bw.ms(), load_ms);
                last = Some(st);
                done
            };
            if !done {
                continue;
            }
            let lr = s.optim.lr_at(step, total);
            sync.average(vs)?;
            let grad_norm = optimizer_step(vs, opt, lr, &[], s.optim.grad_clip);
            dist::broadcast_buffers(world, vs)?;
            let (phase, momentum) = job.stepped(ranks, step, total)?;
            state.step += 1;
            if s.dist.check_every > 0 && state.step.is_multiple_of(s.dist.check_every) {
                dist::check_in_step(world, vs, state.step, "student")?;
            }
            // This rank's statistics of its last micro-batch with views (rank 0 logs its own).
            if let Some(st) = last.take() {
                bar.set_message(format!(
                    "loss {:.4} sem {:.3} geo {:.3} | Q {}/{}/{} inst {}",
                    st.losses.total, st.losses.sem_vis, st.losses.geo_vis, st.counts.q_vis, st.counts.q_mask, st.counts.q_unobs, st.counts.n_instances
                ));
                let row = PretrainRow {
                    step: state.step,
                    phase,
                    lr,
                    momentum,
                    grad_norm,
                    losses: st.losses,
                    counts: st.counts,
                    quality: st.quality,
                    timings: st.timings,
                };
                run.log_metrics(&row)?;
            }
            bar.inc(1);
            let signal = || dist::agreed_signal(world, crate::util::signal::pending());
            let st: &TrainState = state;
            after_step_on(signal, st.step, s.checkpoint_every, &mut saved_at, &run.path, &bar, || save(run, opt, st))?;
            if state.step >= total {
                break 'outer;
            }
        }
        if full_epoch && state.step == step0 && micro == micro0 {
            return Err(Error::data(
                loader.source().describe(),
                format!(
                    "epoch {}: no usable scan ({sparse} sparse, the others skipped as bad); nothing to {} on",
                    state.epoch,
                    job.name()
                ),
            ));
        }
        state.epoch += 1;
        state.batch_in_epoch = 0;
    }
    bar.finish_and_clear();
    dist::check_in_step(world, vs, state.step, "student")?;
    if saved_at != Some(state.step) {
        save(run, opt, state)?;
    }
    Ok(())
}

/// The loss terms of the whole batch: each rank's shares summed over the ranks the batch is spread
/// over (unchanged without a span).
fn batch_values(l: &mut LossValues) -> Result<()> {
    let v = [l.total, l.sem_vis, l.geo_vis, l.sem_cross.unwrap_or(0.0), l.geo_cross.unwrap_or(0.0), l.sem_nvis, l.geo_nvis, l.box_reg];
    let s = span::sum_values(&v)?;
    (l.total, l.sem_vis, l.geo_vis, l.sem_nvis, l.geo_nvis, l.box_reg) = (s[0], s[1], s[2], s[5], s[6], s[7]);
    l.sem_cross = l.sem_cross.map(|_| s[3]);
    l.geo_cross = l.geo_cross.map(|_| s[4]);
    Ok(())
}
