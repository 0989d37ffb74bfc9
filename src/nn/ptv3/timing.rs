//! Opt-in wall-clock accounting of the forward pass by operator family (kernel maps, sparse
//! convolution, patch attention), for the benchmark. Disabled by default: `start` returns `None` and
//! costs one atomic load. On CUDA the timers synchronise the device so that times are not launch
//! times (which slows the run slightly; enable only when profiling).
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    KernelMap,
    SparseConv,
    Attention,
    /// Level hierarchy: serialization, pooling geometry (clusters, mean coordinates, re-sorting).
    Hierarchy,
}

static ENABLED: AtomicBool = AtomicBool::new(false);
/// CUDA ordinal to synchronise, or −1 for CPU.
static CUDA: AtomicI64 = AtomicI64::new(-1);
static NANOS: [AtomicU64; 4] = [AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0), AtomicU64::new(0)];

/// Enable the timers (`cuda` = device ordinal to synchronise).
pub fn enable(cuda: Option<usize>) {
    CUDA.store(cuda.map_or(-1, |c| c as i64), Ordering::Relaxed);
    ENABLED.store(true, Ordering::Relaxed);
}

pub fn disable() {
    ENABLED.store(false, Ordering::Relaxed);
}

fn sync() {
    let c = CUDA.load(Ordering::Relaxed);
    if c >= 0 {
        tch::Cuda::synchronize(c);
    }
}

pub fn start() -> Option<Instant> {
    if ENABLED.load(Ordering::Relaxed) {
        sync();
        Some(Instant::now())
    } else {
        None
    }
}

pub fn stop(part: Part, t: Option<Instant>) {
    if let Some(t) = t {
        sync();
        NANOS[part as usize].fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
    }
}

/// Seconds accumulated per part since the last reset.
#[derive(Debug, Clone, Copy, Default)]
pub struct Times {
    pub kernel_map: f64,
    pub sparse_conv: f64,
    pub attention: f64,
    pub hierarchy: f64,
}

impl std::ops::AddAssign for Times {
    fn add_assign(&mut self, o: Times) {
        self.kernel_map += o.kernel_map;
        self.sparse_conv += o.sparse_conv;
        self.attention += o.attention;
        self.hierarchy += o.hierarchy;
    }
}

pub fn take() -> Times {
    let g = |i: usize| NANOS[i].swap(0, Ordering::Relaxed) as f64 * 1e-9;
    Times { kernel_map: g(0), sparse_conv: g(1), attention: g(2), hierarchy: g(3) }
}
