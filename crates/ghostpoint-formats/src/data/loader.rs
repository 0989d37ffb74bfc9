//! The streaming loader: worker threads load and prepare scans ahead of the consumer, a bounded number
//! of batches at a time, in an order that is a deterministic shuffle of the epoch (from the seed) and
//! independent of the number of workers. Each scan gets its own RNG, derived from (seed, epoch, scan),
//! so augmentations are reproducible too.
//!
//! The per-scan work is a closure (`prepare`), so detection (one augmented, grid-sampled view) and
//! pretraining (two views, masking) share the machinery.
use crate::data::scan::{Annotation, Point, Scan};
use crate::data::source::ScanSource;
use crate::data::transforms::{augment, Augment, ViewTransform};
use crate::error::{Error, Result};
use crate::geom::voxel::grid_sample;
use crate::util::rng::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};

/// Loader settings.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LoaderConfig {
    /// Scans per batch.
    pub batch_size: usize,
    /// Worker threads (0 = number of cores).
    pub workers: usize,
    /// Batches prepared ahead of the consumer.
    pub prefetch: usize,
    /// Shuffle the scan order every epoch (deterministically from the seed).
    pub shuffle: bool,
    /// Drop the last incomplete batch.
    pub drop_last: bool,
    /// A bad scan (unreadable, truncated, empty or non-finite): `error` stops the run naming it, `skip`
    /// leaves it out of its batch, counted and listed (`Loader::take_skipped`).
    pub on_bad_scan: OnBadScan,
    /// Memory bounds: a scan with more points (after merging its sweeps) or more annotated boxes than
    /// this is a bad scan ("too large", refused before anything is built from it: voxels, attention
    /// windows and target heatmaps grow with both). The defaults are far above every real sensor
    /// (a nuScenes 10-sweep scan has ~0.3 M points, a Waymo frame ~0.18 M; their busiest keyframes
    /// ~0.4 k boxes) and below what a 24 GiB machine survives in one step of the base configs.
    pub max_points: usize,
    pub max_boxes: usize,
}

/// Default `loader.max_points`: about 7× a nuScenes 10-sweep scan.
pub const MAX_POINTS: usize = 2_000_000;
/// Default `loader.max_boxes`: about 5× the busiest nuScenes / Waymo keyframe.
pub const MAX_BOXES: usize = 2_000;

/// What the loader does with a scan that fails to load or prepare.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum OnBadScan {
    #[default]
    Error,
    Skip,
}

impl OnBadScan {
    /// The config / flag value: `error` | `skip`.
    pub fn name(self) -> &'static str {
        match self {
            OnBadScan::Error => "error",
            OnBadScan::Skip => "skip",
        }
    }

    /// What a reader does with the unreadable rest of a file (a cut-off segment or log) found when
    /// indexing it: `error` fails with it; `skip` keeps its message, for a scan that fails to load
    /// with it (listed by the loader).
    pub fn lost_rest(self, lost: Option<Error>) -> Result<Option<String>> {
        match (lost, self) {
            (None, _) => Ok(None),
            (Some(e), OnBadScan::Error) => Err(e),
            (Some(e), OnBadScan::Skip) => Ok(Some(e.to_string())),
        }
    }
}

/// A scan left out under `on_bad_scan: skip`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkippedScan {
    pub epoch: u64,
    pub scan: String,
    pub error: String,
}

/// The error for a scan without points (a bad scan: empty, or every point non-finite).
pub fn empty_scan_error(scan: &Scan) -> Error {
    Error::data(format!("scan {}", scan.id), format!("empty scan: no (finite) points, in {}", scan.scene))
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig {
            batch_size: 2,
            workers: 0,
            prefetch: 4,
            shuffle: true,
            drop_last: false,
            on_bad_scan: OnBadScan::Error,
            max_points: MAX_POINTS,
            max_boxes: MAX_BOXES,
        }
    }
}

impl LoaderConfig {
    pub fn validate(&self, key: &str) -> Result<()> {
        if self.batch_size == 0 {
            return Err(Error::config(format!("{key}.batch_size"), "must be at least 1"));
        }
        if self.prefetch == 0 {
            return Err(Error::config(format!("{key}.prefetch"), "must be at least 1"));
        }
        if self.max_points == 0 {
            return Err(Error::config(format!("{key}.max_points"), "must be at least 1"));
        }
        Ok(())
    }
}

/// The per-scan preparation run on a worker: `(scan, its RNG) → item`.
pub type Prepare<T> = Arc<dyn Fn(Scan, &mut Rng) -> Result<T> + Send + Sync>;

pub struct Loader<T> {
    source: Arc<dyn ScanSource>,
    cfg: LoaderConfig,
    seed: u64,
    prepare: Prepare<T>,
    /// Optional subset of source indices (label fractions); None = all.
    subset: Option<Vec<usize>>,
    /// Scans skipped under `on_bad_scan: skip`, not yet taken by the consumer.
    skipped: Arc<Mutex<Vec<SkippedScan>>>,
    /// (rank, world size) of a data-parallel run: this rank's share of each epoch's order.
    shard: Option<(usize, usize)>,
}

/// Batches of `cfg.batch_size` in an epoch of `scans` scans (the last one partial unless
/// `cfg.drop_last`).
pub fn batches_per_epoch(scans: usize, cfg: &LoaderConfig) -> usize {
    if cfg.drop_last {
        scans / cfg.batch_size
    } else {
        scans.div_ceil(cfg.batch_size)
    }
}

impl<T: Send + 'static> Loader<T> {
    pub fn new(source: Arc<dyn ScanSource>, cfg: LoaderConfig, seed: u64, prepare: Prepare<T>) -> Loader<T> {
        Loader { source, cfg, seed, prepare, subset: None, skipped: Arc::new(Mutex::new(Vec::new())), shard: None }
    }

    pub fn with_subset(mut self, subset: Vec<usize>) -> Loader<T> {
        self.subset = Some(subset);
        self
    }

    /// Read only rank `rank`'s share of every epoch, as torch's `DistributedSampler` does: the epoch
    /// order padded to a multiple of `world` by repeating its start, then every `world`-th scan
    /// from position `rank`. Every rank has the same number of scans (and of batches).
    pub fn with_shard(mut self, rank: usize, world: usize) -> Loader<T> {
        assert!(world >= 1 && rank < world, "rank {rank} of {world}");
        self.shard = (world > 1).then_some((rank, world));
        self
    }

    /// The scans skipped (under `on_bad_scan: skip`) since the last call.
    pub fn take_skipped(&self) -> Vec<SkippedScan> {
        std::mem::take(&mut *self.skipped.lock().unwrap_or_else(|e| e.into_inner()))
    }

    pub fn source(&self) -> &Arc<dyn ScanSource> {
        &self.source
    }

    pub fn num_scans(&self) -> usize {
        self.subset.as_ref().map(|s| s.len()).unwrap_or(self.source.len())
    }

    /// This loader's batches of an epoch (of this rank's share, with a shard).
    pub fn batches_per_epoch(&self) -> usize {
        let n = match self.shard {
            Some((_, w)) => self.num_scans().div_ceil(w),
            None => self.num_scans(),
        };
        batches_per_epoch(n, &self.cfg)
    }

    /// The scan order of an epoch (indices into the source); this rank's share of it with a shard.
    pub fn order(&self, epoch: u64) -> Vec<usize> {
        let mut base: Vec<usize> = self.subset.clone().unwrap_or_else(|| (0..self.source.len()).collect());
        if self.cfg.shuffle {
            Rng::derived(self.seed, &[0x5348_5546, epoch]).shuffle(&mut base);
        }
        match self.shard {
            Some((rank, world)) if !base.is_empty() => {
                let padded = base.len().div_ceil(world) * world;
                (rank..padded).step_by(world).map(|j| base[j % base.len()]).collect()
            }
            _ => base,
        }
    }

    /// Iterate the batches of one epoch, starting at batch `skip` (for resuming mid-epoch).
    pub fn epoch(&self, epoch: u64, skip: usize) -> EpochIter<T> {
        let order = self.order(epoch);
        let bs = self.cfg.batch_size;
        let nb = self.batches_per_epoch();
        let batches: Vec<Vec<usize>> = (0..nb).map(|b| order[b * bs..((b + 1) * bs).min(order.len())].to_vec()).collect();
        let shared = Arc::new(Shared {
            state: Mutex::new(State { results: BTreeMap::new(), consumed: skip }),
            cv: Condvar::new(),
            next: AtomicUsize::new(skip),
            stop: AtomicBool::new(false),
        });
        let workers = if self.cfg.workers == 0 {
            std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2)
        } else {
            self.cfg.workers
        };
        let batches = Arc::new(batches);
        let mut handles = Vec::new();
        for _ in 0..workers.min(nb.saturating_sub(skip)).max(1) {
            let (shared, batches, source, prepare) = (shared.clone(), batches.clone(), self.source.clone(), self.prepare.clone());
            let (prefetch, seed, policy, skipped) = (self.cfg.prefetch, self.seed, self.cfg.on_bad_scan, self.skipped.clone());
            let limits = (self.cfg.max_points, self.cfg.max_boxes);
            handles.push(std::thread::spawn(move || loop {
                let b = shared.next.fetch_add(1, Ordering::SeqCst);
                if b >= batches.len() || shared.stop.load(Ordering::SeqCst) {
                    return;
                }
                {
                    // Bounded prefetch: wait until the consumer is within `prefetch` batches.
                    let mut st = shared.state.lock().unwrap_or_else(|e| e.into_inner());
                    while b >= st.consumed + prefetch && !shared.stop.load(Ordering::SeqCst) {
                        st = shared.cv.wait(st).unwrap_or_else(|e| e.into_inner());
                    }
                }
                if shared.stop.load(Ordering::SeqCst) {
                    return;
                }
                let mut result: Result<Vec<T>> = Ok(Vec::with_capacity(batches[b].len()));
                for &i in &batches[b] {
                    match (load_one(source.as_ref(), prepare.as_ref(), limits, seed, epoch, i), policy) {
                        (Ok(item), _) => {
                            if let Ok(v) = result.as_mut() {
                                v.push(item)
                            }
                        }
                        (Err(e), OnBadScan::Skip) => {
                            let s = SkippedScan { epoch, scan: source.id(i), error: e.to_string() };
                            skipped.lock().unwrap_or_else(|e| e.into_inner()).push(s);
                        }
                        (Err(e), OnBadScan::Error) => {
                            result = Err(e);
                            break;
                        }
                    }
                }
                let mut st = shared.state.lock().unwrap_or_else(|e| e.into_inner());
                st.results.insert(b, result);
                shared.cv.notify_all();
            }));
        }
        EpochIter { shared, handles, cursor: skip, total: nb, wait_ns: 0 }
    }
}

/// Load and prepare scan `i` on a worker. An error or a panic becomes an error naming the scan, so it
/// reaches the consumer (which then unwinds normally and cleans up) instead of killing the worker.
fn load_one<T>(
    source: &dyn ScanSource,
    prepare: &(dyn Fn(Scan, &mut Rng) -> Result<T> + Send + Sync),
    (max_points, max_boxes): (usize, usize),
    seed: u64,
    epoch: u64,
    i: usize,
) -> Result<T> {
    let run = || {
        let mut rng = Rng::derived(seed, &[epoch, i as u64]);
        let scan = source.load(i)?;
        check_size(&scan, max_points, max_boxes)?;
        prepare(scan, &mut rng)
    };
    // The scan, and its file where the error does not name it already.
    let at = |msg: &str| match source.file(i) {
        Some(f) if !msg.contains(&f) => format!("scan {} ({f})", source.id(i)),
        _ => format!("scan {}", source.id(i)),
    };
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)) {
        Ok(Ok(item)) => Ok(item),
        Ok(Err(e)) => {
            let msg = e.to_string();
            Err(Error::data(at(&msg), msg))
        }
        Err(panic) => {
            let msg = format!("loading or preparing it panicked (a bug; please report): {}", panic_message(panic.as_ref()));
            Err(Error::data(at(&msg), msg))
        }
    }
}

/// A scan beyond the memory bounds (`loader.max_points` / `loader.max_boxes`) is a bad scan.
fn check_size(scan: &Scan, max_points: usize, max_boxes: usize) -> Result<()> {
    let too_large = |n: usize, what: &str, key: &str, max: usize| {
        Error::data(
            format!("scan {}", scan.id),
            format!("too large: {n} {what}, more than loader.{key} = {max} (a bound on memory; raise it with --set loader.{key}=N if the scan is real)"),
        )
    };
    if scan.points.len() > max_points {
        return Err(too_large(scan.points.len(), "points", "max_points", max_points));
    }
    if scan.boxes.len() > max_boxes {
        return Err(too_large(scan.boxes.len(), "annotated boxes", "max_boxes", max_boxes));
    }
    Ok(())
}

/// The message of a caught panic payload.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".to_string())
}

struct State<T> {
    results: BTreeMap<usize, Result<Vec<T>>>,
    consumed: usize,
}

struct Shared<T> {
    state: Mutex<State<T>>,
    cv: Condvar,
    next: AtomicUsize,
    stop: AtomicBool,
}

pub struct EpochIter<T> {
    shared: Arc<Shared<T>>,
    handles: Vec<std::thread::JoinHandle<()>>,
    cursor: usize,
    total: usize,
    /// Nanoseconds the consumer spent waiting for batches (0 when the loader keeps up).
    pub wait_ns: u64,
}

impl<T> EpochIter<T> {
    /// Index of the next batch.
    pub fn position(&self) -> usize {
        self.cursor
    }
}

impl<T> Iterator for EpochIter<T> {
    type Item = Result<Vec<T>>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.cursor >= self.total {
            return None;
        }
        let t0 = std::time::Instant::now();
        let mut st = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(r) = st.results.remove(&self.cursor) {
                self.cursor += 1;
                st.consumed = self.cursor;
                self.shared.cv.notify_all();
                self.wait_ns += t0.elapsed().as_nanos() as u64;
                return Some(r);
            }
            // Workers catch their panics, so this is a backstop: never wait for a batch no one will post.
            if self.handles.iter().all(|h| h.is_finished()) {
                self.cursor = self.total;
                return Some(Err(Error::runtime(format!("loader: every worker exited before batch {} was ready", self.cursor))));
            }
            st = self.shared.cv.wait_timeout(st, std::time::Duration::from_millis(200)).unwrap_or_else(|e| e.into_inner()).0;
        }
    }
}

impl<T> Drop for EpochIter<T> {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.cv.notify_all();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

/// One augmented, grid-sampled view of a scan: the unit of work of `ghostpoint bench loader`, the two
/// steps that detection (`det::infer::prepare_sample`) and pretraining (`ssl::views`) also start with
/// before building their own samples.
#[derive(Debug, Clone)]
pub struct View {
    pub id: String,
    /// Features `[x, y, z, intensity/255, Δt]` of the kept points (one per 0.05 m voxel), view frame.
    pub points: Vec<Point>,
    /// Grid coordinates (grid-sample minimum subtracted).
    pub grid_coord: Vec<[i32; 3]>,
    /// Minimum integer cell subtracted, so `floor(p / grid) = grid_coord + grid_origin`.
    pub grid_origin: [i64; 3],
    /// Original-scan → view transform.
    pub transform: ViewTransform,
    /// Boxes in the view frame.
    pub boxes: Vec<Annotation>,
    /// lidarseg label per kept point, if the scan had them.
    pub semantic: Option<Vec<u8>>,
    pub scan_timestamp_us: i64,
}

/// Augment, then grid-sample at `grid` metres (random representative per voxel).
pub fn prepare_view(mut scan: Scan, augs: &[Augment], grid: f32, rng: &mut Rng) -> Result<View> {
    let transform = augment(&mut scan, augs, rng);
    let gs = grid_sample(scan.points.iter().map(|p| [p[0], p[1], p[2]]), grid, Some(rng))
        .map_err(|e| Error::data(&scan.id, e.to_string()))?;
    let points = gs.kept.iter().map(|&i| scan.points[i]).collect();
    let semantic = scan.semantic.as_ref().map(|s| gs.kept.iter().map(|&i| s[i]).collect());
    Ok(View {
        id: scan.id,
        points,
        grid_coord: gs.grid_coord,
        grid_origin: gs.origin,
        transform,
        boxes: scan.boxes,
        semantic,
        scan_timestamp_us: scan.timestamp_us,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Fake(usize);
    impl ScanSource for Fake {
        fn describe(&self) -> String {
            "fake".into()
        }
        fn len(&self) -> usize {
            self.0
        }
        fn id(&self, i: usize) -> String {
            i.to_string()
        }
        fn load(&self, i: usize) -> Result<Scan> {
            if i == 999 {
                return Err(Error::data("fake", "bad scan"));
            }
            std::thread::sleep(std::time::Duration::from_millis((i % 3) as u64));
            Ok(Scan { id: i.to_string(), points: vec![[i as f32, 0.0, 0.0, 0.0, 0.0]], ..Default::default() })
        }
    }

    fn ids(workers: usize, epoch: u64) -> Vec<String> {
        let cfg = LoaderConfig { batch_size: 3, workers, prefetch: 2, shuffle: true, drop_last: false, ..Default::default() };
        let prep: Prepare<(String, f64)> = Arc::new(|s: Scan, r: &mut Rng| Ok((s.id, r.uniform())));
        let l = Loader::new(Arc::new(Fake(20)), cfg, 42, prep);
        l.epoch(epoch, 0).flat_map(|b| b.unwrap()).map(|(id, u)| format!("{id}:{u}")).collect()
    }

    #[test]
    fn order_is_deterministic_and_independent_of_workers() {
        let a = ids(1, 0);
        assert_eq!(a.len(), 20);
        assert_eq!(a, ids(4, 0));
        assert_ne!(a, ids(2, 1));
        let mut seen: Vec<String> = a.iter().map(|s| s.split(':').next().unwrap().to_string()).collect();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 20);
    }

    /// torch.utils.data.DistributedSampler(shuffle=False) on 7 items and 3 replicas gives, by hand
    /// from its rule (pad with the start to 9, then `indices[rank::3]`): [0, 3, 6], [1, 4, 0], [2, 5, 1].
    #[test]
    fn shards_follow_distributed_sampler() {
        let cfg = LoaderConfig { batch_size: 2, workers: 1, prefetch: 1, shuffle: false, drop_last: false, ..Default::default() };
        let prep: Prepare<String> = Arc::new(|s: Scan, _: &mut Rng| Ok(s.id));
        let shard = |rank| Loader::new(Arc::new(Fake(7)), cfg.clone(), 1, prep.clone()).with_shard(rank, 3);
        let want = [[0, 3, 6], [1, 4, 0], [2, 5, 1]];
        for (rank, w) in want.iter().enumerate() {
            let l = shard(rank);
            assert_eq!(l.order(0), w.to_vec());
            assert_eq!(l.batches_per_epoch(), 2);
            let got: Vec<String> = l.epoch(0, 0).flat_map(|b| b.unwrap()).collect();
            assert_eq!(got, w.iter().map(|i| i.to_string()).collect::<Vec<_>>());
        }
        // Shuffled: the shards of one epoch are the single order, interleaved.
        let shuffled = LoaderConfig { shuffle: true, ..cfg.clone() };
        let one = Loader::new(Arc::new(Fake(6)), shuffled.clone(), 9, prep.clone()).order(3);
        let two: Vec<Vec<usize>> = (0..2).map(|r| Loader::new(Arc::new(Fake(6)), shuffled.clone(), 9, prep.clone()).with_shard(r, 2).order(3)).collect();
        let interleaved: Vec<usize> = (0..6).map(|j| two[j % 2][j / 2]).collect();
        assert_eq!(interleaved, one);
    }

    #[test]
    fn skip_resumes_mid_epoch_and_errors_surface() {
        let cfg = LoaderConfig { batch_size: 4, workers: 2, prefetch: 1, shuffle: false, drop_last: false, ..Default::default() };
        let prep: Prepare<String> = Arc::new(|s: Scan, _: &mut Rng| Ok(s.id));
        let l = Loader::new(Arc::new(Fake(10)), cfg.clone(), 1, prep.clone());
        let rest: Vec<Vec<String>> = l.epoch(0, 2).map(|b| b.unwrap()).collect();
        assert_eq!(rest, vec![vec!["8".to_string(), "9".to_string()]]);
        let l = Loader::new(Arc::new(Fake(1000)), cfg, 1, prep).with_subset(vec![3, 999]);
        let r: Vec<Result<Vec<String>>> = l.epoch(0, 0).collect();
        assert!(r[0].as_ref().unwrap_err().to_string().contains("bad scan"));
        // Dropping an iterator early joins its workers without hanging.
        let cfg = LoaderConfig { batch_size: 1, workers: 2, prefetch: 1, shuffle: false, drop_last: false, ..Default::default() };
        let l = Loader::new(Arc::new(Fake(50)), cfg, 1, Arc::new(|s: Scan, _: &mut Rng| Ok(s.id)));
        let mut it = l.epoch(0, 0);
        assert!(it.next().is_some());
        drop(it);
    }

    /// A scan whose loading panics (id 7) or errors (id 999) arrives at the consumer as an error naming
    /// it, batches after it still arrive, and the epoch ends. Before, the panicking worker died without
    /// posting and `next()` waited forever.
    #[test]
    fn worker_panics_and_errors_reach_the_consumer_naming_the_scan() {
        struct Panicky;
        impl ScanSource for Panicky {
            fn describe(&self) -> String {
                "panicky".into()
            }
            fn len(&self) -> usize {
                1000
            }
            fn id(&self, i: usize) -> String {
                format!("tok{i}")
            }
            fn load(&self, i: usize) -> Result<Scan> {
                match i {
                    7 => panic!("boom at {i}"),
                    999 => Err(Error::data("f.pcd.bin", "truncated")),
                    _ => Ok(Scan { id: i.to_string(), ..Default::default() }),
                }
            }
        }
        for workers in [1, 3] {
            let cfg = LoaderConfig { batch_size: 1, workers, prefetch: 2, shuffle: false, drop_last: false, ..Default::default() };
            let l = Loader::new(Arc::new(Panicky), cfg, 1, Arc::new(|s: Scan, _: &mut Rng| Ok(s.id))).with_subset(vec![1, 7, 2, 999, 3]);
            let (tx, rx) = std::sync::mpsc::channel();
            std::thread::spawn(move || {
                let r: Vec<std::result::Result<Vec<String>, String>> = l.epoch(0, 0).map(|b| b.map_err(|e| e.to_string())).collect();
                let _ = tx.send(r);
            });
            let r = rx.recv_timeout(std::time::Duration::from_secs(20)).expect("the loader hung");
            assert_eq!(r.len(), 5);
            assert_eq!(r[0], Ok(vec!["1".to_string()]));
            let e = r[1].as_ref().unwrap_err();
            assert!(e.contains("scan tok7") && e.contains("panicked") && e.contains("boom at 7"), "{e}");
            assert_eq!(r[2], Ok(vec!["2".to_string()]));
            let e = r[3].as_ref().unwrap_err();
            assert!(e.contains("scan tok999") && e.contains("f.pcd.bin: truncated"), "{e}");
            assert_eq!(r[4], Ok(vec!["3".to_string()]));
        }
    }

    /// `skip`: the bad scans (an error, a panic) leave their batches, are listed with their errors, and
    /// the good ones arrive in order.
    #[test]
    fn skip_policy_lists_bad_scans_and_keeps_the_rest() {
        let cfg = LoaderConfig { batch_size: 2, workers: 2, prefetch: 1, shuffle: false, drop_last: false, on_bad_scan: OnBadScan::Skip, ..Default::default() };
        let l = Loader::new(Arc::new(Fake(1000)), cfg, 1, Arc::new(|s: Scan, _: &mut Rng| Ok(s.id))).with_subset(vec![1, 999, 2, 3, 999]);
        let got: Vec<Vec<String>> = l.epoch(4, 0).map(|b| b.unwrap()).collect();
        assert_eq!(got, vec![vec!["1".to_string()], vec!["2".to_string(), "3".to_string()], vec![]]);
        let sk = l.take_skipped();
        assert_eq!(sk.len(), 2);
        assert!(sk.iter().all(|s| s.epoch == 4 && s.scan == "999" && s.error.contains("bad scan")), "{sk:?}");
        assert!(l.take_skipped().is_empty());
    }

    /// Scan `i` has `i` points and `i / 2` boxes.
    struct Sized;
    impl ScanSource for Sized {
        fn describe(&self) -> String {
            "sized".into()
        }
        fn len(&self) -> usize {
            40
        }
        fn id(&self, i: usize) -> String {
            format!("s{i}")
        }
        fn load(&self, i: usize) -> Result<Scan> {
            let car = Annotation {
                bbox: crate::geom::boxes::Box3d::new([0.0; 3], [4.0, 2.0, 1.5], 0.0),
                label: None,
                category: "vehicle.car".into(),
                instance: String::new(),
                num_lidar_pts: 1,
                attribute: String::new(),
                difficulty: 0,
            };
            let boxes = vec![car; i / 2];
            Ok(Scan { id: format!("s{i}"), points: vec![[0.0; 5]; i], boxes, ..Default::default() })
        }
    }

    /// The memory bounds: a scan at the bound passes; one point or one box more is a "too large" bad
    /// scan naming the scan, the count and the key that raises it (refused before `prepare` runs).
    #[test]
    fn scans_beyond_the_size_bounds_are_refused_naming_the_key() {
        let cfg = LoaderConfig { batch_size: 1, workers: 1, shuffle: false, max_points: 20, max_boxes: 8, ..Default::default() };
        let l = Loader::new(Arc::new(Sized), cfg, 1, Arc::new(|s: Scan, _: &mut Rng| Ok(s.points.len()))).with_subset(vec![16, 17, 18, 20, 21]);
        let r: Vec<std::result::Result<Vec<usize>, String>> = l.epoch(0, 0).map(|b| b.map_err(|e| e.to_string())).collect();
        assert_eq!(r[0], Ok(vec![16]));
        // 17 points are within 20, but 8 boxes is the bound: 17 / 2 = 8 passes, 18 / 2 = 9 does not.
        assert_eq!(r[1], Ok(vec![17]));
        let e = r[2].as_ref().unwrap_err();
        assert!(e.contains("scan s18") && e.contains("too large: 9 annotated boxes, more than loader.max_boxes = 8"), "{e}");
        assert!(r[3].as_ref().unwrap_err().contains("more than loader.max_boxes = 8"), "{:?}", r[3]);
        let cfg = LoaderConfig { batch_size: 1, workers: 1, shuffle: false, max_points: 20, max_boxes: 100, ..Default::default() };
        let l = Loader::new(Arc::new(Sized), cfg, 1, Arc::new(|s: Scan, _: &mut Rng| Ok(s.points.len()))).with_subset(vec![20, 21]);
        let r: Vec<std::result::Result<Vec<usize>, String>> = l.epoch(0, 0).map(|b| b.map_err(|e| e.to_string())).collect();
        assert_eq!(r[0], Ok(vec![20]));
        let e = r[1].as_ref().unwrap_err();
        assert!(e.contains("too large: 21 points, more than loader.max_points = 20") && e.contains("--set loader.max_points=N"), "{e}");
    }

    #[test]
    fn prepare_view_rejects_an_infinite_point_naming_the_scan() {
        let scan = Scan { id: "s1".into(), points: vec![[0.0, 0.0, 0.0, 0.0, 0.0], [f32::INFINITY, 0.0, 0.0, 0.0, 0.0]], ..Default::default() };
        let e = prepare_view(scan, &[], 0.05, &mut Rng::new(1)).unwrap_err().to_string();
        assert!(e.contains("s1") && e.contains("point 1"), "{e}");
    }
}
