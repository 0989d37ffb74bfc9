//! Data parallelism for the training jobs on c10d (`ghostpoint-dist`): how a global batch is split
//! over the ranks, the config check at start, the parameter broadcast, the bucketed gradient
//! all-reduce after the backward, the EMA-teacher checksum and the agreed stop on a signal.
//!
//! The global batch is `loader.batch_size × optim.accum_steps` scans, whatever the world size:
//! each of the `W` ranks runs `accum` micro-batches of `micro_batch` scans with
//! `micro_batch × accum × W` = the global batch ([`Shard::plan`]), so a run can resume at another
//! world size. Ranks read the epoch order as torch's `DistributedSampler` does (padded to a
//! multiple of `W` by repeating its start, rank `r` taking every `W`-th scan from `r`), so the
//! scans of one optimizer step are the same set at every world size. Gradients are averaged over
//! ranks in buckets of `dist.bucket_mb` (DDP's semantics), overlapped with the backward of the
//! step's last micro-batch through post-accumulation hooks installed by the shim (tch exposes no
//! autograd hooks; [`GradSync`]), or after it with `dist.overlap_grads: false`. BatchNorm keeps per-rank statistics (DDP's default)
//! unless `dist.sync_bn`; the pretraining objective's batch-wide normalisations run over all ranks
//! (`dist.sync_marginals`, `nn::span`), and the step's random draws are per view
//! (`ssl::objective::StepRng`): with both on, `W` ranks × `b` scans give the parameters of one
//! process with batches of `W·b` scans.
use crate::error::{Error, Result};
pub use ghostpoint_dist::{Launch, World};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use tch::nn::VarStore;
use tch::{Kind, Tensor};

/// The `dist` section of a training config (only read when the process was launched as a rank).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DistConfig {
    /// Bound in seconds on joining the ranks and on every collective; a rank that has died or hangs
    /// makes the others fail with an error after at most this long (torch's default: 30 min).
    pub timeout_s: u64,
    /// Compare a checksum of the EMA teacher across ranks every N optimizer steps (0 = never).
    pub check_every: u64,
    /// Gradient all-reduce bucket size in MiB (DDP's `bucket_cap_mb`).
    pub bucket_mb: f64,
    /// SyncBatchNorm: every BatchNorm1d (PTv3, the sparse CNN, the detector's projection) in
    /// training takes its statistics over all ranks' rows (default: per rank, as DDP).
    pub sync_bn: bool,
    /// Pretraining and distillation: the Zipf-Sinkhorn and Softmap column marginals and the row
    /// counts of the loss means run over every rank's rows (`nn::span`, as Sonata all-reduces its
    /// Sinkhorn marginals), so W ranks of b scans compute the loss of one batch of W·b scans.
    /// `false`: each rank normalises over its own micro-batch (one process accumulating W micro-batches).
    pub sync_marginals: bool,
    /// Overlap the gradient all-reduce with the backward of each optimizer step's last micro-batch
    /// (DDP's reducer: a bucket starts as soon as its gradients are accumulated; [`GradSync`]).
    /// `false`: one bucketed all-reduce after the backward ([`average_grads`]). Both give the same
    /// averages (bit for bit on 2 ranks; on more, up to the summation order of Gloo's ring).
    pub overlap_grads: bool,
}

impl Default for DistConfig {
    fn default() -> Self {
        DistConfig { timeout_s: 1800, check_every: 100, bucket_mb: 25.0, sync_bn: false, sync_marginals: true, overlap_grads: true }
    }
}

impl DistConfig {
    pub fn validate(&self) -> Result<()> {
        if self.timeout_s == 0 {
            return Err(Error::config("dist.timeout_s", "must be at least 1 second"));
        }
        if !(self.bucket_mb > 0.0 && self.bucket_mb.is_finite()) {
            return Err(Error::config("dist.bucket_mb", format!("must be a positive size in MiB, got {}", self.bucket_mb)));
        }
        Ok(())
    }
}

fn dist_err(e: ghostpoint_dist::DistError) -> Error {
    Error::runtime(format!("distributed: {e}"))
}

/// Join the ranks described by the environment (a single process without `WORLD_SIZE`).
pub fn join(cfg: &DistConfig) -> Result<World> {
    let world = World::from_env(Duration::from_secs(cfg.timeout_s)).map_err(dist_err)?;
    if world.distributed() {
        tracing::info!("rank {} of {} (local rank {}), Gloo over c10d", world.rank, world.size, world.local_rank);
    }
    Ok(world)
}

/// The device of this rank: `auto` and `cuda` mean the GPU of its local rank (one process a GPU, as
/// torch's recipe); `cpu` and an explicit `cuda:N` are kept.
pub fn rank_device(setting: &str, world: &World) -> Result<tch::Device> {
    let device = crate::util::device::parse_device(setting)?;
    if !world.distributed() || !matches!(setting, "auto" | "cuda") || device == tch::Device::Cpu {
        return Ok(device);
    }
    crate::util::device::parse_device(&format!("cuda:{}", world.local_rank))
}

/// A training config that can run data-parallel.
pub trait DataParallel: Serialize + Default {
    fn dist(&self) -> &DistConfig;
    fn device(&self) -> &str;
    fn threads(&self) -> i32;
    /// (`loader.batch_size`, `optim.accum_steps`): the global batch.
    fn global_batch(&self) -> (usize, u64);
}

/// `DataParallel` for a job config with the usual `dist`, `device`, `threads`, `loader.batch_size`
/// and `optim.accum_steps` fields.
macro_rules! data_parallel_config {
    ($config:ty) => {
        impl $crate::train::dist::DataParallel for $config {
            fn dist(&self) -> &$crate::train::dist::DistConfig {
                &self.dist
            }
            fn device(&self) -> &str {
                &self.device
            }
            fn threads(&self) -> i32 {
                self.threads
            }
            fn global_batch(&self) -> (usize, u64) {
                (self.loader.batch_size, self.optim.accum_steps)
            }
        }
    };
}
pub(crate) use data_parallel_config;

/// This process's place in a (possibly data-parallel) training run: rank 0 of 1 for a plain one.
pub struct Ranks {
    /// Shared with the SyncBatchNorm sum when that is on.
    pub world: std::rc::Rc<World>,
    pub shard: Shard,
}

/// The common start of a training job that may run as ranks: join them, check that every rank has
/// rank 0's config, split the global batch and pick this rank's device.
pub fn join_ranks<C: DataParallel>(cfg: &C) -> Result<(Ranks, tch::Device)> {
    let world = join(cfg.dist())?;
    check_same_config(&world, cfg)?;
    let (batch, accum) = cfg.global_batch();
    let shard = Shard::plan(world.rank, world.size, batch, accum)?;
    let device = rank_device(cfg.device(), &world)?;
    let world = std::rc::Rc::new(world);
    if cfg.dist().sync_bn && world.distributed() {
        install_sync_bn(world.clone());
    }
    if cfg.dist().sync_marginals && world.distributed() {
        crate::nn::span::install(Some(world.clone()));
    }
    Ok((Ranks { world, shard }, device))
}

/// Open the run directory: rank 0 as [`RunDir::start_training`] does, the others as followers once
/// rank 0 has it (they learn at a barrier when it could not).
pub fn open_run<C: DataParallel>(
    ranks: &Ranks,
    command: &str,
    cfg: &C,
    run_dir: Option<&std::path::Path>,
    resume: Option<&std::path::Path>,
    force: bool,
) -> Result<crate::util::rundir::Started> {
    use crate::util::rundir::RunDir;
    let started = match ranks.world.is_main() {
        true => RunDir::start_training(command, run_dir, resume, force, cfg, cfg.threads()),
        false => Ok(RunDir::follower(resume.or(run_dir), cfg.threads())),
    };
    ranks.world.barrier().map_err(|e| Error::runtime(format!("distributed: rank 0 did not start the run ({e}); see rank 0's error")))?;
    started
}

/// [`join_ranks`] then [`open_run`].
pub fn start<C: DataParallel>(
    command: &str,
    cfg: &C,
    run_dir: Option<&std::path::Path>,
    resume: Option<&std::path::Path>,
    force: bool,
) -> Result<(Ranks, crate::util::rundir::Started, tch::Device)> {
    let (ranks, device) = join_ranks(cfg)?;
    let started = open_run(&ranks, command, cfg, run_dir, resume, force)?;
    Ok((ranks, started, device))
}

/// SyncBatchNorm on this thread: BatchNorm1d's statistics summed over the ranks of `world` with the
/// differentiable all-reduce (on the CPU: Gloo; a CUDA tensor goes through host memory).
pub fn install_sync_bn(world: std::rc::Rc<World>) {
    let sum = move |t: &Tensor| -> Result<Tensor> {
        let device = t.device();
        let host = if device == tch::Device::Cpu { t.contiguous() } else { t.to_device(tch::Device::Cpu).contiguous() };
        Ok(world.all_reduce_sum_autograd(&host).map_err(dist_err)?.to_device(device))
    };
    crate::nn::layers::set_batch_sum(Some(Box::new(sum)));
}

/// Where a resumed run is in its epoch at this world size: the saved micro-batch position (of the
/// layout it was saved with; none recorded: one process with `batch_size`) as scans, then as this
/// rank's micro-batches. Refused when it does not fall on one.
pub fn resume_position(saved: &crate::train::kit::TrainState, batch_size: usize, shard: &Shard) -> Result<usize> {
    let was = saved.layout.unwrap_or(crate::train::kit::BatchLayout { world_size: 1, micro_batch: batch_size });
    shard.batches_for(saved.batch_in_epoch * was.micro_batch * was.world_size)
}

impl Ranks {
    /// The split a checkpoint records (none for one process).
    pub fn layout(&self) -> Option<crate::train::kit::BatchLayout> {
        self.world.distributed().then_some(crate::train::kit::BatchLayout { world_size: self.world.size, micro_batch: self.shard.micro_batch })
    }

    /// The loader settings of one rank's micro-batches.
    pub fn micro_loader(&self, cfg: &crate::data::loader::LoaderConfig) -> crate::data::loader::LoaderConfig {
        crate::data::loader::LoaderConfig { batch_size: self.shard.micro_batch, ..cfg.clone() }
    }
}

/// Whether every rank has `has` (one small all-reduce; `has` itself for one process).
pub fn every_rank(world: &World, has: bool) -> Result<bool> {
    Ok(world.sum_f64(if has { 1.0 } else { 0.0 }).map_err(dist_err)? >= world.size as f64)
}

/// Every rank's `items` on rank 0, in rank order (`None` on the other ranks; `[items]` for one
/// process). They travel as JSON (serde_json writes floats so that they read back exactly) over
/// two all-gathers: the lengths, then the bytes padded to the longest.
pub fn gather_on_main<T: Serialize + serde::de::DeserializeOwned>(world: &World, items: T) -> Result<Option<Vec<T>>> {
    if !world.distributed() {
        return Ok(Some(vec![items]));
    }
    let bytes = serde_json::to_vec(&items).map_err(|e| Error::runtime(format!("distributed: encoding for the gather: {e}")))?;
    let lens = world.all_gather(&Tensor::from_slice(&[bytes.len() as i64])).map_err(dist_err)?;
    let lens: Vec<i64> = Vec::try_from(&lens.view([-1]))?;
    let max = lens.iter().copied().max().unwrap_or(0) as usize;
    let mut padded = bytes;
    padded.resize(max, 0);
    let all = world.all_gather(&Tensor::from_slice(&padded)).map_err(dist_err)?; // [W, max] uint8
    if !world.is_main() {
        return Ok(None);
    }
    let all: Vec<u8> = Vec::try_from(&all.view([-1]))?;
    lens.iter()
        .enumerate()
        .map(|(r, &n)| {
            serde_json::from_slice(&all[r * max..r * max + n as usize])
                .map_err(|e| Error::runtime(format!("distributed: decoding rank {r}'s part of the gather: {e}")))
        })
        .collect::<Result<Vec<T>>>()
        .map(Some)
}

/// Refuse a data-parallel launch of a command that runs only as one process.
pub fn refuse_launch(command: &str) -> Result<()> {
    match Launch::from_env().map_err(dist_err)? {
        Some(l) if l.world_size > 1 => Err(Error::config(
            "WORLD_SIZE",
            format!("`{command}` runs as one process (WORLD_SIZE={}): data-parallel runs exist for `pretrain`, `distill`, `probe` and `finetune`", l.world_size),
        )),
        _ => Ok(()),
    }
}

/// How one rank takes its part of a global batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub rank: usize,
    pub world_size: usize,
    /// Scans a micro-batch on this rank.
    pub micro_batch: usize,
    /// Micro-batches a rank accumulates into one optimizer step.
    pub accum: u64,
}

impl Shard {
    /// Split the global batch `batch_size × accum` over `world`: the micro-batch is divided when it
    /// can be (keeping `accum`), else the accumulation.
    pub fn plan(rank: usize, world_size: usize, batch_size: usize, accum: u64) -> Result<Shard> {
        let w = world_size;
        let (micro_batch, accum) = if batch_size.is_multiple_of(w) {
            (batch_size / w, accum)
        } else if accum.is_multiple_of(w as u64) {
            (batch_size, accum / w as u64)
        } else {
            return Err(Error::config(
                "loader.batch_size",
                format!(
                    "the global batch {batch_size} × optim.accum_steps {accum} cannot be split over {w} ranks: one of the two must be a multiple of WORLD_SIZE"
                ),
            ));
        };
        Ok(Shard { rank, world_size: w, micro_batch, accum })
    }

    /// Scans of the epoch (padded order) consumed after `batches` micro-batches of every rank.
    pub fn scans_after(&self, batches: usize) -> usize {
        batches * self.micro_batch * self.world_size
    }

    /// This rank's micro-batch position for `scans` consumed scans of the epoch.
    pub fn batches_for(&self, scans: usize) -> Result<usize> {
        let per = self.micro_batch * self.world_size;
        if !scans.is_multiple_of(per) {
            return Err(Error::config(
                "WORLD_SIZE",
                format!("the checkpoint is {scans} scans into its epoch, not a whole number of this world size's micro-batches ({per} scans): resume with the world size it was saved with"),
            ));
        }
        Ok(scans / per)
    }
}

/// A 64-bit FNV-1a hash (for comparing configs across ranks).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Every rank must run rank 0's config: refused at start, naming the ranks that differ.
pub fn check_same_config<T: Serialize>(world: &World, cfg: &T) -> Result<()> {
    if !world.distributed() {
        return Ok(());
    }
    let text = serde_yaml::to_string(cfg).map_err(|e| Error::runtime(format!("yaml: {e}")))?;
    let h = fnv1a(text.as_bytes()) as i64;
    let all = world.all_gather(&Tensor::from_slice(&[h])).map_err(dist_err)?;
    let hashes = Vec::<i64>::try_from(all.flatten(0, -1)).map_err(|e| Error::runtime(e.to_string()))?;
    let differ: Vec<usize> = (0..hashes.len()).filter(|&r| hashes[r] != hashes[0]).collect();
    if !differ.is_empty() {
        return Err(Error::config(
            "config",
            format!("rank(s) {differ:?} resolved a config different from rank 0's (every rank must get the same --config and --set)"),
        ));
    }
    Ok(())
}

/// The variables of `vs` that `keep` accepts, in name order (the same order on every rank).
fn sorted_variables(vs: &VarStore, keep: impl Fn(&str, &Tensor) -> bool) -> Vec<(String, Tensor)> {
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(n, t)| keep(n, t)).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named
}

/// The trainable variables of `vs` in name order.
fn named_trainable(vs: &VarStore) -> Vec<(String, Tensor)> {
    sorted_variables(vs, |_, t| t.requires_grad())
}

/// Rank 0's values of every variable of `vs` on every rank (DDP's start).
pub fn broadcast_params(world: &World, vs: &VarStore) -> Result<()> {
    if !world.distributed() {
        return Ok(());
    }
    let vars = sorted_variables(vs, |_, _| true);
    tch::no_grad(|| -> Result<()> {
        for (_, mut v) in vars {
            let mut host = v.to_device(tch::Device::Cpu).contiguous();
            world.broadcast(&mut host, 0).map_err(dist_err)?;
            v.copy_(&host);
        }
        Ok(())
    })
}

/// BatchNorm's running statistics (buffers, not trained).
fn is_buffer(name: &str) -> bool {
    name.ends_with("running_mean") || name.ends_with("running_var") || name.ends_with("num_batches_tracked")
}

/// Rank 0's BatchNorm running statistics on every rank, as DDP's `broadcast_buffers` keeps them
/// (each rank updated its own from its scans; only rank 0's are saved).
pub fn broadcast_buffers(world: &World, vs: &VarStore) -> Result<()> {
    if !world.distributed() {
        return Ok(());
    }
    let bufs = sorted_variables(vs, |n, _| is_buffer(n));
    if bufs.is_empty() {
        return Ok(());
    }
    tch::no_grad(|| -> Result<()> {
        let flat: Vec<Tensor> = bufs.iter().map(|(_, b)| b.to_device(tch::Device::Cpu).to_kind(Kind::Double).flatten(0, -1)).collect();
        let mut all = Tensor::cat(&flat, 0);
        world.broadcast(&mut all, 0).map_err(dist_err)?;
        let mut off = 0i64;
        for (_, b) in &bufs {
            let n = b.numel() as i64;
            b.shallow_clone().copy_(&all.narrow(0, off, n).view_(b.size()).to_device(b.device()).to_kind(b.kind()));
            off += n;
        }
        Ok(())
    })
}

/// The gradient average of a training loop over the ranks: overlapped with the backward of each
/// optimizer step's last micro-batch (`dist.overlap_grads`, the shim's reducer with hooks on every
/// trainable variable of `vs`, in [`named_trainable`] order), or after it ([`average_grads`]). On a
/// single process both calls do nothing.
pub struct GradSync<'w> {
    world: &'w World,
    reducer: Option<ghostpoint_dist::Reducer<'w>>,
    bucket_mb: f64,
    /// Optimizer steps and buckets so far, and the buckets that started during a backward.
    pub steps: u64,
    pub early_buckets: u64,
}

impl<'w> GradSync<'w> {
    pub fn new(world: &'w World, vs: &VarStore, cfg: &DistConfig) -> Result<GradSync<'w>> {
        let reducer = if world.distributed() && cfg.overlap_grads {
            let params: Vec<Tensor> = named_trainable(vs).into_iter().map(|(_, t)| t).collect();
            world.reducer(&params, bucket_numel(cfg.bucket_mb)).map_err(dist_err)?
        } else {
            None
        };
        Ok(GradSync { world, reducer, bucket_mb: cfg.bucket_mb, steps: 0, early_buckets: 0 })
    }

    /// Before a backward: `last` when it ends the optimizer step's accumulation.
    pub fn before_backward(&mut self, last: bool) -> Result<()> {
        match &mut self.reducer {
            Some(r) if last => r.arm().map_err(dist_err),
            _ => Ok(()),
        }
    }

    /// After the step's last micro-batch (run or skipped): every gradient is the average over the ranks.
    pub fn average(&mut self, vs: &VarStore) -> Result<()> {
        self.steps += 1;
        match &mut self.reducer {
            Some(r) => {
                self.early_buckets += r.finish().map_err(dist_err)? as u64;
                Ok(())
            }
            None => average_grads(self.world, vs, self.bucket_mb),
        }
    }
}

impl Drop for GradSync<'_> {
    fn drop(&mut self) {
        if self.reducer.is_some() && self.steps > 0 {
            tracing::info!("gradient all-reduce: {} bucket(s) started during the backward over {} step(s)", self.early_buckets, self.steps);
        }
    }
}

fn bucket_numel(bucket_mb: f64) -> i64 {
    (bucket_mb * 1024.0 * 1024.0 / 4.0).max(1.0) as i64
}

/// Average the gradients of `vs` over the ranks, in buckets of `bucket_mb`. A parameter without a
/// gradient on this rank takes part as zeros when another rank has one (a single process that
/// accumulated those micro-batches would have it), and stays without one when no rank has.
pub fn average_grads(world: &World, vs: &VarStore, bucket_mb: f64) -> Result<()> {
    if !world.distributed() {
        return Ok(());
    }
    let params = named_trainable(vs);
    tch::no_grad(|| -> Result<()> {
        let mut defined = Tensor::from_slice(&params.iter().map(|(_, p)| f32::from(u8::from(p.grad().defined()))).collect::<Vec<f32>>());
        world.all_reduce_sum(&mut defined).map_err(dist_err)?;
        let any = Vec::<f32>::try_from(&defined).map_err(|e| Error::runtime(e.to_string()))?;
        let mut grads = Vec::new();
        for ((_, p), &n) in params.iter().zip(&any) {
            if n == 0.0 {
                continue;
            }
            if !p.grad().defined() {
                // Accumulates a zero gradient: the parameter now has one, as after a zero_grad.
                tch::with_grad(|| (p.sum(Kind::Float) * 0.0).backward());
            }
            grads.push(p.grad());
        }
        let cap = bucket_numel(bucket_mb);
        let w = world.size as f64;
        let mut start = 0;
        while start < grads.len() {
            let mut end = start;
            let mut numel = 0i64;
            while end < grads.len() && (end == start || numel + grads[end].numel() as i64 <= cap) {
                numel += grads[end].numel() as i64;
                end += 1;
            }
            let flat: Vec<Tensor> = grads[start..end].iter().map(|g| g.to_device(tch::Device::Cpu).to_kind(Kind::Float).flatten(0, -1)).collect();
            let mut bucket = Tensor::cat(&flat, 0);
            world.all_reduce_sum(&mut bucket).map_err(dist_err)?;
            let bucket = bucket / w;
            let mut off = 0i64;
            for g in &grads[start..end] {
                let n = g.numel() as i64;
                let part = bucket.narrow(0, off, n).view_(g.size()).to_device(g.device()).to_kind(g.kind());
                g.shallow_clone().copy_(&part);
                off += n;
            }
            start = end;
        }
        Ok(())
    })
}

/// The EMA teacher (or any store) must be the same on every rank: the sum and the index-weighted
/// sum of its values, compared with rank 0's at `step`.
pub fn check_in_step(world: &World, vs: &VarStore, step: u64, what: &str) -> Result<()> {
    if !world.distributed() {
        return Ok(());
    }
    let vars = sorted_variables(vs, |_, _| true);
    let (mut s, mut ws) = (0.0f64, 0.0f64);
    tch::no_grad(|| {
        for (i, (_, v)) in vars.iter().enumerate() {
            let x = v.sum(Kind::Double).double_value(&[]);
            s += x;
            ws += (i + 1) as f64 * x;
        }
    });
    let all = world.all_gather(&Tensor::from_slice(&[s, ws])).map_err(dist_err)?;
    let sums = Vec::<f64>::try_from(all.flatten(0, -1)).map_err(|e| Error::runtime(e.to_string()))?;
    let differ: Vec<usize> = (0..world.size).filter(|&r| sums[2 * r] != sums[0] || sums[2 * r + 1] != sums[1]).collect();
    if !differ.is_empty() {
        return Err(Error::runtime(format!(
            "distributed: after step {step} the {what} of rank(s) {differ:?} differs from rank 0's (checksums {sums:?}): the ranks have diverged"
        )));
    }
    Ok(())
}

/// A signal received by any rank stops every rank after the same step: the lowest signal number
/// pending anywhere, or none.
pub fn agreed_signal(world: &World, local: Option<i32>) -> Result<Option<i32>> {
    if !world.distributed() {
        return Ok(local);
    }
    let all = world.all_gather(&Tensor::from_slice(&[local.unwrap_or(0) as i64])).map_err(dist_err)?;
    let sigs = Vec::<i64>::try_from(all.flatten(0, -1)).map_err(|e| Error::runtime(e.to_string()))?;
    Ok(sigs.into_iter().filter(|&s| s > 0).min().map(|s| s as i32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_plans_keep_the_global_batch() {
        let s = Shard::plan(0, 1, 2, 3).unwrap();
        assert_eq!(s, Shard { rank: 0, world_size: 1, micro_batch: 2, accum: 3 });
        // The micro-batch is divided when it can be, else the accumulation; else refused.
        assert_eq!(Shard::plan(1, 2, 4, 3).unwrap(), Shard { rank: 1, world_size: 2, micro_batch: 2, accum: 3 });
        assert_eq!(Shard::plan(1, 2, 1, 2).unwrap(), Shard { rank: 1, world_size: 2, micro_batch: 1, accum: 1 });
        let e = Shard::plan(0, 2, 3, 3).unwrap_err().to_string();
        assert!(e.contains("cannot be split over 2 ranks"), "{e}");
        // Two ranks of batch 1 × accum 2: 4 micro-batches of every rank consume 8 scans.
        let r1 = Shard { rank: 1, world_size: 2, micro_batch: 1, accum: 1 };
        assert_eq!(r1.scans_after(4), 8);
        assert_eq!(r1.batches_for(8).unwrap(), 4);
        assert!(r1.batches_for(7).unwrap_err().to_string().contains("resume with the world size"));
    }

    #[test]
    fn fnv1a_matches_the_published_vectors() {
        // From the FNV reference test vectors (draft-eastlake-fnv): "" and "a".
        assert_eq!(fnv1a(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a(b"a"), 0xaf63dc4c8601ec8c);
    }
}
