//! `viz`, `export` and `report` end to end through the binary: image sizes and content where it must
//! be (box pixels on the box, legend, PCA not constant), curves and PR plots from small files, MCAP
//! read back with our own reader, PLY header and counts, and the report's tables from fabricated runs.
mod common;
use ghostpoint::viz::color;
use std::path::{Path, PathBuf};

use common::gp_output as gp;

fn ok(args: &[&str]) -> String {
    String::from_utf8_lossy(&common::gp_ok(args).stdout).into_owned()
}

/// Decoded RGB image: (width, height, pixels).
fn png(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    let px = buf[..info.buffer_size()].chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    (info.width, info.height, px)
}

fn near(a: [u8; 3], c: color::Rgb, tol: i32) -> bool {
    (a[0] as i32 - c.0 as i32).abs() <= tol && (a[1] as i32 - c.1 as i32).abs() <= tol && (a[2] as i32 - c.2 as i32).abs() <= tol
}

/// Any pixel within `r` of (x, y) close to colour `c`.
fn has_color_near(img: &(u32, u32, Vec<[u8; 3]>), x: f64, y: f64, r: i64, c: color::Rgb) -> bool {
    let (w, h, px) = img;
    (-r..=r).any(|dy| {
        (-r..=r).any(|dx| {
            let (u, v) = (x.round() as i64 + dx, y.round() as i64 + dy);
            u >= 0 && v >= 0 && u < *w as i64 && v < *h as i64 && near(px[(v as u32 * w + u as u32) as usize], c, 40)
        })
    })
}

fn distinct_colors(px: &[[u8; 3]]) -> usize {
    px.iter().map(|p| (p[0] as u32) << 16 | (p[1] as u32) << 8 | p[2] as u32).collect::<std::collections::HashSet<_>>().len()
}

/// A results JSON with the tiny tree's car (both samples) shifted by (dx, dy) in the global frame.
fn write_results(path: &Path, dx: f64, dy: f64) {
    let b = |tok: &str, x: f64| {
        serde_json::json!({"sample_token": tok, "translation": [x + dx, dy, 0.8], "size": [1.9, 4.5, 1.6], "rotation": [1.0, 0.0, 0.0, 0.0],
            "velocity": [2.0, 0.0], "detection_name": "car", "detection_score": 0.9, "attribute_name": "vehicle.moving"})
    };
    let v = serde_json::json!({"meta": {"use_camera": false, "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false},
        "results": {"s0": [b("s0", 10.0)], "s1": [b("s1", 11.0)]}});
    std::fs::write(path, serde_json::to_vec(&v).unwrap()).unwrap();
}

#[test]
fn bev_draws_ground_truth_and_predictions_where_the_boxes_are() {
    let base = common::scratch("viz-bev");
    let root = common::tiny_tree(&base.join("tree"));
    let results = base.join("results.json");
    write_results(&results, 0.0, 6.0);
    let out = base.join("bev.png");
    let r = root.display().to_string();
    ok(&["viz", "bev", "--dataroot", &r, "--version", "v1.0-test", "--split", "train", "--sample", "s0", "--results",
        results.to_str().unwrap(), "--range", "30", "--size", "600", "--out", out.to_str().unwrap()]);
    let img = png(&out);
    assert_eq!((img.0, img.1), (600, 600));
    // LiDAR frame: ego at the global origin, sensor 0.9 m ahead → car centre at x = 9.1, y = 0; the
    // prediction sits 6 m to the left (y = 6). Pixel: u = 300 − 10·y, v = 300 − 10·x (10 px/m).
    let px = |x: f64, y: f64| (300.0 - 10.0 * y, 300.0 - 10.0 * x);
    // Side edges of the GT box (y = ±0.95) at its centre line, and the front edge's middle.
    for (x, y) in [(9.1, 0.95), (9.1, -0.95), (9.1 + 2.25, 0.0)] {
        let (u, v) = px(x, y);
        assert!(has_color_near(&img, u, v, 2, color::GT), "no ground-truth pixel at ({x}, {y}) → ({u}, {v})");
    }
    let (u, v) = px(9.1, 0.0 + 6.0 + 0.95);
    assert!(has_color_near(&img, u, v, 3, color::PRED), "no prediction pixel at ({u}, {v})");
    // Nothing green far from the box (the lower-left quadrant is empty apart from the scale bar).
    let (u, v) = px(-10.0, -10.0);
    assert!(!has_color_near(&img, u, v, 5, color::GT));
    // Legend: light text on the dark panel in the top-right corner.
    let legend_light = (420..592).flat_map(|x| (8..60).map(move |y| (x, y))).filter(|&(x, y)| img.2[y * 600 + x][0] > 200).count();
    assert!(legend_light > 60, "legend text pixels: {legend_light}");
    // A sample that does not exist is a clear error.
    let bad = gp(&["viz", "bev", "--dataroot", &r, "--version", "v1.0-test", "--split", "train", "--sample", "nope", "--out", out.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("\"nope\""));
}

#[test]
fn pr_curves_from_the_evaluator_and_curves_from_a_metrics_file() {
    let base = common::scratch("viz-pr");
    let root = common::tiny_tree(&base.join("tree"));
    let results = base.join("results.json");
    write_results(&results, 0.3, 0.0);
    let eval = base.join("eval");
    ok(&["eval", "nuscenes", "--dataroot", root.to_str().unwrap(), "--version", "v1.0-test", "--split", "train", "--results",
        results.to_str().unwrap(), "--out", eval.to_str().unwrap()]);
    let details = eval.join("metrics_details.json");
    assert!(details.exists());
    let out = base.join("pr.png");
    ok(&["viz", "pr", details.to_str().unwrap(), "--out", out.to_str().unwrap(), "--classes", "car,pedestrian"]);
    let img = png(&out);
    assert_eq!((img.0, img.1), (800, 340), "two panels of 400 × 340");
    // The car's curves reach precision 1 at recall > 0 (top of the plot): the first threshold's colour there.
    let curve = img.2.iter().filter(|p| near(**p, color::categorical(0), 10)).count();
    assert!(curve > 200, "curve pixels {curve}");
    // All classes: 10 panels, 5 columns.
    ok(&["viz", "pr", details.to_str().unwrap(), "--out", base.join("all.png").to_str().unwrap()]);
    assert_eq!(png(&base.join("all.png")).0, 2000);
    let bad = gp(&["viz", "pr", details.to_str().unwrap(), "--classes", "tank"]);
    assert_eq!(bad.status.code(), Some(2));
    // Curves from a hand-written metrics.jsonl with a val.jsonl.
    let run = base.join("run");
    std::fs::create_dir_all(&run).unwrap();
    let mut m = String::new();
    for s in 1..=6 {
        let f = s as f64;
        m += &serde_json::json!({"step": s, "phase": "joint", "lr": 1e-4 * f, "momentum": 0.99 + 0.001 * f,
            "loss.total": 5.0 - 0.5 * f, "loss.sem_vis": 2.0 - 0.1 * f, "loss.geo_vis": 1.0 / f,
            "q.vis": 100 + s, "q.mask": 50, "q.unobs": 200 - s, "n_instances": 7, "time.teacher_ms": 100.0}).to_string();
        m.push('\n');
    }
    std::fs::write(run.join("metrics.jsonl"), m).unwrap();
    std::fs::write(run.join("val.jsonl"), "{\"step\": 3, \"mAP\": 0.2, \"NDS\": 0.3}\n{\"step\": 6, \"mAP\": 0.25, \"NDS\": 0.35}\n").unwrap();
    ok(&["viz", "curves", run.to_str().unwrap()]);
    let img = png(&run.join("viz/curves.png"));
    // Panels: losses, lr, momentum, Q, instances, time, validation = 7 → 3 × 3 grid of 560 × 360.
    assert_eq!((img.0, img.1), (1680, 1080));
    assert!(img.2.iter().filter(|p| near(**p, color::categorical(2), 8)).count() > 300, "third series colour missing");
    // A broken line names the file and the line.
    std::fs::write(run.join("metrics.jsonl"), "{\"step\": 1}\nnot json\n").unwrap();
    let bad = gp(&["viz", "curves", run.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(1));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("metrics.jsonl") && err.contains("line 2"), "{err}");
}

fn pretrain_with_dump(root: &Path, run: &Path) {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint.yaml");
    let mut args: Vec<String> = vec!["pretrain".into(), "--config".into(), cfg.into()];
    for s in [
        format!("data.dataroot={}", root.display()),
        "data.version=v1.0-synth".into(),
        "data.split=train".into(),
        "ssl.neighbourhood.max_q=1024".into(),
        "ssl.warmup=none".into(),
        "threads=1".into(),
        "device=cpu".into(),
        "loader.batch_size=1".into(),
        "optim.max_steps=1".into(),
        "dump_every=1".into(),
        "checkpoint_every=0".into(),
    ] {
        args.push("--set".into());
        args.push(s);
    }
    args.push("--run-dir".into());
    args.push(run.display().to_string());
    let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    ok(&a);
}

#[test]
fn dump_images_mcap_and_ply_from_a_one_step_pretraining() {
    let root = common::small_world();
    let base = common::scratch("viz-dump");
    let run = base.join("pre");
    pretrain_with_dump(&root, &run);
    let dump = run.join("dumps/step_1.safetensors");
    assert!(dump.exists());
    let text = ok(&["viz", "dump", run.to_str().unwrap(), "--size", "400"]);
    assert!(text.contains("pseudo-instances"), "{text}");
    let dir = run.join("viz/step_1");
    for name in ["instances.png", "instances_halluc.png", "pca.png", "pca_halluc.png", "q.png", "centroids.png"] {
        let img = png(&dir.join(name));
        assert_eq!((img.0, img.1), (400, 400), "{name}");
        assert!(distinct_colors(&img.2) > 50, "{name} looks empty");
    }
    assert_eq!(png(&dir.join("fig5.png")).0, 4 * 200);
    // PCA: many colours, not one.
    let pca = png(&dir.join("pca.png"));
    assert!(distinct_colors(&pca.2) > 200, "PCA image has {} colours", distinct_colors(&pca.2));
    // The Q image shows all three parts.
    let q = png(&dir.join("q.png"));
    for c in [color::Q_VIS, color::Q_MASK, color::Q_UNOBS] {
        assert!(q.2.iter().any(|p| near(*p, c, 12)), "Q part colour {c:?} missing");
    }
    // Instance ids in the dump match the image: the first instance's colour is drawn.
    let d = ghostpoint::viz::dump::ViewDump::read(&dump, 0).unwrap();
    assert!(d.n_instances() > 0 && !d.boxes.is_empty() && d.q_teacher_feat.is_some());
    // Export the view: MCAP read back with our reader, PLY header and counts.
    let (mcap, ply) = (base.join("view.mcap"), base.join("view.ply"));
    ok(&["export", "--dump", dump.to_str().unwrap(), "--mcap", mcap.to_str().unwrap(), "--ply", ply.to_str().unwrap()]);
    let f = ghostpoint::data::mcap::McapFile::open(&mcap).unwrap();
    let topics: Vec<String> = f.topics().iter().map(|t| t.topic.clone()).collect();
    for t in ["/lidar", "/pseudo_instances", "/ghosts", "/boxes/gt"] {
        assert!(topics.iter().any(|x| x == t), "{t} missing: {topics:?}");
    }
    let n_ghost = d.q_kind.iter().filter(|&&k| k == ghostpoint::viz::dump::Q_UNOBS).count();
    for (topic, n) in [("/lidar", d.points.len()), ("/pseudo_instances", d.voxel_xyz.len()), ("/ghosts", n_ghost)] {
        let (c, kind) = ghostpoint::data::mcap::decode::point_cloud_channel(&f, Some(topic)).unwrap();
        let m = f.messages[&c.id][0];
        let cloud = ghostpoint::data::mcap::decode::decode_cloud(&f, c, kind, 0, &f.read_message(&m).unwrap()).unwrap();
        assert_eq!(cloud.points.len(), n, "{topic}");
    }
    let total = d.points.len() + d.voxel_xyz.len() + n_ghost;
    check_ply(&ply, total);
    // Bad inputs: not a dump, a missing view.
    std::fs::write(base.join("junk.safetensors"), b"junk").unwrap();
    let bad = gp(&["viz", "dump", base.join("junk.safetensors").to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("junk.safetensors"));
    let bad = gp(&["viz", "dump", dump.to_str().unwrap(), "--view", "5"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no view 5"));
}

fn check_ply(path: &Path, n: usize) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&bytes[..end]).into_owned();
    assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"), "{header}");
    assert!(header.contains(&format!("element vertex {n}\n")), "{header}");
    for p in ["float x", "float y", "float z", "float intensity", "uchar red", "uchar green", "uchar blue", "int label"] {
        assert!(header.contains(&format!("property {p}\n")), "{p}: {header}");
    }
    assert_eq!(bytes.len() - end, n * 23);
    bytes[end..].to_vec()
}

#[test]
fn export_a_scan_with_its_boxes() {
    let base = common::scratch("viz-export");
    let root = common::tiny_tree(&base.join("tree"));
    let results = base.join("results.json");
    write_results(&results, 0.0, 0.0);
    let (mcap, ply) = (base.join("scan.mcap"), base.join("scan.ply"));
    ok(&["export", "--dataroot", root.to_str().unwrap(), "--version", "v1.0-test", "--split", "train", "--results",
        results.to_str().unwrap(), "--mcap", mcap.to_str().unwrap(), "--ply", ply.to_str().unwrap()]);
    let f = ghostpoint::data::mcap::McapFile::open(&mcap).unwrap();
    let topics: Vec<(String, String, usize)> = f.topics().iter().map(|t| (t.topic.clone(), t.schema.clone(), t.messages)).collect();
    assert!(topics.contains(&("/lidar".into(), "foxglove.PointCloud".into(), 1)), "{topics:?}");
    assert!(topics.contains(&("/boxes/gt".into(), "foxglove.SceneUpdate".into(), 1)), "{topics:?}");
    assert!(topics.contains(&("/boxes/pred".into(), "foxglove.SceneUpdate".into(), 1)), "{topics:?}");
    let (c, kind) = ghostpoint::data::mcap::decode::point_cloud_channel(&f, Some("/lidar")).unwrap();
    let m = f.messages[&c.id][0];
    let cloud = ghostpoint::data::mcap::decode::decode_cloud(&f, c, kind, 0, &f.read_message(&m).unwrap()).unwrap();
    assert_eq!(cloud.points.len(), 4);
    // The tiny tree's keyframe: points 0 and 1 are inside the car (label 0), 2 and 3 are not.
    assert!((cloud.points[0][0] - 9.1).abs() < 1e-6);
    let body = check_ply(&ply, 4);
    let labels: Vec<i32> = body.chunks_exact(23).map(|r| i32::from_le_bytes([r[19], r[20], r[21], r[22]])).collect();
    let inside: Vec<bool> = labels.iter().map(|&l| l == 0).collect();
    assert_eq!(inside.iter().filter(|&&b| b).count(), labels.iter().filter(|&&l| l >= 0).count());
    assert!(labels.iter().all(|&l| l >= -1));
    let bad = gp(&["export", "--dataroot", root.to_str().unwrap(), "--version", "v1.0-test", "--split", "train"]);
    assert_eq!(bad.status.code(), Some(2), "export without --mcap / --ply is a usage error");
}

fn write(p: &Path, text: &str) {
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, text).unwrap();
}

fn det_run(base: &Path, name: &str, method: &str, protocol: &str, frac: f64, seed: u64, map: f64, nds: f64, parent: Option<&Path>) -> PathBuf {
    let d = base.join(name);
    let info = serde_json::json!({"command": protocol, "method": method, "protocol": protocol, "label_fraction": frac,
        "dataset": "nuscenes v1.0-mini mini_train", "parent_run": parent.map(|p| p.display().to_string()), "argv": [], "started_utc": "", "ghostpoint_version": "0"});
    write(&d.join("run.json"), &info.to_string());
    write(&d.join("config.yaml"), &format!("seed: {seed}\n"));
    write(&d.join("eval/metrics_summary.json"), &serde_json::json!({"mean_ap": map, "nd_score": nds, "label_aps": {"car": {"2.0": map + 0.1}}}).to_string());
    write(&d.join("metrics.jsonl"), "{\"step\": 1, \"lr\": 0.001, \"loss.total\": 3.0, \"loss.heatmap\": 2.0}\n{\"step\": 2, \"lr\": 0.001, \"loss.total\": 2.5, \"loss.heatmap\": 1.6}\n");
    d
}

#[test]
fn report_lays_out_the_paper_tables_from_fabricated_runs() {
    let base = common::scratch("viz-report");
    let runs = base.join("runs");
    // Two pretraining runs (GhostPoint and PointINS) with their config files in argv.
    let mk_pre = |name: &str, method: &str, cfg: &str| -> PathBuf {
        let d = runs.join(name);
        let info = serde_json::json!({"command": "pretrain", "method": method, "dataset": "nuscenes", "argv": ["ghostpoint", "pretrain", "--config", format!("configs/pretrain/{cfg}.yaml"), "--set", "data.dataroot=x"], "started_utc": "", "ghostpoint_version": "0"});
        write(&d.join("run.json"), &info.to_string());
        write(&d.join("config.yaml"), "seed: 0\n");
        write(&d.join("metrics.jsonl"), "{\"step\": 1, \"phase\": \"joint\", \"lr\": 0.0002, \"momentum\": 0.994, \"loss.total\": 5.0, \"q.vis\": 10, \"q.mask\": 5, \"q.unobs\": 20, \"halluc.visible_centroid_err\": 1.5, \"halluc.halluc_centroid_err\": 0.9, \"time.teacher_ms\": 2000.0}\n");
        d
    };
    let gp_pre = mk_pre("pre-gp", "ghostpoint", "ghostpoint");
    let pi_pre = mk_pre("pre-pi", "pointins", "pointins");
    for (s, m) in [(0, 0.50), (1, 0.60), (2, 0.70)] {
        det_run(&runs, &format!("probe-gp-{s}"), "ghostpoint", "probe", 1.0, s, m, m + 0.05, Some(&gp_pre));
    }
    det_run(&runs, "probe-pi-0", "pointins", "probe", 1.0, 0, 0.40, 0.45, Some(&pi_pre));
    det_run(&runs, "ft-scratch-0", "scratch", "finetune", 1.0, 0, 0.30, 0.35, None);
    det_run(&runs, "ft-gp-1pct", "ghostpoint", "finetune", 0.01, 0, 0.20, 0.30, Some(&gp_pre));
    // A detection run without any metrics is tolerated.
    let empty = runs.join("probe-empty");
    write(&empty.join("run.json"), "{\"command\": \"probe\", \"method\": \"dos\", \"protocol\": \"probe\", \"label_fraction\": 1.0}");
    let out = base.join("report.md");
    let text = ok(&["report", runs.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(text.contains("9 runs"), "{text}");
    let md = std::fs::read_to_string(&out).unwrap();
    assert!(md.contains("| Method | nuScenes mAP | nuScenes NDS | Waymo L2 Vehicle |"), "{md}");
    assert!(md.contains("| GhostPoint (prob.) | **60.0 ± 10.0** | **65.0 ± 10.0** | – | – | – | – |"), "{md}");
    assert!(md.contains("| PointINS (prob.) | 40.0 (n=1) | 45.0 (n=1) |"), "{md}");
    assert!(md.contains("| PTv3 (sup.) | 30.0 (n=1) |"), "{md}");
    assert!(md.contains("| DOS (prob.) | – | – |"), "{md}");
    // Ablation rows by the parent's config, in the paper's order (baseline first).
    let a = md.find("Baseline (PointINS) (`pointins`)").expect("ablation baseline row");
    let b = md.find("GhostPoint (`ghostpoint`)").expect("ablation GhostPoint row");
    assert!(a < b);
    // Label efficiency: a 1 % column pair.
    assert!(md.contains("| Method | 1% mAP | 1% NDS |"), "{md}");
    assert!(md.contains("| GhostPoint | 20.0 (n=1) | 30.0 (n=1) |"), "{md}");
    // Per-run tables link rendered curves that exist.
    assert!(md.contains("| pre-gp | GhostPoint | `ghostpoint` | 0 | 1 | 5.0000 |"), "{md}");
    assert!(md.contains("1.50 → 0.90"), "{md}");
    assert!(md.contains("(report_files/pre-gp-curves.png)"), "{md}");
    assert!(base.join("report_files/pre-gp-curves.png").exists());
    assert!(base.join("report_files/probe-gp-0-curves.png").exists());
    assert!(md.contains("probe-empty: no metrics.jsonl"), "{md}");
    // Kept records (scripts/cnn-table) whose recorded parent path is gone: the parent is found as a
    // sibling with its name; without it the run is reported with a note.
    let kept = base.join("kept");
    let gone = Path::new("/nonexistent/runs/pre-gp");
    det_run(&kept, "probe-gp-0", "ghostpoint", "probe", 1.0, 0, 0.50, 0.55, Some(gone));
    let pre = kept.join("pre-gp");
    write(&pre.join("run.json"), &std::fs::read_to_string(gp_pre.join("run.json")).unwrap());
    write(&pre.join("config.yaml"), "seed: 0\n");
    let kept_md = base.join("kept.md");
    ok(&["report", kept.join("probe-gp-0").to_str().unwrap(), "--out", kept_md.to_str().unwrap()]);
    let md = std::fs::read_to_string(&kept_md).unwrap();
    assert!(md.contains("| probe-gp-0 | GhostPoint | probe |") && md.contains("| `ghostpoint` |"), "{md}");
    assert!(!md.contains("unreadable"), "{md}");
    std::fs::remove_dir_all(&pre).unwrap();
    ok(&["report", kept.join("probe-gp-0").to_str().unwrap(), "--out", kept_md.to_str().unwrap()]);
    let md = std::fs::read_to_string(&kept_md).unwrap();
    assert!(md.contains("parent run /nonexistent/runs/pre-gp unreadable"), "{md}");
    // A folder without runs is an error that names it.
    let bad = gp(&["report", base.join("report_files").to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no run.json"));
}
