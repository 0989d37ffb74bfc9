//! `ghostpoint bench pretrain --config X.yaml`: training steps of DOS, PointINS and GhostPoint on the
//! same scans in one process, round-robin (step i of every method before step i+1 of any), so the
//! method ratios are measured under the same machine load. Reports the median step time per method,
//! the split (teacher / student / cluster / sample / predictor / other loss / backward / optimizer+EMA)
//! and the GhostPoint : PointINS : DOS ratios of wall and of process CPU time (the steadier one on a
//! shared machine). Warm-up stages are off (every branch on, end to end, from step 0); DOS and
//! PointINS include their cross-view terms, as published.
use crate::error::{Error, Result};
use crate::jobs::pretrain::PretrainConfig;
use crate::ssl::config::Method;
use crate::ssl::model::SslNet;
use crate::ssl::objective::{ssl_loss, ViewInput};
use crate::ssl::schedules::Branches;
use crate::ssl::views::{make_views, ViewSpec};
use crate::train::adamw::AdamW;
use crate::train::ema::{copy_into, ema_update};
use crate::train::kit::optimizer_step;
use crate::util::procstat::{cpu_secs, peak_rss_mib};
use crate::util::rng::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;
use tch::nn::VarStore;

/// Seconds of one step, by part (the keys of `bench pretrain --json`'s `methods`).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct StepSplit {
    #[serde(rename = "teacher_s")]
    pub teacher: f64,
    #[serde(rename = "student_s")]
    pub student: f64,
    #[serde(rename = "cluster_s")]
    pub cluster: f64,
    #[serde(rename = "sample_s")]
    pub sample: f64,
    #[serde(rename = "predictor_s")]
    pub predictor: f64,
    /// Hallucination-quality measurement (a diagnostic, on when the config measures it).
    #[serde(rename = "quality_s")]
    pub quality: f64,
    /// The rest of the loss (joins, Sinkhorn, heads, host transfers).
    #[serde(rename = "other_s")]
    pub other: f64,
    #[serde(rename = "backward_s")]
    pub backward: f64,
    /// Gradient clip, AdamW and EMA.
    #[serde(rename = "optim_s")]
    pub optim: f64,
    #[serde(rename = "total_s")]
    pub total: f64,
    /// Process CPU seconds of the step (user + system, all threads): steadier than wall time when
    /// other jobs share the machine.
    #[serde(rename = "cpu_s")]
    pub cpu: f64,
}

/// One method's median step and its Q sizes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodSplit {
    pub method: String,
    /// |Q_vis|, |Q_mask|, |Q_unobs| of the last step (0 for DOS and PointINS).
    pub q: [usize; 3],
    #[serde(flatten)]
    pub split: StepSplit,
}

/// What `bench pretrain` reports (`--json` prints it; `scripts/bench-memory` reads it).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchPretrainReport {
    pub source: String,
    pub scans: usize,
    pub views: usize,
    pub points: usize,
    pub threads: i32,
    pub device: String,
    pub steps: usize,
    pub warmup: usize,
    pub methods: Vec<MethodSplit>,
    /// Median step time ratios, "ghostpoint/pointins" and the like, of wall and of CPU time.
    pub ratios: BTreeMap<String, f64>,
    pub ratios_cpu: BTreeMap<String, f64>,
    /// The process's peak over every method run (one method per process gives each its own).
    pub peak_rss_mib: Option<f64>,
}

struct Runner {
    method: Method,
    cfg: PretrainConfig,
    vs_s: VarStore,
    vs_t: VarStore,
    student: SslNet,
    teacher: SslNet,
    opt: AdamW,
    splits: Vec<StepSplit>,
    q: (usize, usize, usize),
}

impl Runner {
    fn new(base: &PretrainConfig, method: Method, device: tch::Device) -> Result<Runner> {
        let mut cfg = base.clone();
        cfg.ssl.method = method;
        tch::manual_seed(cfg.seed as i64);
        let vs_s = VarStore::new(device);
        let student = SslNet::build(&vs_s.root(), &cfg.model, cfg.cnn.as_ref(), &cfg.ssl, cfg.ssl.drop_path_student)?;
        let mut vs_t = VarStore::new(device);
        let teacher = SslNet::build(&vs_t.root(), &cfg.model, cfg.cnn.as_ref(), &cfg.ssl, cfg.ssl.drop_path_teacher)?;
        copy_into(&vs_t, &vs_s);
        vs_t.freeze();
        let opt = AdamW::new(cfg.optim.adamw);
        Ok(Runner { method, cfg, vs_s, vs_t, student, teacher, opt, splits: Vec::new(), q: (0, 0, 0) })
    }

    fn step(&mut self, views: &[ViewInput], step: u64) -> Result<StepSplit> {
        let t_all = Instant::now();
        let c0 = cpu_secs();
        let mut rng = Rng::derived(self.cfg.seed, &[0x4245_4e43, step]);
        let (loss, st) = ssl_loss(&self.student, &self.teacher, &self.cfg.ssl, views, Branches::JOINT, &mut rng, false)?;
        let lv = loss.double_value(&[]);
        let t_loss = t_all.elapsed().as_secs_f64();
        if !lv.is_finite() {
            return Err(Error::runtime(format!("{:?}: loss is {lv} at bench step {step}", self.method)));
        }
        let t0 = Instant::now();
        loss.backward();
        let backward = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        optimizer_step(&self.vs_s, &mut self.opt, self.cfg.optim.lr, &[], self.cfg.optim.grad_clip);
        ema_update(&self.vs_t, &self.vs_s, self.cfg.ssl.ema_base);
        let optim = t0.elapsed().as_secs_f64();
        let (c, t) = (&st.counts, &st.timings);
        self.q = (c.q_vis, c.q_mask, c.q_unobs);
        let parts = (t.teacher_ms + t.student_ms + t.cluster_ms + t.sample_ms + t.predictor_ms + t.quality_ms) / 1e3;
        Ok(StepSplit {
            teacher: t.teacher_ms / 1e3,
            student: t.student_ms / 1e3,
            cluster: t.cluster_ms / 1e3,
            sample: t.sample_ms / 1e3,
            predictor: t.predictor_ms / 1e3,
            quality: t.quality_ms / 1e3,
            other: (t_loss - parts).max(0.0),
            backward,
            optim,
            total: t_all.elapsed().as_secs_f64(),
            cpu: cpu_secs() - c0,
        })
    }
}

/// The median of each part over the measured steps (the total is the median total, not the sum).
fn median_split(s: &[StepSplit]) -> StepSplit {
    let med = |f: &dyn Fn(&StepSplit) -> f64| {
        let mut v: Vec<f64> = s.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            f64::NAN
        } else if v.len() % 2 == 1 {
            v[v.len() / 2]
        } else {
            0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
        }
    };
    StepSplit {
        teacher: med(&|x| x.teacher),
        student: med(&|x| x.student),
        cluster: med(&|x| x.cluster),
        sample: med(&|x| x.sample),
        predictor: med(&|x| x.predictor),
        quality: med(&|x| x.quality),
        other: med(&|x| x.other),
        backward: med(&|x| x.backward),
        optim: med(&|x| x.optim),
        total: med(&|x| x.total),
        cpu: med(&|x| x.cpu),
    }
}

/// Run `warmup + steps` steps of each method on the first `loader.batch_size` scans of the config's
/// source (the same two views of each scan every step) and return the report.
pub fn bench_pretrain(cfg: &PretrainConfig, methods: &[Method], steps: usize, warmup: usize) -> Result<BenchPretrainReport> {
    if cfg.threads > 0 {
        tch::set_num_threads(cfg.threads);
    }
    let device = crate::util::device::parse_device(&cfg.device)?;
    let source = cfg.data.open(cfg.loader.on_bad_scan)?;
    let n = cfg.loader.batch_size.min(source.len());
    if n == 0 {
        return Err(Error::data(source.describe(), "no scans to benchmark"));
    }
    let spec = ViewSpec::new(&cfg.model, &cfg.ssl, &cfg.augments, cfg.measure_hallucination)?;
    let mut views = Vec::new();
    for i in 0..n {
        let scan = source.load(i)?;
        views.extend(make_views(&scan, &spec, &mut Rng::derived(cfg.seed, &[0x5649_4557, i as u64]))?);
    }
    let points: usize = views.iter().map(|v| v.points.len()).sum();
    let mut runners = methods.iter().map(|&m| Runner::new(cfg, m, device)).collect::<Result<Vec<_>>>()?;
    for step in 0..(warmup + steps) as u64 {
        for r in runners.iter_mut() {
            let s = r.step(&views, step)?;
            tracing::info!("{:?} step {step}: {:.3} s", r.method, s.total);
            if step as usize >= warmup {
                r.splits.push(s);
            }
        }
    }
    let name = |m: Method| format!("{m:?}").to_lowercase();
    let med: Vec<(Method, StepSplit, (usize, usize, usize))> =
        runners.iter().map(|r| (r.method, median_split(&r.splits), r.q)).collect();
    let total_of = |m: Method| med.iter().find(|x| x.0 == m).map(|x| (x.1.total, x.1.cpu));
    let (mut ratios, mut ratios_cpu) = (BTreeMap::new(), BTreeMap::new());
    for (a, b) in [(Method::Ghostpoint, Method::Pointins), (Method::Ghostpoint, Method::Dos), (Method::Pointins, Method::Dos)] {
        if let (Some(x), Some(y)) = (total_of(a), total_of(b)) {
            ratios.insert(format!("{}/{}", name(a), name(b)), x.0 / y.0);
            ratios_cpu.insert(format!("{}/{}", name(a), name(b)), x.1 / y.1);
        }
    }
    Ok(BenchPretrainReport {
        source: source.describe(),
        scans: n,
        views: views.len(),
        points,
        threads: tch::get_num_threads(),
        device: cfg.device.clone(),
        steps,
        warmup,
        methods: med.iter().map(|(m, s, q)| MethodSplit { method: name(*m), q: [q.0, q.1, q.2], split: *s }).collect(),
        ratios,
        ratios_cpu,
        peak_rss_mib: peak_rss_mib(),
    })
}

/// The report as a table.
pub fn render(r: &BenchPretrainReport) -> String {
    let mut s = format!(
        "{}: {} scans ({} views, {} points), {} threads, {} measured steps after {} warm-up, median seconds\n",
        r.source, r.scans, r.views, r.points, r.threads, r.steps, r.warmup
    );
    s += "method      teacher student cluster  sample predict quality   other  backwd   optim |   total     cpu  Q vis/mask/unobs\n";
    for m in &r.methods {
        let x = &m.split;
        s += &format!(
            "{:<10} {:>8.3}{:>8.3}{:>8.3}{:>8.3}{:>8.3}{:>8.3}{:>8.3}{:>8.3}{:>8.3} |{:>8.3}{:>8.2}  {:?}\n",
            m.method,
            x.teacher,
            x.student,
            x.cluster,
            x.sample,
            x.predictor,
            x.quality,
            x.other,
            x.backward,
            x.optim,
            x.total,
            x.cpu,
            m.q
        );
    }
    for (k, v) in &r.ratios {
        let c = r.ratios_cpu.get(k).copied().unwrap_or(f64::NAN);
        s += &format!("{k}: {v:.3} wall, {c:.3} CPU\n");
    }
    if let Some(p) = r.peak_rss_mib {
        s += &format!("peak resident memory of the process: {p:.0} MiB\n");
    }
    s
}
