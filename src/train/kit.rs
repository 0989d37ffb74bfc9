//! The training kit shared by pretraining and detection: one optimiser config (two presets), the
//! train state a checkpoint records, total-step arithmetic, the accumulate → clip → step → zero
//! block, the NaN stop and checkpoint writing.
use crate::config::{check_positive, check_range};
use crate::error::{Error, Result};
use crate::train::adamw::{clip_grad_norm, AdamW, AdamWConfig};
use crate::train::ckpt;
use crate::train::schedule::warmup_cosine;
use crate::util::files;
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::nn::VarStore;
use tch::Tensor;

/// Optimiser and schedule of a training run. `Default` is the paper's pretraining;
/// [`OptimConfig::detection`] CenterPoint's (a detection config's `optim` keys fill from that).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Peak learning rate (paper pretraining: 2e-4; CenterPoint: 1e-3 with Adam one-cycle).
    pub lr: f64,
    /// Linear warm-up fraction of the steps from lr/10 (paper: 0.05), then cosine to lr·1e-4 [assumed].
    /// CenterPoint's one-cycle rises over 40 % of the steps (its momentum cycling is not reproduced:
    /// AdamW β1 stays 0.9).
    pub warmup: f64,
    /// AdamW (paper: weight decay 0.04; CenterPoint: 0.01).
    pub adamw: AdamWConfig,
    /// Gradient-norm clip (Sonata 3.0 [assumed for pretraining]; OpenPCDet 10, CenterPoint 35).
    pub grad_clip: f64,
    /// Epochs (paper: 50; CenterPoint nuScenes 20).
    pub epochs: u64,
    /// Optimizer steps at most (overrides epochs when smaller; for short runs and tests).
    pub max_steps: Option<u64>,
    /// Micro-batches accumulated per optimizer step (the paper's batch of 16 scans on a CPU).
    pub accum_steps: u64,
    /// Encoder lr = lr × this (detection `finetune`; pretraining trains every part at one lr).
    pub encoder_lr_scale: f64,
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
            encoder_lr_scale: 1.0,
        }
    }
}

impl OptimConfig {
    /// CenterPoint's detection schedule.
    pub fn detection() -> Self {
        OptimConfig {
            lr: 1e-3,
            warmup: 0.4,
            adamw: AdamWConfig { weight_decay: 0.01, ..Default::default() },
            grad_clip: 10.0,
            epochs: 20,
            ..Default::default()
        }
    }

    /// Pointcept's nuScenes semantic segmentation: AdamW lr 2e-3, weight decay 5e-3, a one-cycle
    /// rising over 4 % of the steps (its `block` parameters' lr × 0.1 is `encoder_lr_scale` in a
    /// fine-tune, left at 1 here), 50 epochs; clip 10 [assumed].
    pub fn segmentation() -> Self {
        OptimConfig {
            lr: 2e-3,
            warmup: 0.04,
            adamw: AdamWConfig { weight_decay: 5e-3, ..Default::default() },
            grad_clip: 10.0,
            epochs: 50,
            ..Default::default()
        }
    }

    pub fn validate(&self, key: &str) -> Result<()> {
        let k = |f: &str| format!("{key}.{f}");
        check_positive(&k("lr"), self.lr)?;
        check_range(&k("warmup"), self.warmup, 0.0, 1.0, true, false)?;
        check_range(&k("encoder_lr_scale"), self.encoder_lr_scale, 0.0, 100.0, true, true)?;
        if self.accum_steps == 0 {
            return Err(Error::config(k("accum_steps"), "must be at least 1"));
        }
        if self.epochs == 0 {
            return Err(Error::config(k("epochs"), "must be at least 1"));
        }
        Ok(())
    }

    /// Optimizer steps of the run: `epochs` passes of `batches_per_epoch` micro-batches,
    /// `accum_steps` a step (at least one step an epoch), capped by `max_steps`, at least 1.
    pub fn total_steps(&self, batches_per_epoch: usize) -> u64 {
        let per_epoch = (batches_per_epoch as u64 / self.accum_steps).max(1);
        let all = per_epoch * self.epochs;
        self.max_steps.map(|m| m.min(all)).unwrap_or(all).max(1)
    }

    /// The learning rate at `step` of `total`: linear from lr/10 over the warm-up, then a half
    /// cosine to lr·1e-4.
    pub fn lr_at(&self, step: u64, total: u64) -> f64 {
        let warmup = (self.warmup * total as f64).round() as u64;
        warmup_cosine(step, total, warmup, self.lr / 10.0, self.lr, self.lr * 1e-4)
    }
}

/// Deserialize an [`OptimConfig`] whose missing keys come from [`OptimConfig::detection`] (serde's
/// `default` would fill them from the pretraining preset).
pub fn detection_optim<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<OptimConfig, D::Error> {
    optim_over(OptimConfig::detection(), d)
}

/// Deserialize an [`OptimConfig`] whose missing keys come from [`OptimConfig::segmentation`].
pub fn segmentation_optim<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<OptimConfig, D::Error> {
    optim_over(OptimConfig::segmentation(), d)
}

fn optim_over<'de, D: serde::Deserializer<'de>>(preset: OptimConfig, d: D) -> std::result::Result<OptimConfig, D::Error> {
    use serde::de::Error as _;
    let given = serde_yaml::Value::deserialize(d)?;
    let mut base = serde_yaml::to_value(preset).map_err(D::Error::custom)?;
    merge(&mut base, given);
    OptimConfig::deserialize(base).map_err(D::Error::custom)
}

/// Overlay `top` onto `base`, mapping by mapping.
fn merge(base: &mut serde_yaml::Value, top: serde_yaml::Value) {
    match (base, top) {
        (serde_yaml::Value::Mapping(b), serde_yaml::Value::Mapping(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, top) => *slot = top,
    }
}

/// Where a run is: what a checkpoint's `state.json` records.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainState {
    pub step: u64,
    pub epoch: u64,
    /// Micro-batches of `epoch` already consumed.
    pub batch_in_epoch: usize,
    pub total_steps: u64,
    pub seed: u64,
    /// How a data-parallel run split its batches (`batch_in_epoch` counts one rank's micro-batches),
    /// so that a resume at another world size finds its place in the epoch; absent for one process.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<BatchLayout>,
}

/// The split recorded by a data-parallel run's checkpoint.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub struct BatchLayout {
    pub world_size: usize,
    /// Scans in one rank's micro-batch.
    pub micro_batch: usize,
}

impl TrainState {
    pub fn new(total_steps: u64, seed: u64) -> TrainState {
        TrainState { step: 0, epoch: 0, batch_in_epoch: 0, total_steps, seed, layout: None }
    }
}

/// `--resume` of a single-model run (the probes): the newest valid checkpoint's `model.safetensors`,
/// optimizer state and train state (none yet: from step 0) with the total steps of the current config
/// (as pretraining and detection), `metrics.jsonl` trimmed to its step, the config rewritten and the
/// resume recorded with what changed.
#[allow(clippy::too_many_arguments)]
pub fn resume_single<C: Serialize>(
    run: &crate::util::rundir::RunDir,
    from: &Path,
    vs: &mut VarStore,
    opt: &mut AdamW,
    state: &mut TrainState,
    cfg: &C,
    changed: &[(String, String, String)],
    device: tch::Device,
) -> Result<()> {
    if let Some(found) = ckpt::find(&from.join("ckpt"), ckpt::LATEST, None)? {
        ckpt::load_exact(vs, &found.dir.join("model.safetensors"))?;
        opt.load(&found.dir.join("optim.safetensors"), device)?;
        // The schedule spans the config's steps (a raised `optim.max_steps` extends the run).
        let saved: TrainState = files::read_json(found.dir.join("state.json"))?;
        *state = TrainState { total_steps: state.total_steps, ..saved };
        eprintln!("resuming from {} at step {}", found.dir.display(), state.step);
    }
    if run.writes() {
        crate::util::rundir::trim_jsonl(&run.join("metrics.jsonl"), state.step)?;
    }
    run.write_config(cfg)?;
    run.record_resume(state.step, changed)
}

/// The start of a single-model run on `ranks` (the extent and segmentation tasks): `--resume` as
/// [`resume_single`] plus this rank's place in the resumed epoch, the batch layout recorded, and rank
/// 0's weights on every rank (DDP's start; they already agree when seeded alike).
#[allow(clippy::too_many_arguments)]
pub fn start_single<C: Serialize>(
    run: &crate::util::rundir::RunDir,
    resume: Option<&Path>,
    vs: &mut VarStore,
    opt: &mut AdamW,
    state: &mut TrainState,
    (cfg, batch_size): (&C, usize),
    changed: &[(String, String, String)],
    device: tch::Device,
    ranks: &crate::train::dist::Ranks,
) -> Result<()> {
    if let Some(r) = resume {
        resume_single(run, r, vs, opt, state, cfg, changed, device)?;
        state.batch_in_epoch = crate::train::dist::resume_position(state, batch_size, &ranks.shard)?;
    }
    state.layout = ranks.layout();
    crate::train::dist::broadcast_params(&ranks.world, vs)
}

/// The checkpoint policy of a training loop after its optimizer step: a checkpoint every
/// `checkpoint_every` steps, and on a pending signal one more (unless this step has one) and the
/// interrupted error. `saved_at` is the step of the newest checkpoint.
pub fn after_step(
    step: u64,
    checkpoint_every: u64,
    saved_at: &mut Option<u64>,
    run: &Path,
    bar: &indicatif::ProgressBar,
    save: impl FnMut() -> Result<()>,
) -> Result<()> {
    after_step_on(|| Ok(crate::util::signal::pending()), step, checkpoint_every, saved_at, run, bar, save)
}

/// [`after_step`] with the signal decided by the caller, asked after the periodic checkpoint (so a
/// signal that arrives while it is written stops this step; a data-parallel run agrees on it across
/// ranks, so that every rank stops after the same step).
pub fn after_step_on(
    signal: impl FnOnce() -> Result<Option<i32>>,
    step: u64,
    checkpoint_every: u64,
    saved_at: &mut Option<u64>,
    run: &Path,
    bar: &indicatif::ProgressBar,
    mut save: impl FnMut() -> Result<()>,
) -> Result<()> {
    if checkpoint_every > 0 && step.is_multiple_of(checkpoint_every) {
        save()?;
        *saved_at = Some(step);
    }
    if let Some(sig) = signal()? {
        bar.finish_and_clear();
        if *saved_at != Some(step) {
            save()?;
        }
        return Err(crate::util::signal::interrupted(sig, step, run).into());
    }
    Ok(())
}

/// What one batch of [`epoch_loop`] did.
pub enum Stepped {
    /// No optimizer step (nothing trainable in the batch).
    Skipped,
    /// One optimizer step; the progress bar's message.
    Step(String),
}

/// The loop the probes share, from `state` to `state.total_steps`: batches of `loader` in its
/// deterministic epoch order (resuming mid-epoch), `step` on each (given the batch and its load
/// time in ms; it does the optimizer step and logs), a checkpoint (`save`) every `checkpoint_every`
/// steps, and on a pending signal a checkpoint and the interrupted error.
pub fn epoch_loop<T: Send + 'static>(
    state: &mut TrainState,
    loader: &crate::data::loader::Loader<T>,
    name: &str,
    checkpoint_every: u64,
    run: &Path,
    step: impl FnMut(&TrainState, Vec<T>, f64) -> Result<Stepped>,
    save: impl FnMut(&TrainState) -> Result<()>,
) -> Result<()> {
    let looped = LoopRanks { show: true, signal: &|| Ok(crate::util::signal::pending()) };
    epoch_loop_on(&looped, state, loader, name, checkpoint_every, run, step, save)
}

/// How [`epoch_loop_on`] runs as one of several ranks: whether it shows the progress bar (rank 0)
/// and the signal every rank agrees on after a step (so that all stop after the same one).
pub struct LoopRanks<'a> {
    pub show: bool,
    pub signal: &'a dyn Fn() -> Result<Option<i32>>,
}

/// [`epoch_loop`] as one of several ranks (`ranks`); `save` is called on every rank (only rank 0's
/// writes).
#[allow(clippy::too_many_arguments)]
pub fn epoch_loop_on<T: Send + 'static>(
    ranks: &LoopRanks,
    state: &mut TrainState,
    loader: &crate::data::loader::Loader<T>,
    name: &str,
    checkpoint_every: u64,
    run: &Path,
    mut step: impl FnMut(&TrainState, Vec<T>, f64) -> Result<Stepped>,
    mut save: impl FnMut(&TrainState) -> Result<()>,
) -> Result<()> {
    let total = state.total_steps;
    let bar = if ranks.show { crate::util::progress::bar(total, name) } else { indicatif::ProgressBar::hidden() };
    bar.set_position(state.step);
    let mut saved_at = (state.step > 0).then_some(state.step);
    while state.step < total {
        let mut it = loader.epoch(state.epoch, state.batch_in_epoch);
        while state.step < total {
            let t_load = crate::util::progress::timed("load");
            let Some(batch) = it.next() else { break };
            let load_ms = t_load.ms();
            let batch = batch?;
            state.batch_in_epoch = it.position();
            let Stepped::Step(msg) = step(state, batch, load_ms)? else { continue };
            state.step += 1;
            bar.set_message(msg);
            bar.inc(1);
            let st: &TrainState = state;
            after_step_on(ranks.signal, st.step, checkpoint_every, &mut saved_at, run, &bar, || save(st))?;
        }
        if state.step < total {
            state.epoch += 1;
            state.batch_in_epoch = 0;
        }
    }
    bar.finish_and_clear();
    Ok(())
}


/// Set every defined gradient of `vs` to zero in place (AdamW's semantics rely on it: a parameter
/// that has had a gradient keeps a defined one).
pub fn zero_grad(vs: &VarStore) {
    for v in vs.trainable_variables() {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

/// The end of an optimizer step: clip the global gradient norm, AdamW at `lr` (with per-prefix lr
/// scales), zero the gradients. Returns the norm before clipping.
pub fn optimizer_step(vs: &VarStore, opt: &mut AdamW, lr: f64, lr_scale: &[(&str, f64)], clip: f64) -> f64 {
    let norm = clip_grad_norm(vs, clip);
    opt.step(vs, lr, lr_scale);
    zero_grad(vs);
    norm
}

/// Backward of one micro-batch's loss, scaled by 1/`accum`; returns true when it completes an
/// optimizer step (`micro` counts micro-batches over the run and is advanced here).
pub fn accumulate(loss: &Tensor, accum: u64, micro: &mut u64) -> bool {
    (loss / accum as f64).backward();
    *micro += 1;
    micro.is_multiple_of(accum)
}

/// The NaN stop: a non-finite loss ends the run with an error naming the step, the terms and the
/// checkpoint directory that keeps the last good state.
pub fn check_finite(loss: f64, step: u64, terms: &str, ckpt: &Path) -> Result<()> {
    if loss.is_finite() {
        return Ok(());
    }
    Err(Error::runtime(format!(
        "loss is {loss} at step {step} ({terms}); stopping — the last good checkpoint in {} is kept",
        ckpt.display()
    )))
}

/// Write the checkpoint of `step` under `ckpt_root` (`run/ckpt`) crash-safely (see [`ckpt`]): each
/// (file name, store), the optimizer state and `state.json`; `best` also points `BEST` at it.
pub fn write_checkpoint<S: Serialize>(
    ckpt_root: &Path,
    step: u64,
    best: bool,
    stores: &[(&str, &VarStore)],
    opt: Option<&AdamW>,
    state: &S,
) -> Result<std::path::PathBuf> {
    ckpt::write_step(ckpt_root, step, best, |d| {
        for (name, vs) in stores {
            vs.save(d.join(name))?;
        }
        if let Some(o) = opt {
            o.save(&d.join("optim.safetensors"))?;
        }
        Ok(files::write_json_atomic(d.join("state.json"), state)?)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_and_lr_by_hand() {
        let o = OptimConfig { epochs: 3, accum_steps: 2, ..Default::default() };
        // 10 micro-batches an epoch, 2 a step → 5 steps an epoch, 15 in all; capped at 7.
        assert_eq!(o.total_steps(10), 15);
        assert_eq!(OptimConfig { max_steps: Some(7), ..o.clone() }.total_steps(10), 7);
        // Fewer micro-batches than one step still makes a step an epoch.
        assert_eq!(o.total_steps(1), 3);
        // 5 % of 100 steps of warm-up from lr/10: step 0 → 2e-5, step 5 → 2e-4, step 100 → 2e-8.
        let p = OptimConfig::default();
        assert!((p.lr_at(0, 100) - 2e-5).abs() < 1e-15 && (p.lr_at(5, 100) - 2e-4).abs() < 1e-15);
        assert!((p.lr_at(100, 100) - 2e-8).abs() < 1e-15);
    }

    /// A detection config's partial `optim` map fills the rest from the detection preset.
    #[test]
    fn detection_optim_fills_from_its_own_preset() {
        #[derive(Deserialize)]
        struct W {
            #[serde(deserialize_with = "detection_optim")]
            optim: OptimConfig,
        }
        let w: W = serde_yaml::from_str("optim: {max_steps: 4, adamw: {beta2: 0.99}}").unwrap();
        let want = OptimConfig {
            max_steps: Some(4),
            adamw: AdamWConfig { beta2: 0.99, ..OptimConfig::detection().adamw },
            ..OptimConfig::detection()
        };
        assert_eq!(w.optim, want);
        let e = serde_yaml::from_str::<W>("optim: {lr_typo: 1}").err().unwrap();
        assert!(e.to_string().contains("lr_typo"), "{e}");
    }
}

/// Write a step dump atomically to `RUN/dumps/step_N.safetensors` (`pretrain`, `distill --dump-every`).
pub fn write_dump(run: &Path, step: u64, dump: Vec<(String, tch::Tensor)>) -> Result<()> {
    let path = run.join(format!("dumps/step_{step}.safetensors"));
    std::fs::create_dir_all(run.join("dumps")).map_err(|e| Error::io(run.join("dumps"), e))?;
    let refs: Vec<(&str, &tch::Tensor)> = dump.iter().map(|(k, t)| (k.as_str(), t)).collect();
    let tmp = path.with_extension("safetensors.tmp");
    tch::Tensor::write_safetensors(&refs, &tmp)?;
    std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))
}
