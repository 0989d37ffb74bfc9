//! Detection end to end on the shared small world (3 scenes: 8 train, 4 val keyframes) with the tiny
//! detector: training writes metrics, validation, the official result and metric files, the label
//! subset and both checkpoints; a time-sliced run resumes bit-identically; `probe` leaves the encoder
//! untouched and `finetune` changes it; `predict` writes nuScenes JSON and an MCAP our reader opens.
mod common;
use ghostpoint::det::model::Detector;
use ghostpoint::tasks::detect::DetectConfig;
use std::path::Path;

fn sets(root: &Path) -> Vec<String> {
    let mut v = common::small_world_sets(root);
    v.extend(["threads=1", "device=cpu", "loader.batch_size=1", "loader.workers=1"].map(String::from));
    v
}

fn gp(args: &[String]) -> std::process::Output {
    common::gp_ok(args)
}

const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml");
const TINY_CNN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny-spunet.yaml");

fn detect(cmd: &str, root: &Path, run: &Path, extra: &[&str], resume: bool, encoder: Option<&Path>) {
    detect_with(TINY, cmd, root, run, extra, resume, encoder)
}

fn detect_with(config: &str, cmd: &str, root: &Path, run: &Path, extra: &[&str], resume: bool, encoder: Option<&Path>) {
    let mut args: Vec<String> = vec![cmd.into(), "--config".into(), config.into()];
    for s in sets(root).iter().map(|s| s.as_str()).chain(extra.iter().copied()) {
        args.push("--set".into());
        args.push(s.into());
    }
    if let Some(e) = encoder {
        args.push("--encoder".into());
        args.push(e.display().to_string());
    }
    args.push(if resume { "--resume" } else { "--run-dir" }.into());
    args.push(run.display().to_string());
    gp(&args);
}

/// `ghostpoint predict --checkpoint run --input input --out out --device cpu [extra]`.
fn predict(run: &Path, input: &Path, out: &Path, extra: &[&str]) {
    let mut args: Vec<String> = ["predict", "--checkpoint"].map(String::from).to_vec();
    args.push(run.display().to_string());
    args.extend(["--input".to_string(), input.display().to_string(), "--out".into(), out.display().to_string()]);
    args.extend(["--device", "cpu"].into_iter().chain(extra.iter().copied()).map(String::from));
    gp(&args);
}

fn rows(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn finetune_validates_writes_official_files_resumes_and_predicts() {
    let root = common::small_world();
    let base = common::scratch("detect-finetune");
    let (a, b) = (base.join("a"), base.join("b"));
    detect("finetune", &root, &a, &["optim.max_steps=4", "val_every=2", "label_fraction=0.5"], false, None);
    let ra = rows(&a.join("metrics.jsonl"));
    assert_eq!(ra.len(), 4);
    for r in &ra {
        for k in ["loss.total", "loss.heatmap", "loss.bbox", "lr", "grad_norm", "time.encoder_ms", "time.backward_ms"] {
            assert!(r[k].as_f64().is_some_and(f64::is_finite), "{k} in {r}");
        }
    }
    // Validation at step 2 and at the end, with the official metric names.
    let va = rows(&a.join("val.jsonl"));
    assert_eq!(va.iter().map(|r| r["step"].as_u64().unwrap()).collect::<Vec<_>>(), vec![2, 4]);
    for k in ["mAP", "NDS", "car_ap_2m"] {
        assert!(va[1][k].as_f64().is_some_and(|v| (0.0..=1.0).contains(&v)), "{k}: {}", va[1]);
    }
    let summary = json(&a.join("eval/metrics_summary.json"));
    for k in ["mean_ap", "nd_score", "tp_errors", "label_aps", "mean_dist_aps"] {
        assert!(summary.get(k).is_some(), "metrics_summary.json lacks {k}");
    }
    assert!(summary["label_aps"]["car"]["2.0"].is_number());
    assert!(a.join("eval/metrics_details.json").exists());
    let results = json(&a.join("eval/results_nusc.json"));
    assert_eq!(results["results"].as_object().unwrap().len(), 4, "every val sample has an entry");
    assert_eq!(results["meta"]["use_lidar"], true);
    // Label efficiency: round(0.5 · 8) = 4 training keyframes, recorded by token.
    let subset = json(&a.join("label_subset.json"));
    assert_eq!((subset["of"].as_u64(), subset["count"].as_u64()), (Some(8), Some(4)));
    assert_eq!(subset["sample_tokens"].as_array().unwrap().len(), 4);
    let info = json(&a.join("run.json"));
    assert_eq!((info["method"].as_str(), info["protocol"].as_str()), (Some("scratch"), Some("finetune")));
    for (pointer, f) in [("LATEST", "model.safetensors"), ("LATEST", "optim.safetensors"), ("BEST", "model.safetensors")] {
        assert!(common::checkpoint_file(&a, pointer, f).exists(), "{pointer} {f}");
    }

    // Time-sliced: stop after 2 steps, resume to 4: the same losses as the straight run.
    detect("finetune", &root, &b, &["optim.max_steps=4", "val=null", "label_fraction=0.5", "stop_after=2"], false, None);
    assert_eq!(rows(&b.join("metrics.jsonl")).len(), 2);
    detect("finetune", &root, &b, &["optim.max_steps=4", "val=null", "label_fraction=0.5"], true, None);
    let rb = rows(&b.join("metrics.jsonl"));
    assert_eq!(rb.len(), 4);
    for (x, y) in ra.iter().zip(&rb) {
        assert_eq!(x["step"], y["step"]);
        assert_eq!(x["loss.total"], y["loss.total"], "resumed loss differs at step {}", x["step"]);
    }

    // predict: nuScenes results for the val split and an MCAP with points and boxes.
    let out_json = base.join("pred.json");
    predict(&a, &root, &out_json, &["--split", "val"]);
    assert_eq!(json(&out_json)["results"].as_object().unwrap().len(), 4);
    let out_mcap = base.join("pred.mcap");
    predict(&a, &root, &out_mcap, &["--which", "best", "--split", "val"]);
    let f = ghostpoint::data::mcap::read::McapFile::open(&out_mcap).unwrap();
    let topics = f.topics();
    let find = |t: &str| topics.iter().find(|x| x.topic == t).unwrap_or_else(|| panic!("no {t} in {topics:?}"));
    assert_eq!((find("/lidar/points").schema.as_str(), find("/lidar/points").messages), ("foxglove.PointCloud", 4));
    assert_eq!((find("/detections").schema.as_str(), find("/detections").messages), ("foxglove.SceneUpdate", 4));
    // A truncated val keyframe: `--on-bad-scan error` (the default) stops naming its file; `skip`
    // gives it no boxes (its sample still has an entry) and lists it beside the output.
    let broken = base.join("broken");
    common::copy_tree(&root, &broken);
    let src = ghostpoint::data::nuscenes::source::NuScenesSource::open(ghostpoint::data::nuscenes::source::NuScenesView {
        dataroot: broken.clone(),
        version: "v1.0-synth".into(),
        split: "val".into(),
        sweeps: 1,
        point_labels: false,
    })
    .unwrap();
    let file = broken.join(&src.db.lidar_of(src.samples[1]).unwrap().filename);
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() - 7]).unwrap();
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    let out_broken = base.join("broken.json");
    let run_predict = |extra: &[&str]| {
        common::gp()
            .args(["predict", "--checkpoint", &a.display().to_string(), "--input", &broken.display().to_string()])
            .args(["--out", &out_broken.display().to_string(), "--device", "cpu", "--split", "val"])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = run_predict(&[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&name) && err.contains("truncated"), "{err}");
    assert!(!out_broken.exists(), "nothing written on error");
    let out = run_predict(&["--on-bad-scan", "skip"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let results = json(&out_broken)["results"].clone();
    assert_eq!(results.as_object().unwrap().len(), 4);
    assert_eq!(results[src.token(1)].as_array().map(Vec::len), Some(0), "the skipped scan has no boxes");
    let listed = rows(&base.join("broken.json.skipped_scans.jsonl"));
    assert_eq!(listed.len(), 1, "{listed:?}");
    assert_eq!(listed[0]["scan"], src.token(1));
    assert!(listed[0]["error"].as_str().unwrap().contains(&name), "{listed:?}");

    // An unknown output type is refused with a message naming it.
    let bad = common::gp()
        .args(["predict", "--checkpoint", &a.display().to_string(), "--input", &root.display().to_string(), "--out", "x.txt"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("x.txt"), "{}", String::from_utf8_lossy(&bad.stderr));
}

/// The encoder tensors of a run's latest checkpoint, and of a fresh detector loaded with `encoder`.
fn encoder_tensors(run: &Path, encoder: Option<&Path>) -> (Vec<(String, tch::Tensor)>, Vec<(String, tch::Tensor)>) {
    let cfg: DetectConfig = ghostpoint::config::load(Some(&run.join("config.yaml")), &[]).unwrap();
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let det = Detector::new(&vs.root(), &cfg.model).unwrap();
    if let Some(e) = encoder {
        det.load_encoder(&vs, e).unwrap();
    }
    let mut init: Vec<(String, tch::Tensor)> =
        vs.variables().into_iter().filter(|(n, _)| n.starts_with("encoder.")).collect();
    init.sort_by(|x, y| x.0.cmp(&y.0));
    let mut trained: Vec<(String, tch::Tensor)> = tch::Tensor::read_safetensors(common::checkpoint_file(run, "LATEST", "model.safetensors"))
        .unwrap()
        .into_iter()
        .filter(|(n, _)| n.starts_with("encoder."))
        .collect();
    trained.sort_by(|x, y| x.0.cmp(&y.0));
    (init, trained)
}

#[test]
fn probe_freezes_the_encoder_and_finetune_trains_it() {
    let root = common::small_world();
    let base = common::scratch("detect-probe");
    // A "pretrained" encoder: the tiny encoder with seed-7 weights in Pointcept's layout.
    let cfg: DetectConfig =
        ghostpoint::config::load(Some(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml"))), &[]).unwrap();
    tch::manual_seed(7);
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let enc = ghostpoint::nn::ptv3::Ptv3::new(&(vs.root() / "encoder"), cfg.model.encoder.ptv3("test").unwrap()).unwrap();
    let enc_path = base.join("encoder.safetensors");
    enc.save_pointcept(&enc_path).unwrap();

    let (p, f) = (base.join("probe"), base.join("finetune"));
    detect("probe", &root, &p, &["optim.max_steps=2", "val=null"], false, Some(&enc_path));
    detect("finetune", &root, &f, &["optim.max_steps=2", "val=null"], false, Some(&enc_path));
    let info = json(&p.join("run.json"));
    assert_eq!(info["protocol"], "probe");
    assert_eq!(info["method"], "pretrained", "no run.json beside the encoder: generic name");
    let (init, trained) = encoder_tensors(&p, Some(&enc_path));
    assert_eq!(init.len(), trained.len());
    assert!(!init.is_empty());
    for ((n, a), (m, b)) in init.iter().zip(&trained) {
        assert_eq!(n, m);
        assert!(a.equal(b), "probe changed encoder tensor {n}");
    }
    let (init, trained) = encoder_tensors(&f, Some(&enc_path));
    let changed = init.iter().zip(&trained).filter(|((_, a), (_, b))| !a.equal(b)).count();
    assert!(changed > init.len() / 2, "finetune changed only {changed} of {} encoder tensors", init.len());
    // An encoder of another architecture is refused with a message naming the file.
    let wrong = common::gp()
        .args([
            "probe",
            "--config",
            concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml"),
            "--set",
            "model.encoder.enc_channels=[32,64,128,256,512]",
            "--set",
            &format!("train.dataroot={}", root.display()),
            "--set",
            "train.version=v1.0-synth",
            "--set",
            "train.split=train",
            "--set",
            "val=null",
            "--encoder",
            &enc_path.display().to_string(),
            "--run-dir",
            &base.join("wrong").display().to_string(),
        ])
        .output()
        .unwrap();
    assert!(!wrong.status.success());
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(err.contains("encoder.safetensors") && err.contains("shape"), "{err}");
}

/// CenterPoint's own backbone (`model.encoder: {type: spunet}`): `probe` keeps an OpenPCDet-named
/// CNN encoder bit for bit, `finetune` trains it, `predict` reads the run back; a PTv3 encoder file is
/// refused naming the file, and the PTv3-only extent probe names `model.encoder.type`.
#[test]
fn sparse_cnn_backbone_probes_finetunes_and_predicts() {
    let root = common::small_world();
    let base = common::scratch("detect-cnn");
    let cfg: DetectConfig = ghostpoint::config::load(Some(Path::new(TINY_CNN)), &[]).unwrap();
    let ghostpoint::det::config::EncoderConfig::Spunet(cnn) = &cfg.model.encoder else { panic!("{:?}", cfg.model.encoder) };
    tch::manual_seed(7);
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    ghostpoint::nn::spunet::SpUnet::new(&vs.root(), cnn).unwrap();
    let enc_path = base.join("encoder.safetensors");
    ghostpoint::nn::spunet::save_openpcdet(&vs, &enc_path).unwrap();

    let (p, f) = (base.join("probe"), base.join("finetune"));
    detect_with(TINY_CNN, "probe", &root, &p, &["optim.max_steps=2", "val=null"], false, Some(&enc_path));
    detect_with(TINY_CNN, "finetune", &root, &f, &["optim.max_steps=2", "val=null"], false, Some(&enc_path));
    let (init, trained) = encoder_tensors(&p, Some(&enc_path));
    assert!(init.len() > 100 && init.len() == trained.len(), "{} CNN tensors", init.len());
    for ((n, a), (m, b)) in init.iter().zip(&trained) {
        assert_eq!(n, m);
        assert!(a.equal(b), "probe changed encoder tensor {n}");
    }
    let (init, trained) = encoder_tensors(&f, Some(&enc_path));
    let changed = init.iter().zip(&trained).filter(|((_, a), (_, b))| !a.equal(b)).count();
    assert!(changed > init.len() / 2, "finetune changed only {changed} of {} encoder tensors", init.len());

    let out = base.join("results_nusc.json");
    predict(&p, &root, &out, &[]);
    let results = json(&out);
    assert!(results["results"].as_object().map(|r| !r.is_empty()).unwrap_or(false), "{results}");

    // A PTv3 encoder file does not fit the CNN.
    let ptv3 = base.join("ptv3.safetensors");
    let tiny: DetectConfig = ghostpoint::config::load(Some(Path::new(TINY)), &[]).unwrap();
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    ghostpoint::nn::ptv3::Ptv3::new(&(vs.root() / "encoder"), tiny.model.encoder.ptv3("test").unwrap())
        .unwrap()
        .save_pointcept(&ptv3)
        .unwrap();
    let refused = |cmd: &str, enc: &Path, dir: &str| {
        let mut args: Vec<String> = cmd.split(' ').map(String::from).chain(["--config".into(), TINY_CNN.into()]).collect();
        for s in sets(&root).into_iter().chain(["val=null".to_string(), "optim.max_steps=1".into()]) {
            args.extend(["--set".to_string(), s]);
        }
        args.extend(["--encoder".to_string(), enc.display().to_string(), "--run-dir".into(), base.join(dir).display().to_string()]);
        let o = common::gp().args(&args).output().unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let err = refused("probe", &ptv3, "wrong");
    assert!(err.contains("ptv3.safetensors") && err.contains("missing"), "{err}");
    let err = refused("probe --task extent", &enc_path, "extent");
    assert!(err.contains("model.encoder.type") && err.contains("probe --task extent"), "{err}");
}

#[test]
fn waymo_segments_train_validate_and_predict_objects() {
    use ghostpoint::data::synth::{Occlusion, SynthConfig};
    use ghostpoint_synth::{write_waymo_tree, WaymoTreeSpec};
    let base = common::scratch("detect-waymo");
    let sim = SynthConfig { seed: 5, scenes: 2, scene_seconds: 1.0, sweeps_per_keyframe: 2, beams: 32, beam_drop: 0.0, world_version: 1, occlusion: Occlusion::Normal };
    let mut spec = WaymoTreeSpec::new(base.join("tree"), sim);
    spec.frame_rate_hz = 2;
    write_waymo_tree(&spec, &indicatif::ProgressBar::hidden()).unwrap();
    let run = base.join("run");
    let tree = base.join("tree");
    let mut args: Vec<String> =
        vec!["finetune".into(), "--config".into(), concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny-waymo.yaml").into()];
    for s in [
        format!("train.root={}", tree.join("training").display()),
        format!("val.root={}", tree.join("validation").display()),
        "optim.max_steps=1".into(),
        "threads=1".into(),
        "device=cpu".into(),
        "loader.batch_size=1".into(),
        "loader.workers=1".into(),
    ] {
        args.push("--set".into());
        args.push(s);
    }
    args.push("--run-dir".into());
    args.push(run.display().to_string());
    let out = gp(&args);
    assert!(String::from_utf8_lossy(&out.stdout).contains("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"), "Waymo's text layout is printed");
    let v = rows(&run.join("val.jsonl"));
    assert!(v[0]["mAPH_L2"].as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)), "{}", v[0]);
    let m = json(&run.join("eval/waymo_metrics.json"));
    assert!(m["breakdowns"].get("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2").is_some(), "waymo_metrics.json lacks the vehicle L2 breakdown");
    assert!(m["ALL_NS_LEVEL_2"]["mAPH"].is_number());
    assert!(run.join("eval/pred.bin").exists());
    let pred = base.join("pred.bin");
    predict(&run, &tree.join("validation"), &pred, &[]);
    let objs = ghostpoint::data::waymo::objects::read_objects(&pred).unwrap();
    assert!(objs.objects.iter().all(|o| o.context_name.is_some() && o.frame_timestamp_micros.is_some()));
    // Writing nuScenes results from Waymo segments is refused with a reason.
    let bad = common::gp()
        .args(["predict", "--checkpoint", &run.display().to_string(), "--input", &tree.join("validation").display().to_string(), "--out", &base.join("x.json").display().to_string(), "--device", "cpu"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("nuScenes results need a nuScenes input"));
}

/// Bad detection configs exit with 2 and name the key.
#[test]
fn bad_detection_configs_name_the_key() {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml");
    let cases: [(&[&str], &str); 4] = [
        (&["--label-fraction", "0"], "label_fraction"),
        (&["--set", "train={type: mcap, root: /nonexistent, sweeps: 1}"], "MCAP logs carry no box labels"),
        (&["--set", "model.bev_cell=0.7"], "model.bev_cell"),
        (&["--set", "model.head.code_weights=[1, 1]"], "model.head.code_weights"),
    ];
    for (extra, want) in cases {
        let out = common::gp().args(["finetune", "--config", cfg]).args(extra).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(want), "{extra:?}: {err}");
    }
}
