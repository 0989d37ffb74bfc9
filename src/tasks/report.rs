//! `ghostpoint report RUN_DIR... --out report.md`: finished runs gathered into Markdown tables laid out
//! like the paper's, with images linked.
//!
//! * **Main results** (Tab. 1): one row per pretraining method and protocol ("(prob.)" / "(ft.)", the
//!   supervised / scratch baseline first), nuScenes mAP and NDS, Waymo L2 mAP per class and overall;
//!   runs with label fraction 1 (or none) only.
//! * **Ablation** (Tab. 3 / 4): decoder-probing runs by the pretraining config of their parent run
//!   (`configs/pretrain/<name>.yaml` as recorded in its `run.json`), in the paper's row order.
//! * **Label efficiency** (Tab. 6): fine-tuning runs, one column pair (mAP, NDS) per label fraction.
//! * Every cell is the mean ± sample sd over the seeds of a group (method, protocol, label fraction,
//!   dataset), with the number of seeds when it is not 3; the best mean of a column is bold.
//! * Per-run tables list every pretraining and detection run with its numbers, its training curves
//!   (rendered into `<out stem>_files/`), its PR curves (from `eval/metrics_details.json`) and any PNG
//!   already under `<run>/viz/`.
//!
//! Missing files are tolerated: a run without metrics shows "–" and a note lists what was skipped.
use crate::data::classes::DetClass;
use crate::error::{Error, Result};
use crate::eval::nuscenes::metrics::SummaryHeadline;
use crate::eval::waymo::report::WaymoSummary;
use crate::records::detect::{DetectRow, ValRow};
use crate::records::pretrain::PretrainRow;
use crate::records::read_jsonl;
use crate::records::run::RunInfo;
use crate::viz::curves::render_curves;
use crate::viz::pr::render_pr;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// What the report knows about one run directory.
#[derive(Debug, Clone, Default)]
pub struct Run {
    pub dir: PathBuf,
    pub name: String,
    pub command: String,
    pub method: String,
    pub protocol: Option<String>,
    pub label_fraction: Option<f64>,
    pub dataset: String,
    pub seed: Option<u64>,
    /// Pretraining config name (file stem of `--config`, plus `--set` overrides) of this run or its parent.
    pub config: String,
    /// Metrics by name (mAP and NDS in 0–1; Waymo L2 mAP per class).
    pub metrics: BTreeMap<String, f64>,
    /// A pretraining run's training rows, summarised.
    pub pretrain: Option<PretrainSummary>,
    pub steps: u64,
    pub notes: Vec<String>,
}

/// The last pretraining row and run means of the hallucination diagnostics and the step time.
#[derive(Debug, Clone)]
pub struct PretrainSummary {
    pub last: PretrainRow,
    pub visible_centroid_err: Option<f64>,
    pub halluc_centroid_err: Option<f64>,
    pub unobs_in_box: Option<f64>,
    pub instance_purity: Option<f64>,
    /// Mean seconds a step (every timed part).
    pub step_s: Option<f64>,
}

impl PretrainSummary {
    pub fn of(rows: &[PretrainRow]) -> Option<PretrainSummary> {
        let mean = |f: &dyn Fn(&PretrainRow) -> Option<f64>| -> Option<f64> {
            let v: Vec<f64> = rows.iter().filter_map(f).filter(|x| x.is_finite()).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        Some(PretrainSummary {
            last: rows.last()?.clone(),
            visible_centroid_err: mean(&|r| r.quality.visible_centroid_err),
            halluc_centroid_err: mean(&|r| r.quality.halluc_centroid_err),
            unobs_in_box: mean(&|r| r.quality.unobs_in_box),
            instance_purity: mean(&|r| r.quality.instance_purity),
            step_s: mean(&|r| Some(r.timings.total_ms() / 1e3).filter(|v| *v > 0.0)),
        })
    }
}

/// The paper's rows of the ablation tables, by pretraining config name.
const ABLATION_ROWS: [(&str, &str); 12] = [
    ("pointins", "Baseline (PointINS)"),
    ("ablation-knn-neighbourhood", "+ *Neighbourhood sampling"),
    ("ablation-predictor-no-warmup", "+ Predictor (no warmup)"),
    ("ablation-predictor-one-stage", "+ Predictor (one-stage warmup)"),
    ("ablation-predictor-two-stage", "+ Predictor (two-stage warmup)"),
    ("disentangle-no-hallucination", "+ No hallucination"),
    ("disentangle-zero-targets", "+ Zero targets"),
    ("disentangle-swap", "+ Swap masked → hallucinated"),
    ("ghostpoint", "GhostPoint"),
    ("tiny-ghostpoint", "GhostPoint (tiny)"),
    ("dos", "DOS"),
    ("scratch", "scratch"),
];

fn method_rank(m: &str) -> (usize, String) {
    let r = match m {
        "scratch" | "supervised" => 0,
        "random" => 1,
        "dos" => 2,
        "pointins" => 3,
        "ghostpoint" => 4,
        // The CNN table (paper Tab. "Architectural transferability"): supervised, pretrained, distilled.
        "scratch-cnn" => 5,
        "random-cnn" => 6,
        "ghostpoint-cnn" => 7,
        "distill-ghostpoint" => 8,
        _ => 9,
    };
    (r, m.to_string())
}

fn method_name(m: &str) -> String {
    match m {
        "scratch" | "supervised" => "PTv3 (sup.)".into(),
        "random" => "random init".into(),
        "dos" => "DOS".into(),
        "pointins" => "PointINS".into(),
        "ghostpoint" => "GhostPoint".into(),
        "scratch-cnn" => "CNN (sup.)".into(),
        "random-cnn" => "CNN random init".into(),
        "ghostpoint-cnn" => "CNN: Pretrain (GhostPoint on the CNN)".into(),
        "distill-ghostpoint" => "CNN: Distill (GhostPoint PTv3 → CNN)".into(),
        o => o.into(),
    }
}

/// Config name from a run.json: the `--config` file stem, plus `--set` overrides that are not
/// about data, devices or run length.
fn config_name(info: &RunInfo) -> Option<String> {
    let stem = info.config_stem()?;
    let mut extra = Vec::new();
    for w in info.argv.windows(2) {
        if w[0] == "--set" {
            let k = w[1].split('=').next().unwrap_or("");
            let boring = [
                "data.",
                "device",
                "threads",
                "loader.",
                "optim.max_steps",
                "optim.epochs",
                "dump_every",
                "checkpoint_every",
                "seed",
            ];
            if !boring.iter().any(|b| k.starts_with(b)) {
                extra.push(w[1].clone());
            }
        }
    }
    Some(if extra.is_empty() { stem } else { format!("{stem} [{}]", extra.join(", ")) })
}

/// The `seed` of a run's `config.yaml` (every job config has one).
fn config_seed(dir: &Path) -> Option<u64> {
    #[derive(serde::Deserialize)]
    struct Seeded {
        seed: Option<u64>,
    }
    let text = std::fs::read_to_string(dir.join("config.yaml")).ok()?;
    serde_yaml::from_str::<Seeded>(&text).ok()?.seed
}

/// Read one run directory (it must hold run.json).
pub fn read_run(dir: &Path) -> Result<Run> {
    let info_path = dir.join("run.json");
    let info: RunInfo = crate::util::files::read_json(&info_path)?;
    if info.command.is_empty() {
        return Err(Error::data(&info_path, "key `command`: expected a string"));
    }
    let mut run = Run {
        dir: dir.to_path_buf(),
        name: dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| dir.display().to_string()),
        method: info.method.clone().unwrap_or_else(|| "?".into()),
        protocol: info.protocol.clone(),
        label_fraction: info.label_fraction,
        dataset: info.dataset.clone().unwrap_or_default(),
        command: info.command.clone(),
        seed: config_seed(dir),
        ..Default::default()
    };
    // The pretraining config: this run's own for pretraining, the parent's for detection.
    run.config = if run.command == "pretrain" {
        config_name(&info).unwrap_or_else(|| run.method.clone())
    } else {
        let parent = info.parent_run.as_ref().map(PathBuf::from);
        // The recorded path, else (a kept record whose runs are gone) a sibling of this run's
        // directory with the parent's name, as `scripts/cnn-table` keeps them side by side.
        let pinfo = parent.as_ref().and_then(|p| {
            let p = if p.is_absolute() || p.exists() { p.clone() } else { dir.join(p) };
            let sibling = p.file_name().zip(dir.parent()).map(|(name, up)| up.join(name));
            std::iter::once(p).chain(sibling).find_map(|p| crate::util::files::read_json::<RunInfo>(p.join("run.json")).ok())
        });
        match (parent, pinfo) {
            (Some(_), Some(pi)) => config_name(&pi).unwrap_or_else(|| run.method.clone()),
            (Some(p), None) => {
                run.notes.push(format!("parent run {} unreadable", p.display()));
                run.method.clone()
            }
            (None, _) => run.method.clone(),
        }
    };
    // Training rows: a pretraining run's, else a detection run's.
    let mj = dir.join("metrics.jsonl");
    if !mj.exists() {
        run.notes.push("no metrics.jsonl".into());
    } else if run.command == "pretrain" {
        let rows = crate::records::pretrain::read_rows(&mj)?;
        run.steps = rows.iter().map(|r| r.step).max().unwrap_or(0);
        run.pretrain = PretrainSummary::of(&rows);
    } else {
        let rows: Vec<DetectRow> = read_jsonl(&mj, "a detection metrics row")?;
        run.steps = rows.iter().map(|r| r.step).max().unwrap_or(0);
    }
    // Detection metrics: the evaluator's summary, else the last validation row.
    let summary = dir.join("eval/metrics_summary.json");
    let val = dir.join("val.jsonl");
    if summary.exists() {
        let sum = SummaryHeadline::read(&summary)?;
        run.metrics.insert("mAP".into(), sum.mean_ap);
        run.metrics.insert("NDS".into(), sum.nd_score);
        if let Some(v) = sum.label_ap(DetClass::Car, 2.0) {
            run.metrics.insert("car_ap_2m".into(), v);
        }
    } else if val.exists() {
        if let Some(last) = read_jsonl::<ValRow>(&val, "a validation row")?.last() {
            for (k, v) in last.headline() {
                run.metrics.insert(k.into(), v);
            }
        }
    } else if run.command != "pretrain" {
        run.notes.push("no eval/metrics_summary.json or val.jsonl".into());
    }
    let waymo = dir.join("eval/waymo_metrics.json");
    if waymo.exists() {
        let w = WaymoSummary::read(&waymo)?;
        for (k, key) in [("waymo.vehicle", "VEHICLE"), ("waymo.pedestrian", "PEDESTRIAN"), ("waymo.cyclist", "CYCLIST")] {
            if let Some(b) = w.breakdowns.get(&format!("OBJECT_TYPE_TYPE_{key}_LEVEL_2")) {
                run.metrics.insert(k.into(), b.map);
            }
        }
        if let Some(p) = w.all_ns_l2 {
            run.metrics.insert("waymo.mAP".into(), p.map);
        }
    }
    Ok(run)
}

/// Run directories among `paths`: each path with run.json, else its sub-folders that have one.
pub fn collect(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.join("run.json").exists() {
            out.push(p.clone());
            continue;
        }
        let rd = std::fs::read_dir(p).map_err(|e| Error::io(p, e))?;
        let mut subs: Vec<PathBuf> = rd.flatten().map(|e| e.path()).filter(|s| s.join("run.json").exists()).collect();
        if subs.is_empty() {
            return Err(Error::data(p, "no run.json here or in its sub-folders"));
        }
        subs.sort();
        out.extend(subs);
    }
    Ok(out)
}

/// Mean and sample sd.
pub fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let sd = if v.len() > 1 { (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() } else { 0.0 };
    (m, sd)
}

/// A table cell: values in 0–1 shown ×100 with one decimal; "mean ± sd" for several seeds.
fn cell(v: &[f64], best: bool) -> String {
    if v.is_empty() {
        return "–".into();
    }
    let (m, sd) = mean_sd(v);
    let mut s = format!("{:.1}", 100.0 * m);
    if v.len() > 1 {
        s += &format!(" ± {:.1}", 100.0 * sd);
    }
    if v.len() != 3 {
        s += &format!(" (n={})", v.len());
    }
    if best {
        format!("**{s}**")
    } else {
        s
    }
}

/// Rows × columns of value lists → Markdown rows with the best mean of each column in bold.
fn table_rows(rows: &[(String, Vec<Vec<f64>>)]) -> String {
    let ncol = rows.first().map(|r| r.1.len()).unwrap_or(0);
    let best: Vec<Option<f64>> = (0..ncol)
        .map(|c| {
            rows.iter()
                .filter(|r| !r.1[c].is_empty())
                .map(|r| mean_sd(&r.1[c]).0)
                .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b))))
        })
        .collect();
    let multi = |c: usize| rows.iter().filter(|r| !r.1[c].is_empty()).count() > 1;
    let mut s = String::new();
    for (name, cols) in rows {
        let cells: Vec<String> =
            cols.iter().enumerate().map(|(c, v)| cell(v, multi(c) && !v.is_empty() && Some(mean_sd(v).0) == best[c])).collect();
        let _ = writeln!(s, "| {name} | {} |", cells.join(" | "));
    }
    s
}

fn is_waymo(r: &Run) -> bool {
    r.dataset.to_lowercase().contains("waymo") || r.metrics.contains_key("waymo.mAP")
}

fn full_labels(r: &Run) -> bool {
    r.label_fraction.map(|f| (f - 1.0).abs() < 1e-9).unwrap_or(true)
}

/// Render the report; returns the Markdown.
pub fn render(runs: &[Run], files_dir: &Path, files_rel: &str, report_dir: &Path) -> Result<String> {
    let det: Vec<&Run> = runs.iter().filter(|r| r.command != "pretrain" && r.command != "bench loader").collect();
    let pre: Vec<&Run> = runs.iter().filter(|r| r.command == "pretrain").collect();
    let mut md = String::new();
    let _ = writeln!(md, "# ghostpoint report\n");
    let _ = writeln!(
        md,
        "{} run(s): {} pretraining, {} detection. Cells: mean ± sd over seeds (×100); n = number of seeds when not 3; best mean per column in bold.\n",
        runs.len(),
        pre.len(),
        det.len()
    );
    // Main results.
    let _ = writeln!(md, "## Main results\n");
    let main: Vec<&&Run> = det.iter().filter(|r| full_labels(r)).collect();
    if main.is_empty() {
        let _ = writeln!(md, "_No detection runs with full labels yet._\n");
    } else {
        let _ = writeln!(md, "| Method | nuScenes mAP | nuScenes NDS | Waymo L2 Vehicle | Pedestrian | Cyclist | Waymo L2 mAP |");
        let _ = writeln!(md, "|---|---|---|---|---|---|---|");
        for proto in ["probe", "finetune"] {
            let mut groups: BTreeMap<(usize, String), Vec<&Run>> = BTreeMap::new();
            for r in main.iter().filter(|r| r.protocol.as_deref().unwrap_or(&r.command) == proto) {
                groups.entry(method_rank(&r.method)).or_default().push(r);
            }
            let rows: Vec<(String, Vec<Vec<f64>>)> = groups
                .iter()
                .map(|((_, m), rs)| {
                    let get = |k: &str, waymo: bool| -> Vec<f64> {
                        rs.iter().filter(|r| is_waymo(r) == waymo).filter_map(|r| r.metrics.get(k).copied()).collect()
                    };
                    let suffix = if m == "scratch" || m == "supervised" {
                        ""
                    } else if proto == "probe" {
                        " (prob.)"
                    } else {
                        " (ft.)"
                    };
                    (
                        format!("{}{suffix}", method_name(m)),
                        vec![
                            get("mAP", false),
                            get("NDS", false),
                            get("waymo.vehicle", true),
                            get("waymo.pedestrian", true),
                            get("waymo.cyclist", true),
                            get("waymo.mAP", true),
                        ],
                    )
                })
                .collect();
            md += &table_rows(&rows);
        }
        md.push('\n');
    }
    // Ablation.
    let probes: Vec<&&Run> =
        det.iter().filter(|r| r.protocol.as_deref() == Some("probe") && full_labels(r) && !is_waymo(r)).collect();
    if !probes.is_empty() {
        let _ = writeln!(md, "## Ablation (nuScenes, decoder probing)\n");
        let _ = writeln!(md, "| Model (pretraining config) | mAP | NDS |\n|---|---|---|");
        let mut groups: BTreeMap<(usize, String), Vec<&Run>> = BTreeMap::new();
        for r in &probes {
            let stem = r.config.split(' ').next().unwrap_or("");
            let rank = ABLATION_ROWS.iter().position(|(k, _)| *k == stem).unwrap_or(ABLATION_ROWS.len());
            groups.entry((rank, r.config.clone())).or_default().push(r);
        }
        let rows: Vec<(String, Vec<Vec<f64>>)> = groups
            .iter()
            .map(|((rank, cfg), rs)| {
                // The tiny CPU config serves every method (`--set ssl.method=…`): name the row by the method.
                let label = if cfg.starts_with("tiny-ghostpoint") {
                    format!("{} (tiny) (`{cfg}`)", method_name(&rs[0].method))
                } else {
                    ABLATION_ROWS.get(*rank).map(|(_, l)| format!("{l} (`{cfg}`)")).unwrap_or_else(|| format!("`{cfg}`"))
                };
                let get = |k: &str| rs.iter().filter_map(|r| r.metrics.get(k).copied()).collect::<Vec<_>>();
                (label, vec![get("mAP"), get("NDS")])
            })
            .collect();
        md += &table_rows(&rows);
        md.push('\n');
    }
    // Label efficiency.
    let fracs: Vec<f64> = {
        let mut f: Vec<f64> = det.iter().filter_map(|r| r.label_fraction).filter(|f| *f < 1.0 - 1e-9).collect();
        f.sort_by(|a, b| a.total_cmp(b));
        f.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
        f
    };
    if !fracs.is_empty() {
        let _ = writeln!(md, "## Label efficiency (nuScenes, fine-tuning)\n");
        let head: Vec<String> = fracs.iter().map(|f| format!("{}% mAP | {}% NDS", fmt_pct(*f), fmt_pct(*f))).collect();
        let _ = writeln!(md, "| Method | {} |", head.join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(2 * fracs.len()));
        let ft: Vec<&&Run> =
            det.iter().filter(|r| r.protocol.as_deref().unwrap_or(&r.command) == "finetune" && !is_waymo(r)).collect();
        let mut groups: BTreeMap<(usize, String), Vec<&Run>> = BTreeMap::new();
        for r in &ft {
            groups.entry(method_rank(&r.method)).or_default().push(r);
        }
        let rows: Vec<(String, Vec<Vec<f64>>)> = groups
            .iter()
            .map(|((_, m), rs)| {
                let mut cols = Vec::new();
                for f in &fracs {
                    for k in ["mAP", "NDS"] {
                        cols.push(
                            rs.iter()
                                .filter(|r| r.label_fraction.map(|x| (x - f).abs() < 1e-12).unwrap_or(false))
                                .filter_map(|r| r.metrics.get(k).copied())
                                .collect(),
                        );
                    }
                }
                (method_name(m), cols)
            })
            .collect();
        md += &table_rows(&rows);
        md.push('\n');
    }
    // Per-run tables with images.
    let rel = |p: &Path| -> String {
        pathdiff(p, report_dir).map(|p| p.display().to_string()).unwrap_or_else(|| p.display().to_string())
    };
    let mut notes = Vec::new();
    let curves_img = |r: &Run, notes: &mut Vec<String>| -> Option<String> {
        if !r.dir.join("metrics.jsonl").exists() {
            return None;
        }
        let name = format!("{}-curves.png", sanitize(&r.name));
        match render_curves(&r.dir.join("metrics.jsonl"), &r.dir.join("val.jsonl"), &files_dir.join(&name)) {
            Ok(_) => Some(format!("[curves]({files_rel}/{name})")),
            Err(e) => {
                notes.push(format!("{}: curves not rendered ({e})", r.name));
                None
            }
        }
    };
    if !pre.is_empty() {
        let _ = writeln!(md, "## Pretraining runs\n");
        let _ = writeln!(
            md,
            "| run | method | config | seed | steps | loss.total | sem_vis | geo_vis | sem / geo cross-view | sem_nvis | geo_nvis | Q vis / mask / unobs | centroid err visible → halluc. (m) | Q_unobs in boxes | instance purity | s / step | images |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for r in &pre {
            let Some(sum) = &r.pretrain else { continue };
            let (l, c) = (&sum.last.losses, &sum.last.counts);
            let f = |v: Option<f64>| v.map(|v| format!("{v:.4}")).unwrap_or_else(|| "–".into());
            let m = |v: Option<f64>, d: usize| v.map(|v| format!("{v:.d$}")).unwrap_or_else(|| "–".into());
            let mut imgs: Vec<String> = curves_img(r, &mut notes).into_iter().collect();
            imgs.extend(existing_pngs(&r.dir).iter().map(|p| format!("[{}]({})", short_name(p, &r.dir), rel(p))));
            let _ = writeln!(
                md,
                "| {} | {} | `{}` | {} | {} | {} | {} | {} | {} / {} | {} | {} | {} / {} / {} | {} → {} | {} | {} | {} | {} |",
                r.name,
                method_name(&r.method),
                r.config,
                r.seed.map(|s| s.to_string()).unwrap_or_else(|| "–".into()),
                r.steps,
                f(Some(l.total)),
                f(Some(l.sem_vis)),
                f(Some(l.geo_vis)),
                f(l.sem_cross),
                f(l.geo_cross),
                f(Some(l.sem_nvis)),
                f(Some(l.geo_nvis)),
                c.q_vis,
                c.q_mask,
                c.q_unobs,
                m(sum.visible_centroid_err, 2),
                m(sum.halluc_centroid_err, 2),
                m(sum.unobs_in_box, 2),
                m(sum.instance_purity, 2),
                m(sum.step_s, 1),
                imgs.join(" · ")
            );
        }
        md.push('\n');
        // The first pretraining run's figures inline, so the report shows pictures at a glance.
        if let Some(r) = pre.iter().find(|r| !existing_pngs(&r.dir).is_empty()) {
            for p in existing_pngs(&r.dir).iter().filter(|p| {
                let n = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                n == "fig5.png" || n == "centroids.png" || n == "q.png"
            }) {
                let _ = writeln!(md, "![{}]({})\n", short_name(p, &r.dir), rel(p));
            }
        }
    }
    if !det.is_empty() {
        let _ = writeln!(md, "## Detection runs\n");
        let _ = writeln!(
            md,
            "| run | method | protocol | labels | dataset | seed | pretraining config | mAP | NDS | car AP@2m | images |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
        for r in &det {
            let g = |k: &str| r.metrics.get(k).map(|v| format!("{:.1}", 100.0 * v)).unwrap_or_else(|| "–".into());
            let mut imgs: Vec<String> = curves_img(r, &mut notes).into_iter().collect();
            let details = r.dir.join("eval/metrics_details.json");
            if details.exists() {
                let name = format!("{}-pr.png", sanitize(&r.name));
                match render_pr(&details, &[], &files_dir.join(&name)) {
                    Ok(_) => imgs.push(format!("[PR]({files_rel}/{name})")),
                    Err(e) => notes.push(format!("{}: PR curves not rendered ({e})", r.name)),
                }
            }
            imgs.extend(existing_pngs(&r.dir).iter().map(|p| format!("[{}]({})", short_name(p, &r.dir), rel(p))));
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | `{}` | {} | {} | {} | {} |",
                r.name,
                method_name(&r.method),
                r.protocol.as_deref().unwrap_or("–"),
                r.label_fraction.map(|f| format!("{}%", fmt_pct(f))).unwrap_or_else(|| "–".into()),
                if r.dataset.is_empty() { "–" } else { &r.dataset },
                r.seed.map(|s| s.to_string()).unwrap_or_else(|| "–".into()),
                r.config,
                g("mAP"),
                g("NDS"),
                g("car_ap_2m"),
                imgs.join(" · ")
            );
        }
        md.push('\n');
    }
    for r in runs {
        notes.extend(r.notes.iter().map(|n| format!("{}: {n}", r.name)));
    }
    if !notes.is_empty() {
        let _ = writeln!(md, "## Notes\n");
        for n in notes {
            let _ = writeln!(md, "- {n}");
        }
    }
    Ok(md)
}

fn fmt_pct(f: f64) -> String {
    let p = 100.0 * f;
    if (p - p.round()).abs() < 1e-9 {
        format!("{}", p.round())
    } else {
        format!("{p}")
    }
}

fn sanitize(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' { c } else { '_' }).collect()
}

/// PNGs under `<run>/viz/` (two levels deep), sorted.
fn existing_pngs(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![(dir.join("viz"), 0)];
    while let Some((d, depth)) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else { continue };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() && depth < 1 {
                stack.push((p, depth + 1));
            } else if p.extension().map(|x| x == "png").unwrap_or(false) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn short_name(p: &Path, run: &Path) -> String {
    p.strip_prefix(run.join("viz")).map(|s| s.display().to_string()).unwrap_or_else(|_| p.display().to_string())
}

/// `path` relative to `base` (both made absolute against the working directory).
fn pathdiff(path: &Path, base: &Path) -> Option<PathBuf> {
    let cwd = std::env::current_dir().ok()?;
    let abs = |p: &Path| if p.is_absolute() { p.to_path_buf() } else { cwd.join(p) };
    let norm = |p: PathBuf| -> Vec<std::ffi::OsString> {
        let mut v: Vec<std::ffi::OsString> = Vec::new();
        for c in p.components() {
            match c {
                std::path::Component::ParentDir => {
                    v.pop();
                }
                std::path::Component::CurDir => {}
                c => v.push(c.as_os_str().to_os_string()),
            }
        }
        v
    };
    let (p, b) = (norm(abs(path)), norm(abs(base)));
    let common = p.iter().zip(&b).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..b.len() {
        out.push("..");
    }
    for c in &p[common..] {
        out.push(c);
    }
    Some(out)
}

/// `ghostpoint report`: read the runs, render images and tables, write the Markdown atomically.
pub fn run(paths: &[PathBuf], out: &Path) -> Result<(PathBuf, usize)> {
    let dirs = collect(paths)?;
    let runs: Vec<Run> = dirs.iter().map(|d| read_run(d)).collect::<Result<_>>()?;
    let report_dir =
        out.parent().filter(|p| !p.as_os_str().is_empty()).map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "report".into());
    let files_rel = format!("{stem}_files");
    let files_dir = report_dir.join(&files_rel);
    let md = render(&runs, &files_dir, &files_rel, &report_dir)?;
    crate::util::files::write_atomic(out, md.as_bytes())?;
    Ok((out.to_path_buf(), runs.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_and_config_names() {
        assert_eq!(cell(&[0.5, 0.6, 0.7], false), "60.0 ± 10.0");
        assert_eq!(cell(&[0.5], true), "**50.0 (n=1)**");
        assert_eq!(cell(&[], false), "–");
        let argv: Vec<String> =
            ["gp", "pretrain", "--config", "configs/pretrain/ks-7.yaml", "--set", "data.dataroot=x", "--set", "ssl.k=3"]
                .iter()
                .map(|s| s.to_string())
                .collect();
        assert_eq!(config_name(&RunInfo { argv, ..Default::default() }).unwrap(), "ks-7 [ssl.k=3]");
        assert_eq!(pathdiff(Path::new("/a/b/c.png"), Path::new("/a/d")).unwrap(), PathBuf::from("../b/c.png"));
        assert_eq!(fmt_pct(0.001), "0.1");
        assert_eq!(fmt_pct(0.1), "10");
    }
}
