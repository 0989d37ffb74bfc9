//! The evidence protocol's pieces end to end on the shared small world (8 train, 4 val keyframes):
//! `probe --task extent` trains, validates every val scan into histograms that count every (cell,
//! class) once and resumes; `report --evidence` pairs runs by seed, and two identical encoders give
//! a difference of exactly zero with a zero-width bootstrap interval, while the per-encoder cells
//! repeat the evaluator's own numbers.
mod common;
use std::path::Path;

fn sets(root: &Path) -> Vec<String> {
    let mut v = Vec::new();
    let run = ["threads=1", "device=cpu", "loader.batch_size=1", "loader.workers=1", "optim.max_steps=2"].map(String::from);
    for s in common::small_world_sets(root).into_iter().chain(run) {
        v.push("--set".to_string());
        v.push(s);
    }
    v
}

fn probe(root: &Path, run: &Path, task: &str) {
    let mut args: Vec<String> = vec![
        "probe".into(),
        "--task".into(),
        task.into(),
        "--config".into(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml").into(),
    ];
    args.extend(sets(root));
    args.extend(["--run-dir".to_string(), run.display().to_string()]);
    common::gp_ok(&args);
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn extent_probe_and_the_evidence_report() {
    let root = common::small_world();
    let base = common::scratch("evidence");
    let ev = base.join("runs");
    probe(&root, &ev.join("extent-random-s0"), "extent");
    probe(&root, &ev.join("probe-random-s0"), "detect");

    // The extent run: histograms over all 4 val scans, every (cell, class) counted once.
    let m = json(&ev.join("extent-random-s0/eval/extent_metrics.json"));
    assert_eq!(m["samples"].as_array().unwrap().len(), 4);
    let h = ghostpoint::det::extent::ExtentHistograms::read(&ev.join("extent-random-s0/eval")).unwrap();
    // tiny.yaml: range ±51.2 m at the default 0.4 m probe cell → 256 × 256 cells, 10 classes.
    assert_eq!(h.counts.iter().map(|&c| c as u64).sum::<u64>(), 4 * 10 * 256 * 256);
    let car = &m["per_class"][0];
    assert_eq!(car[0], "car");
    assert!(car[1]["positives_without_returns"].as_u64().unwrap() > 0, "{car}");
    for k in ["ap_with_returns", "ap_without_returns", "ap_all"] {
        let v = m[k].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{k} = {v}");
    }
    let info = json(&ev.join("extent-random-s0/run.json"));
    assert_eq!((info["method"].as_str(), info["protocol"].as_str()), (Some("random"), Some("extent")));
    // `finetune --task extent` is refused with the flag named.
    let mut args: Vec<String> = vec!["finetune".into(), "--task".into(), "extent".into(), "--config".into()];
    args.push(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml").into());
    let out = common::gp_output(&args);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--task"), "{out:?}");

    // A second encoder identical to the first: every paired difference is exactly zero.
    for (a, b) in [("extent-random-s0", "extent-dos-s0"), ("probe-random-s0", "probe-dos-s0")] {
        common::copy_tree(&ev.join(a), &ev.join(b));
    }
    let out = base.join("evidence.md");
    common::gp_ok(&["report".to_string(), "--evidence".into(), ev.display().to_string(), "--out".into(), out.display().to_string()]);
    let md = std::fs::read_to_string(&out).unwrap();
    let row = |prefix: &str| md.lines().find(|l| l.starts_with(prefix)).unwrap_or_else(|| panic!("no row {prefix:?} in\n{md}")).to_string();
    let contrast = row("| dos − random |");
    assert!(contrast.contains("+0.00 (n=1) · [+0.00, +0.00]"), "{contrast}");
    // The per-encoder mAP cell is the evaluator's mean_ap (in %, two decimals).
    let summary = json(&ev.join("probe-random-s0/eval/metrics_summary.json"));
    let want = format!("| random | {:.2} (n=1) | {:.2} (n=1) |", 100.0 * summary["mean_ap"].as_f64().unwrap(), 100.0 * summary["nd_score"].as_f64().unwrap());
    assert!(row("| random |").starts_with(&want), "{} vs {want}", row("| random |"));
    assert!(row("| ghostpoint − pointins |").contains("| – |"), "no runs: no numbers");
    assert!(md.contains("Validation samples: 4."), "{md}");

    // Robustness: the probe predicts the val split under a corruption, the evaluator scores it; with
    // the baseline identical to the probe, CE is exactly 100 and RR is NDS_corrupted / NDS_clean.
    let d = ev.join("robust/random-s0/cross-sensor-3");
    std::fs::create_dir_all(&d).unwrap();
    let results = d.join("results_nusc.json");
    let pred = |corrupt: Option<&str>, out: &Path| {
        let mut a: Vec<String> = ["predict", "--checkpoint"].map(String::from).to_vec();
        a.extend([ev.join("probe-random-s0").display().to_string(), "--input".into(), root.display().to_string()]);
        a.extend(["--version", "v1.0-synth", "--split", "val", "--device", "cpu", "--out"].map(String::from));
        a.push(out.display().to_string());
        if let Some(c) = corrupt {
            a.extend(["--corrupt".to_string(), c.to_string()]);
        }
        common::gp_ok(&a);
    };
    pred(Some("cross-sensor:3"), &results);
    pred(None, &base.join("clean.json"));
    assert_ne!(json(&results)["results"], json(&base.join("clean.json"))["results"], "the corruption changes the predictions");
    common::gp_ok(&[
        "eval", "nuscenes", "--dataroot", &root.display().to_string(), "--version", "v1.0-synth", "--split", "val",
        "--results", &results.display().to_string(), "--out", &d.display().to_string(),
    ].map(String::from));
    common::copy_tree(&ev.join("robust/random-s0"), &ev.join("robust/scratch-s0"));
    common::copy_tree(&ev.join("probe-random-s0"), &ev.join("finetune-scratch-s0"));
    let bad = common::gp_output(&["predict", "--checkpoint", "x", "--input", "y", "--out", "z.json", "--corrupt", "fog:9"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("SEVERITY"), "{bad:?}");
    common::gp_ok(&["report".to_string(), "--evidence".into(), ev.display().to_string(), "--out".into(), out.display().to_string()]);
    let md = std::fs::read_to_string(&out).unwrap();
    let nds = |p: &Path| json(p)["nd_score"].as_f64().unwrap();
    let (clean, corrupted) = (nds(&ev.join("probe-random-s0/eval/metrics_summary.json")), nds(&d.join("metrics_summary.json")));
    let want = format!("| random | {:.2} | {:.2} | 100.00 | {:.2} |", 100.0 * clean, 100.0 * corrupted, 100.0 * corrupted / clean);
    assert!(md.contains(&want), "{want} not in\n{md}");

    // The copy scripts/evidence keeps in the repository: no submission but the per-sample match
    // table of `eval nuscenes --matches`, the extent histograms gzipped. The report renders the
    // same per-encoder and contrast rows from it, bootstrap intervals included.
    let kept = base.join("kept");
    for run in ["probe-random-s0", "probe-dos-s0", "extent-random-s0", "extent-dos-s0"] {
        common::copy_tree(&ev.join(run), &kept.join(run));
        let eval = kept.join(run).join("eval");
        if run.starts_with("probe") {
            let m = eval.join("m");
            common::gp_ok(&[
                "eval", "nuscenes", "--dataroot", &root.display().to_string(), "--version", "v1.0-synth", "--split", "val",
                "--results", &eval.join("results_nusc.json").display().to_string(), "--out", &m.display().to_string(),
                "--by", "visibility", "--matches",
            ].map(String::from));
            std::fs::rename(m.join("sample_matches.json.gz"), eval.join("sample_matches.json.gz")).unwrap();
            std::fs::remove_dir_all(&m).unwrap();
            std::fs::remove_file(eval.join("results_nusc.json")).unwrap();
        } else {
            use std::io::Write as _;
            let raw = std::fs::read(eval.join("extent_hist.safetensors")).unwrap();
            let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
            gz.write_all(&raw).unwrap();
            std::fs::write(eval.join("extent_hist.safetensors.gz"), gz.finish().unwrap()).unwrap();
            std::fs::remove_file(eval.join("extent_hist.safetensors")).unwrap();
        }
    }
    let kept_md = base.join("kept.md");
    common::gp_ok(&["report".to_string(), "--evidence".into(), kept.display().to_string(), "--out".into(), kept_md.display().to_string()]);
    let kept_md = std::fs::read_to_string(&kept_md).unwrap();
    for prefix in ["| random |", "| dos |", "| dos − random |"] {
        let from_kept = kept_md.lines().find(|l| l.starts_with(prefix)).unwrap_or_else(|| panic!("no row {prefix:?} in\n{kept_md}"));
        assert_eq!(from_kept, row(prefix), "{prefix} from the kept copy");
    }
    assert!(!kept_md.contains("## Label efficiency"), "no label-efficiency runs, no table");

    // A label-efficiency run (`labels10-<encoder>-s<seed>`) fills that table: here a copy of the
    // probe run, so its mAP cell is the probe's and the contrast of two equal copies exactly 0.
    for e in ["random", "dos"] {
        common::copy_tree(&kept.join("probe-random-s0"), &kept.join(format!("labels10-{e}-s0")));
    }
    let labels_md = base.join("labels.md");
    common::gp_ok(&["report".to_string(), "--evidence".into(), kept.display().to_string(), "--out".into(), labels_md.display().to_string()]);
    let labels_md = std::fs::read_to_string(&labels_md).unwrap();
    let table = &labels_md[labels_md.find("## Label efficiency (").expect("the label-efficiency table")..];
    let map = 100.0 * summary["mean_ap"].as_f64().unwrap();
    let nds = 100.0 * summary["nd_score"].as_f64().unwrap();
    let want = format!("| random | – | – | {map:.2} (n=1) | {nds:.2} (n=1) |");
    assert!(table.lines().any(|l| l == want), "{want} not in\n{table}");
    assert!(table.lines().any(|l| l.starts_with("| dos − random | – | – | +0.00 (n=1) · [+0.00, +0.00] |")), "{table}");
}
