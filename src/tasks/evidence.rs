//! `ghostpoint report --evidence DIR`: the evidence protocol's report (issue 13, docs/EVIDENCE.md).
//!
//! `DIR` is what `scripts/evidence` fills: `pretrain-<method>-s<seed>/`, `probe-<encoder>-s<seed>/`
//! and `extent-<encoder>-s<seed>/` runs, `step.jsonl` and `invocations.jsonl`. The report gives:
//! 1. per encoder, mean ± sd over seeds of the detection probe (mAP, NDS, car AP at 2 m, mAP of the
//!    0–40 % visibility bucket), the extent probe (AP with and without returns, and car's without:
//!    the class mean is dominated by rare classes) and the pretraining
//!    diagnostics (mean over the last tenth of the steps);
//! 2. per contrast (GhostPoint − PointINS, PointINS − DOS, DOS − random, GhostPoint − DOS), over the
//!    seeds both have: the mean and sd of the per-seed differences, and the 95 % paired bootstrap
//!    interval over validation samples of the seed-mean difference (1,000 resamples, seeded; the same
//!    resample for every run); a gap counts only where the seed sd is small against it and the
//!    interval excludes zero;
//! 3. the pretraining diagnostics and their curves over training (`<out stem>_files/pretraining.png`);
//! 4. the commits, the machine, the commands and the step-time measurement.
use crate::det::extent::{CellSet, ExtentHistograms};
use crate::error::{Error, Result};
use crate::eval::bootstrap::{interval95, resample_weights};
use crate::eval::nuscenes::bootstrap::SampleMatches;
use crate::eval::nuscenes::{load_results, DetectionConfig, GroundTruth};
use crate::records::pretrain::PretrainRow;
use crate::util::files;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// Encoders in table order: the frozen random one, the three methods, and GhostPoint's controls
/// `nohalluc` (predictor loss on Q_mask only), `knn` (no predictor) and `xview` (GhostPoint with
/// DOS / PointINS' cross-view terms); the controls' rows appear only when they have runs.
pub const ENCODERS: [&str; 7] = ["random", "dos", "pointins", "ghostpoint", "nohalluc", "knn", "xview"];
const CONTROLS: [&str; 3] = ["nohalluc", "knn", "xview"];
/// (A, B): rows of the contrast table, A − B (those with a control only when it has runs).
pub const CONTRASTS: [(&str, &str); 8] = [
    ("ghostpoint", "pointins"),
    ("pointins", "dos"),
    ("dos", "random"),
    ("ghostpoint", "dos"),
    ("ghostpoint", "nohalluc"),
    ("ghostpoint", "knn"),
    ("xview", "ghostpoint"),
    ("xview", "pointins"),
];
/// Bootstrap resamples and their seed.
const RESAMPLES: usize = 1000;
const BOOT_SEED: u64 = 13;

/// A metric of the report: name, and whether it is resampled per validation sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Metric {
    Map,
    Nds,
    CarAp2m,
    MapVis1,
    ExtentWith,
    ExtentWithout,
    ExtentCarWithout,
    /// Fine-tuned on 1 % / 10 % of the training labels (the label-efficiency stage).
    MapLabels1,
    NdsLabels1,
    MapLabels10,
    NdsLabels10,
}

/// The label fractions (in %) of the label-efficiency stage (`scripts/evidence`'s `labels`): its
/// runs are `labels<pct>-<encoder>-s<seed>`, and their metrics.
const LABEL_PCTS: [(u32, Metric, Metric); 2] = [(1, Metric::MapLabels1, Metric::NdsLabels1), (10, Metric::MapLabels10, Metric::NdsLabels10)];

impl Metric {
    pub const ALL: [Metric; 7] = [
        Metric::Map,
        Metric::Nds,
        Metric::CarAp2m,
        Metric::MapVis1,
        Metric::ExtentWith,
        Metric::ExtentWithout,
        Metric::ExtentCarWithout,
    ];
    /// The label-efficiency table's columns.
    pub const LABELS: [Metric; 4] = [Metric::MapLabels1, Metric::NdsLabels1, Metric::MapLabels10, Metric::NdsLabels10];
    pub fn title(self) -> &'static str {
        match self {
            Metric::Map => "mAP",
            Metric::Nds => "NDS",
            Metric::CarAp2m => "car AP@2m",
            Metric::MapVis1 => "mAP vis 0–40 %",
            Metric::ExtentWith => "extent AP, returns",
            Metric::ExtentWithout => "extent AP, no returns",
            Metric::ExtentCarWithout => "car extent AP, no returns",
            Metric::MapLabels1 => "mAP, 1 % labels",
            Metric::NdsLabels1 => "NDS, 1 % labels",
            Metric::MapLabels10 => "mAP, 10 % labels",
            Metric::NdsLabels10 => "NDS, 10 % labels",
        }
    }
}

/// One encoder × seed: its metrics and, for the resampled ones, the per-resample values.
#[derive(Debug, Default)]
struct Cell {
    value: BTreeMap<Metric, f64>,
    resampled: BTreeMap<Metric, Vec<f64>>,
}

/// The pretraining diagnostics of one run (means over the last tenth of its steps).
#[derive(Debug, Default, Clone)]
struct Diagnostics {
    steps: u64,
    step_s: Option<f64>,
    unobs_in_box: Option<f64>,
    instance_purity: Option<f64>,
    visible_centroid_err: Option<f64>,
    halluc_centroid_err: Option<f64>,
}

fn diagnostics(rows: &[PretrainRow]) -> Option<Diagnostics> {
    if rows.is_empty() {
        return None;
    }
    let tail = &rows[rows.len() - (rows.len() / 10).max(1).min(rows.len())..];
    let mean = |f: &dyn Fn(&PretrainRow) -> Option<f64>| -> Option<f64> {
        let v: Vec<f64> = tail.iter().filter_map(f).filter(|x| x.is_finite()).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    Some(Diagnostics {
        steps: rows.iter().map(|r| r.step).max().unwrap_or(0),
        step_s: mean(&|r| Some(r.timings.total_ms() / 1e3).filter(|v| *v > 0.0)),
        unobs_in_box: mean(&|r| r.quality.unobs_in_box),
        instance_purity: mean(&|r| r.quality.instance_purity),
        visible_centroid_err: mean(&|r| r.quality.visible_centroid_err),
        halluc_centroid_err: mean(&|r| r.quality.halluc_centroid_err),
    })
}

/// Trailing mean over `window` rows of `f` (rows without a value are skipped), as (step, value).
fn smoothed(rows: &[PretrainRow], window: usize, f: &dyn Fn(&PretrainRow) -> Option<f64>) -> Vec<(f64, f64)> {
    let v: Vec<(f64, f64)> = rows.iter().filter_map(|r| f(r).filter(|x| x.is_finite()).map(|x| (r.step as f64, x))).collect();
    (0..v.len())
        .step_by((window / 5).max(1))
        .map(|i| {
            let lo = i.saturating_sub(window - 1);
            (v[i].0, v[lo..=i].iter().map(|p| p.1).sum::<f64>() / (i - lo + 1) as f64)
        })
        .collect()
}

/// The pretraining curves of every run: loss, the share of Q_unobs in GT boxes, instance purity and
/// the completed-instance centroid error, one line a run (50-step trailing means).
fn curves(runs: &BTreeMap<(String, u64), Vec<PretrainRow>>, out: &Path) -> Result<bool> {
    use crate::viz::canvas::Line;
    use crate::viz::plot::{grid, Plot};
    let metrics: [(&str, &str, &dyn Fn(&PretrainRow) -> Option<f64>); 4] = [
        ("pretraining loss", "loss.total", &|r| Some(r.losses.total)),
        ("Q_unobs inside GT boxes", "share", &|r| r.quality.unobs_in_box),
        ("pseudo-instance purity vs GT instances", "purity", &|r| r.quality.instance_purity),
        ("centroid error of completed instances", "m", &|r| r.quality.halluc_centroid_err),
    ];
    let mut plots = Vec::new();
    for (title, y, f) in metrics {
        let mut p = Plot::new(title, "step", y);
        for ((e, s), rows) in runs {
            let pts = smoothed(rows, 50, f);
            if !pts.is_empty() {
                let style = if *s == 0 { Line::Solid } else { Line::Dashed };
                // One colour an encoder, solid for seed 0 and dashed for the others.
                let colour = crate::viz::color::categorical(ENCODERS.iter().position(|x| x == e).unwrap_or(ENCODERS.len()));
                p.add(format!("{e} s{s}"), pts, colour, style);
            }
        }
        if p.has_data() {
            plots.push(p);
        }
    }
    if plots.is_empty() {
        return Ok(false);
    }
    if let Some(d) = out.parent() {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    grid(&plots, 2, 640, 400)?.save_png(out)?;
    Ok(true)
}

/// `name-<encoder>-s<seed>` → (encoder, seed).
fn parse_run_name(name: &str, prefix: &str) -> Option<(String, u64)> {
    let rest = name.strip_prefix(prefix)?.strip_prefix('-')?;
    let (enc, seed) = rest.rsplit_once("-s")?;
    Some((enc.to_string(), seed.parse().ok()?))
}

/// The validation ground truth of a probe run (its config's `val`), shared by all runs.
fn ground_truth(run: &Path) -> Result<GroundTruth> {
    let cfg: crate::jobs::detect::DetectConfig = crate::config::load(Some(&run.join("config.yaml")), &[])?;
    let Some(crate::data::source::DataSource::Nuscenes(view)) = &cfg.val else {
        return Err(Error::data(run.join("config.yaml"), "the evidence report needs a nuScenes `val`"));
    };
    let src = crate::data::nuscenes::source::NuScenesSource::open(view.clone())?;
    Ok(crate::eval::nuscenes::ground_truth::nuscenes_ground_truth(&src.db, &view.split)?)
}

/// The matching tables of a finished probe run (all boxes; visibility 0–40 %): stored by `eval
/// nuscenes --matches` (the copy kept in the repository), else computed from its submission (plain
/// in a run of the protocol, gzipped in an older kept copy) and the val ground truth, read once.
fn probe_matches(run: &Path, kind: DetRun, gt: &mut Option<GroundTruth>) -> Result<DetMatches> {
    use crate::eval::nuscenes::bootstrap::{read_sets, visibility_set};
    // Only the probe's cells use the visibility-1 table.
    let with_vis1 = kind == DetRun::Probe;
    let stored = run.join("eval").join(crate::tasks::eval::SAMPLE_MATCHES);
    if stored.exists() {
        let mut sets = read_sets(&stored)?;
        let mut take = |k: &str| sets.remove(k).ok_or_else(|| Error::data(&stored, format!("no {k:?} table (written without --by visibility?)")));
        let all = take("all")?;
        let vis1 = if with_vis1 { Some(take(&visibility_set(1))?) } else { None };
        return Ok(DetMatches { all, vis1 });
    }
    let gt = match gt {
        Some(gt) => gt,
        None => gt.insert(ground_truth(run)?),
    };
    let plain = run.join("eval/results_nusc.json");
    let results = if plain.exists() { plain } else { run.join("eval/results_nusc.json.gz") };
    let cfg = DetectionConfig::default();
    let sub = load_results(results, gt.samples.keys(), cfg.max_boxes_per_sample)?;
    let all = SampleMatches::new(gt, &sub, &cfg, &|_| true)?;
    let vis1 = if with_vis1 { Some(SampleMatches::new(gt, &sub, &cfg, &|b| b.visibility == Some(1))?) } else { None };
    Ok(DetMatches { all, vis1 })
}

/// A detection run's per-sample match tables: over all boxes, and (probe runs) over visibility bucket 1.
struct DetMatches {
    all: SampleMatches,
    vis1: Option<SampleMatches>,
}

/// Which detection run a cell's metrics come from: the probe (mAP, NDS, car AP, bucket-1 mAP) or a
/// label-efficiency fine-tune (mAP and NDS under that fraction's metrics).
#[derive(Debug, Clone, Copy, PartialEq)]
enum DetRun {
    Probe,
    Labels { map: Metric, nds: Metric },
}

/// Detection metrics of a finished probe / fine-tune run, with the resampled mAP (and for the probe
/// the resampled bucket-1 mAP).
fn detection_cell(run: &Path, kind: DetRun, matches: &DetMatches, weights: &[Vec<u32>], cell: &mut Cell) -> Result<()> {
    let sum = crate::eval::nuscenes::metrics::SummaryHeadline::read(&run.join("eval/metrics_summary.json"))?;
    let resampled: Vec<(Metric, &SampleMatches)> = match kind {
        DetRun::Probe => {
            cell.value.insert(Metric::Nds, sum.nd_score);
            if let Some(v) = sum.label_ap(crate::data::classes::DetClass::Car, 2.0) {
                cell.value.insert(Metric::CarAp2m, v);
            }
            let vis1 = matches.vis1.as_ref().ok_or_else(|| Error::runtime("a probe run's matches without the visibility-1 table"))?;
            vec![(Metric::Map, &matches.all), (Metric::MapVis1, vis1)]
        }
        DetRun::Labels { map, nds } => {
            cell.value.insert(nds, sum.nd_score);
            vec![(map, &matches.all)]
        }
    };
    for (m, sm) in resampled {
        cell.value.insert(m, sm.mean_ap(None));
        cell.resampled.insert(m, weights.par_iter().map(|w| sm.mean_ap(Some(w))).collect());
    }
    Ok(())
}

/// Extent metrics of a finished extent run, resampled on the same weights (by sample token).
fn extent_cell(run: &Path, tokens: &[String], weights: &[Vec<f64>], cell: &mut Cell) -> Result<()> {
    let h = ExtentHistograms::read(&run.join("eval"))?;
    let index: BTreeMap<&str, usize> = tokens.iter().enumerate().map(|(i, t)| (t.as_str(), i)).collect();
    let order: Vec<usize> = h
        .samples
        .iter()
        .map(|s| {
            index
                .get(s.as_str())
                .copied()
                .ok_or_else(|| Error::data(run, format!("extent sample {s} is not a validation sample")))
        })
        .collect::<Result<_>>()?;
    let mapped: Vec<Vec<f64>> = weights.iter().map(|w| order.iter().map(|&i| w[i]).collect()).collect();
    let car = h.classes.iter().position(|c| c == "car");
    let wanted = [
        (Metric::ExtentWith, None, CellSet::WithReturns),
        (Metric::ExtentWithout, None, CellSet::WithoutReturns),
        (Metric::ExtentCarWithout, Some(car), CellSet::WithoutReturns),
    ];
    for (m, class, set) in wanted {
        let class = match class {
            Some(None) => continue, // no car class in this probe
            Some(Some(k)) => Some(k),
            None => None,
        };
        if let Some(v) = h.ap(class, set, None) {
            cell.value.insert(m, v);
            cell.resampled.insert(m, h.ap_resampled(class, set, &mapped)?.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect());
        }
    }
    Ok(())
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    crate::tasks::report::mean_sd(v)
}

/// Render the report of the evidence directory `dir`; pictures go to `files_dir` (linked as
/// `files_rel/…`).
pub fn render(dir: &Path, files_dir: &Path, files_rel: &str) -> Result<String> {
    let mut cells: BTreeMap<(String, u64), Cell> = BTreeMap::new();
    let mut diags: BTreeMap<(String, u64), Diagnostics> = BTreeMap::new();
    let mut rows_of: BTreeMap<(String, u64), Vec<PretrainRow>> = BTreeMap::new();
    let mut probe_runs = Vec::new();
    let mut extent_runs = Vec::new();
    let mut entries: Vec<PathBuf> =
        std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for p in &entries {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let label_run = LABEL_PCTS.iter().find_map(|&(pct, map, nds)| {
            parse_run_name(&name, &format!("labels{pct}")).map(|k| (k, DetRun::Labels { map, nds }))
        });
        if let Some((k, kind)) = parse_run_name(&name, "probe").map(|k| (k, DetRun::Probe)).or(label_run) {
            if p.join("eval/metrics_summary.json").exists() {
                probe_runs.push((k, p.clone(), kind));
            }
        } else if let Some(k) = parse_run_name(&name, "extent") {
            if p.join("eval/extent_metrics.json").exists() {
                extent_runs.push((k, p.clone()));
            }
        } else if let Some(k) = parse_run_name(&name, "pretrain") {
            // Plain in a run of the protocol, gzipped in the copy kept in the repository.
            let m = ["metrics.jsonl", "metrics.jsonl.gz"].map(|f| p.join(f)).into_iter().find(|m| m.exists());
            if let Some(m) = m {
                let rows = crate::records::pretrain::read_rows(&m)?;
                if let Some(d) = diagnostics(&rows) {
                    diags.insert(k.clone(), d);
                }
                rows_of.insert(k, rows);
            }
        }
    }
    let mut gt = None;
    let matches: Vec<DetMatches> = probe_runs.iter().map(|(_, p, kind)| probe_matches(p, *kind, &mut gt)).collect::<Result<_>>()?;
    let tokens: Vec<String> = match (matches.first(), extent_runs.first()) {
        (Some(m), _) => m.all.samples.clone(),
        (None, Some((_, p))) => {
            let mut t = ExtentHistograms::read(&p.join("eval"))?.samples;
            t.sort();
            t
        }
        (None, None) => Vec::new(),
    };
    let wf = resample_weights(tokens.len(), RESAMPLES, BOOT_SEED);
    let wu: Vec<Vec<u32>> = wf.iter().map(|w| w.iter().map(|&x| x as u32).collect()).collect();
    for ((k, p, kind), m) in probe_runs.iter().zip(&matches) {
        if m.all.samples != tokens {
            return Err(Error::data(p, "its validation samples are not those of the other probe runs"));
        }
        detection_cell(p, *kind, m, &wu, cells.entry(k.clone()).or_default())?;
    }
    for (k, p) in &extent_runs {
        extent_cell(p, &tokens, &wf, cells.entry(k.clone()).or_default())?;
    }
    let mut md = String::new();
    header(&mut md, dir, tokens.len())?;
    encoder_table(&mut md, "## Per encoder (mean ± sd over seeds, in %)", &cells, &Metric::ALL);
    contrast_table(&mut md, "## Paired contrasts (A − B, in points of %)", &cells, &Metric::ALL);
    if cells.values().any(|c| Metric::LABELS.iter().any(|m| c.value.contains_key(m))) {
        let note = "Fine-tuned end to end (`finetune --label-fraction`) on 1 % and 10 % of the training keyframes; `random` is the supervised CenterPoint from scratch (no encoder weights).";
        encoder_table(&mut md, &format!("## Label efficiency (mean ± sd over seeds, in %)\n\n{note}"), &cells, &Metric::LABELS);
        contrast_table(&mut md, "## Label efficiency: paired contrasts (A − B, in points of %)", &cells, &Metric::LABELS);
    }
    segmentation_table(&mut md, dir)?;
    robustness_table(&mut md, dir)?;
    diagnostics_table(&mut md, &diags);
    if curves(&rows_of, &files_dir.join("pretraining.png"))? {
        let _ = writeln!(md, "![pretraining curves]({files_rel}/pretraining.png)\n");
    }
    Ok(md)
}

fn header(md: &mut String, dir: &Path, n_val: usize) -> Result<()> {
    let _ = writeln!(md, "# Evidence protocol: {}\n", dir.display());
    let _ = writeln!(
        md,
        "Written by `ghostpoint report --evidence {}` on {} (docs/EVIDENCE.md describes the protocol).\n",
        dir.display(),
        crate::util::clock::utc_iso()
    );
    let inv = dir.join("invocations.jsonl");
    if inv.exists() {
        let rows: Vec<serde_json::Value> = crate::records::read_jsonl(&inv, "an invocation row")?;
        let _ = writeln!(md, "Invocations of `scripts/evidence` (date, commit, machine, command):\n");
        for r in &rows {
            let s = |k: &str| r[k].as_str().unwrap_or("?").to_string();
            let _ = writeln!(md, "- {} · `{}` · {} · `{}`", s("date"), s("commit"), s("machine"), s("command"));
        }
        md.push('\n');
    }
    let step = dir.join("step.jsonl");
    if step.exists() {
        let rows: Vec<serde_json::Value> = crate::records::read_jsonl(&step, "a step-time row")?;
        if let Some(r) = rows.last() {
            let _ = write!(
                md,
                "Pretraining step (`bench pretrain` on configs/evidence/pretrain.yaml, {}, `{}`): ",
                r["date"].as_str().unwrap_or("?"),
                r["commit"].as_str().unwrap_or("?")
            );
            for m in r["bench"]["methods"].as_array().into_iter().flatten() {
                let _ =
                    write!(md, "{} {:.2} s; ", m["method"].as_str().unwrap_or("?"), m["total_s"].as_f64().unwrap_or(f64::NAN));
            }
            md.push_str("\n\n");
        }
    }
    let _ = writeln!(
        md,
        "Validation samples: {n_val}. Bootstrap: {RESAMPLES} resamples of them (seed {BOOT_SEED}), the same for every run.\n"
    );
    Ok(())
}

fn fmt_cell(v: &[f64]) -> String {
    match v.len() {
        0 => "–".into(),
        1 => format!("{:.2} (n=1)", 100.0 * v[0]),
        n => {
            let (m, sd) = mean_sd(v);
            format!("{:.2} ± {:.2}{}", 100.0 * m, 100.0 * sd, if n == 3 { String::new() } else { format!(" (n={n})") })
        }
    }
}

fn encoder_table(md: &mut String, title: &str, cells: &BTreeMap<(String, u64), Cell>, metrics: &[Metric]) {
    let _ = writeln!(md, "{title}\n");
    let _ = writeln!(md, "| encoder | {} |", metrics.iter().map(|m| m.title()).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(metrics.len()));
    for e in ENCODERS {
        if CONTROLS.contains(&e) && !cells.keys().any(|(k, _)| k == e) {
            continue;
        }
        let row: Vec<String> = metrics
            .iter()
            .map(|m| {
                fmt_cell(
                    &cells.iter().filter(|((k, _), _)| k == e).filter_map(|(_, c)| c.value.get(m).copied()).collect::<Vec<_>>(),
                )
            })
            .collect();
        let _ = writeln!(md, "| {e} | {} |", row.join(" | "));
    }
    md.push('\n');
}

/// One contrast on one metric: per-seed differences and the bootstrap interval of their mean.
fn contrast(cells: &BTreeMap<(String, u64), Cell>, a: &str, b: &str, m: Metric) -> Option<(Vec<f64>, Option<(f64, f64)>)> {
    let seeds: Vec<u64> = cells
        .keys()
        .filter(|(k, _)| k == a)
        .map(|(_, s)| *s)
        .filter(|s| cells.get(&(b.to_string(), *s)).is_some_and(|c| c.value.contains_key(&m)))
        .filter(|s| cells[&(a.to_string(), *s)].value.contains_key(&m))
        .collect();
    if seeds.is_empty() {
        return None;
    }
    let get = |k: &str, s: u64| &cells[&(k.to_string(), s)];
    let diffs: Vec<f64> = seeds.iter().map(|&s| get(a, s).value[&m] - get(b, s).value[&m]).collect();
    let boot = seeds.iter().all(|&s| get(a, s).resampled.contains_key(&m) && get(b, s).resampled.contains_key(&m)).then(|| {
        let r = get(a, seeds[0]).resampled[&m].len();
        let d: Vec<f64> = (0..r)
            .map(|i| {
                seeds.iter().map(|&s| get(a, s).resampled[&m][i] - get(b, s).resampled[&m][i]).sum::<f64>() / seeds.len() as f64
            })
            .collect();
        interval95(&d)
    });
    Some((diffs, boot))
}

fn contrast_table(md: &mut String, title: &str, cells: &BTreeMap<(String, u64), Cell>, metrics: &[Metric]) {
    let _ = writeln!(md, "{title}\n");
    let _ = writeln!(md, "Each cell: mean of the per-seed differences ± their sd (n seeds; no sd with one seed) · 95 % bootstrap interval over validation samples of the seed-mean difference. **Bold**: the interval excludes 0 and |mean| > 2 sd of the seeds.\n");
    let _ = writeln!(md, "| A − B | {} |", metrics.iter().map(|m| m.title()).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(metrics.len()));
    for (a, b) in CONTRASTS {
        let missing = |e: &str| CONTROLS.contains(&e) && !cells.keys().any(|(k, _)| k == e);
        if missing(a) || missing(b) {
            continue;
        }
        let row: Vec<String> = metrics
            .iter()
            .map(|&m| match contrast(cells, a, b, m) {
                None => "–".into(),
                Some((d, boot)) => {
                    let (mean, sd) = mean_sd(&d);
                    let ci = boot.map_or(String::new(), |(lo, hi)| format!(" · [{:+.2}, {:+.2}]", 100.0 * lo, 100.0 * hi));
                    let sig = boot.is_some_and(|(lo, hi)| lo > 0.0 || hi < 0.0) && (d.len() > 1 && mean.abs() > 2.0 * sd);
                    // One seed has no sd: only the difference and its sample interval.
                    let spread = if d.len() > 1 { format!(" ± {:.2}", 100.0 * sd) } else { String::new() };
                    let s = format!("{:+.2}{spread} (n={}){ci}", 100.0 * mean, d.len());
                    if sig {
                        format!("**{s}**")
                    } else {
                        s
                    }
                }
            })
            .collect();
        let _ = writeln!(md, "| {a} − {b} | {} |", row.join(" | "));
    }
    md.push('\n');
}

/// NDS of `run/.../metrics_summary.json`, when it exists.
fn nds_at(path: &Path) -> Result<Option<f64>> {
    if !path.exists() {
        return Ok(None);
    }
    Ok(Some(crate::eval::nuscenes::metrics::SummaryHeadline::read(path)?.nd_score))
}

/// The segmentation linear probes (`seg-<encoder>-s<seed>`, `probe --task panoptic`): the paper's
/// Tab. "Linear probing … Segmentation" layout, mIoU of `eval lidarseg` and PQ / SQ / RQ / PQ† of
/// `eval panoptic`, mean ± sd over the seeds present (no paired interval: the devkit's metrics are
/// not sums over samples).
fn segmentation_table(md: &mut String, dir: &Path) -> Result<()> {
    let mut rows: BTreeMap<String, Vec<[f64; 5]>> = BTreeMap::new();
    let mut entries: Vec<PathBuf> =
        std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for p in entries {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let Some((enc, _)) = parse_run_name(&name, "seg") else { continue };
        let (ls, pan) = (p.join("eval/lidarseg_metrics.json"), p.join("eval/panoptic_metrics.json"));
        if !(ls.exists() && pan.exists()) {
            continue;
        }
        let ls: serde_json::Value = crate::util::files::read_json(&ls)?;
        let pan: serde_json::Value = crate::util::files::read_json(&pan)?;
        let all = &pan["segmentation"]["all"];
        let num = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
        rows.entry(enc).or_default().push([num(&ls["miou"]), num(&all["PQ"]), num(&all["SQ"]), num(&all["RQ"]), num(&all["PQ_dagger"])]);
    }
    if rows.is_empty() {
        return Ok(());
    }
    let _ = writeln!(md, "## Segmentation linear probe (in %, mean ± sd over seeds; `probe --task panoptic`)\n");
    let _ = writeln!(md, "mIoU from `eval lidarseg`, PQ / SQ / RQ / PQ† from `eval panoptic` (the devkit's definitions), on the whole val split.\n");
    let _ = writeln!(md, "| encoder | mIoU | PQ | SQ | RQ | PQ† |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for e in ENCODERS {
        let Some(v) = rows.get(e) else { continue };
        let cells: Vec<String> = (0..5).map(|i| fmt_cell(&v.iter().map(|r| r[i]).collect::<Vec<_>>())).collect();
        let _ = writeln!(md, "| {e} | {} |", cells.join(" | "));
    }
    md.push('\n');
    Ok(())
}

/// The robustness grid: per encoder (and the supervised-from-scratch baseline) NDS clean and under
/// each corruption found in `dir/robust/<encoder>-s<seed>/<name>-<severity>/`, and Robo3D's CE / RR:
/// CE = (1 − NDS) / (1 − NDS of the baseline under the same corruption), RR = NDS / clean NDS;
/// mCE, mRR = their means over the corruptions (one severity each here; Robo3D sums three).
fn robustness_table(md: &mut String, dir: &Path) -> Result<()> {
    let root = dir.join("robust");
    if !root.exists() {
        return Ok(());
    }
    let mut names: std::collections::BTreeSet<String> = Default::default();
    // (encoder, seed) → (clean NDS, corruption → NDS)
    let mut grid: BTreeMap<(String, u64), (Option<f64>, BTreeMap<String, f64>)> = BTreeMap::new();
    let mut runs: Vec<PathBuf> =
        std::fs::read_dir(&root).map_err(|e| Error::io(&root, e))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    runs.sort();
    for r in runs {
        let name = r.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let Some((enc, seed)) = parse_run_name(&format!("x-{name}"), "x") else { continue };
        let clean_dir = if enc == "scratch" { format!("finetune-scratch-s{seed}") } else { format!("probe-{enc}-s{seed}") };
        let clean = nds_at(&dir.join(clean_dir).join("eval/metrics_summary.json"))?;
        let mut by = BTreeMap::new();
        let mut cs: Vec<PathBuf> =
            std::fs::read_dir(&r).map_err(|e| Error::io(&r, e))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
        cs.sort();
        for c in cs {
            if let Some(v) = nds_at(&c.join("metrics_summary.json"))? {
                let n = c.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                names.insert(n.clone());
                by.insert(n, v);
            }
        }
        grid.insert((enc, seed), (clean, by));
    }
    if names.is_empty() {
        return Ok(());
    }
    let _ = writeln!(md, "## Robustness (NDS in %, Robo3D's corruptions; docs/ROBUSTNESS.md)\n");
    let _ = writeln!(md, "Baseline for CE: CenterPoint fine-tuned from scratch (`finetune-scratch`), same seed and corruption. Means over the seeds present; one severity per corruption.\n");
    let names: Vec<String> = names.into_iter().collect();
    let _ = writeln!(md, "| encoder | clean | {} | mCE | mRR |", names.join(" | "));
    let _ = writeln!(md, "|---|---|{}---|---|", "---|".repeat(names.len()));
    for e in std::iter::once("scratch").chain(ENCODERS) {
        let seeds: Vec<&(Option<f64>, BTreeMap<String, f64>)> =
            grid.iter().filter(|((k, _), _)| k == e).map(|(_, v)| v).collect();
        if seeds.is_empty() {
            continue;
        }
        let avg = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let clean = avg(seeds.iter().filter_map(|s| s.0).collect());
        let per: Vec<Option<f64>> =
            names.iter().map(|n| avg(seeds.iter().filter_map(|s| s.1.get(n).copied()).collect())).collect();
        // CE and RR per seed and corruption, then averaged.
        let (mut ce, mut rr) = (Vec::new(), Vec::new());
        for ((_, seed), (cl, by)) in grid.iter().filter(|((k, _), _)| k == e) {
            let base = grid.get(&("scratch".to_string(), *seed));
            for (n, v) in by {
                if let Some(b) = base.and_then(|b| b.1.get(n)) {
                    ce.push((1.0 - v) / (1.0 - b));
                }
                if let Some(c) = cl {
                    rr.push(v / c);
                }
            }
        }
        let f = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{:.2}", 100.0 * x));
        let cells: Vec<String> = per.into_iter().map(f).collect();
        let _ = writeln!(md, "| {e} | {} | {} | {} | {} |", f(clean), cells.join(" | "), f(avg(ce)), f(avg(rr)));
    }
    md.push('\n');
    Ok(())
}

fn diagnostics_table(md: &mut String, diags: &BTreeMap<(String, u64), Diagnostics>) {
    let _ = writeln!(md, "## Pretraining diagnostics (mean over the last tenth of the steps)\n");
    let _ = writeln!(md, "| run | steps | s/step | Q_unobs in GT boxes | instance purity | centroid err visible (m) | centroid err completed (m) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    let f = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{x:.3}"));
    for ((e, s), d) in diags {
        let _ = writeln!(
            md,
            "| {e} s{s} | {} | {} | {} | {} | {} | {} |",
            d.steps,
            f(d.step_s),
            f(d.unobs_in_box),
            f(d.instance_purity),
            f(d.visible_centroid_err),
            f(d.halluc_centroid_err)
        );
    }
    md.push('\n');
}

/// Write the report of `dir` to `out`.
pub fn run(dir: &Path, out: &Path) -> Result<PathBuf> {
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "evidence".into());
    let files_rel = format!("{stem}_files");
    let files_dir = out.parent().unwrap_or(Path::new(".")).join(&files_rel);
    let md = render(dir, &files_dir, &files_rel)?;
    files::write_atomic(out, md.as_bytes())?;
    Ok(out.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seg runs are gathered per encoder: mean ± sd of each metric over the seeds found.
    #[test]
    fn segmentation_table_gathers_seg_runs() {
        let dir = std::env::temp_dir().join(format!("gp-evidence-seg-{}", std::process::id()));
        let write = |run: &str, miou: f64, pq: f64| {
            let e = dir.join(run).join("eval");
            std::fs::create_dir_all(&e).unwrap();
            std::fs::write(e.join("lidarseg_metrics.json"), format!(r#"{{"miou": {miou}}}"#)).unwrap();
            let all = format!(r#"{{"PQ": {pq}, "SQ": 0.8, "RQ": 0.5, "PQ_dagger": 0.4}}"#);
            std::fs::write(e.join("panoptic_metrics.json"), format!(r#"{{"segmentation": {{"all": {all}}}}}"#)).unwrap();
        };
        write("seg-dos-s0", 0.5, 0.3);
        write("seg-dos-s1", 0.7, 0.5);
        write("seg-random-s0", 0.1, 0.05);
        std::fs::create_dir_all(dir.join("seg-ghostpoint-s0/eval")).unwrap(); // unfinished: no row
        let mut md = String::new();
        segmentation_table(&mut md, &dir).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        // dos: mIoU (0.5, 0.7) → 60.00 ± 14.14 (sample sd), PQ (0.3, 0.5) → 40.00 ± 14.14.
        assert!(md.contains("| dos | 60.00 ± 14.14 (n=2) | 40.00 ± 14.14 (n=2) | 80.00 ± 0.00 (n=2) |"), "{md}");
        assert!(md.contains("| random | 10.00 (n=1) | 5.00 (n=1) |"), "{md}");
        assert!(!md.contains("| ghostpoint |"));
        let (random, dos) = (md.find("| random |").unwrap(), md.find("| dos |").unwrap());
        assert!(random < dos, "rows in ENCODERS order");
    }

    #[test]
    fn run_names_give_encoder_and_seed() {
        assert_eq!(parse_run_name("probe-ghostpoint-s2", "probe"), Some(("ghostpoint".into(), 2)));
        assert_eq!(parse_run_name("extent-random-s0", "extent"), Some(("random".into(), 0)));
        assert_eq!(parse_run_name("probe-x", "probe"), None);
        assert_eq!(parse_run_name("extent-dos-s0", "probe"), None);
    }

    #[test]
    fn contrasts_pair_seeds_and_take_the_interval_of_the_seed_mean() {
        let mut cells: BTreeMap<(String, u64), Cell> = BTreeMap::new();
        // A beats B by 0.1 on seed 0 and 0.2 on seed 1; each resample shifts both runs alike except
        // resample i adds i·0.01 to A's seed 0 only.
        for (k, s, v) in [("a", 0, 0.5), ("a", 1, 0.6), ("b", 0, 0.4), ("b", 1, 0.4), ("b", 2, 0.9)] {
            let c = cells.entry((k.to_string(), s)).or_default();
            c.value.insert(Metric::Map, v);
            let bump = |i: usize| if k == "a" && s == 0 { i as f64 * 0.01 } else { 0.0 };
            c.resampled.insert(Metric::Map, (0..101).map(|i| v + bump(i)).collect());
        }
        let (d, boot) = contrast(&cells, "a", "b", Metric::Map).unwrap();
        assert_eq!(d.len(), 2, "seed 2 has only b");
        assert!((d[0] - 0.1).abs() < 1e-12 && (d[1] - 0.2).abs() < 1e-12);
        // Seed-mean differences over resamples: 0.15 + i·0.005, i = 0…100 → 2.5 % / 97.5 % at
        // i = 2.5 / 97.5 → 0.1625 / 0.6375.
        let (lo, hi) = boot.unwrap();
        assert!((lo - 0.1625).abs() < 1e-12 && (hi - 0.6375).abs() < 1e-12, "{lo} {hi}");
        assert!(contrast(&cells, "a", "b", Metric::Nds).is_none());
    }
}
