//! Pretraining reads any loader: a Waymo v1 segment folder (the synthetic world written by
//! `write_waymo_tree`) and a folder of MCAP files (`McapSceneWriter`, scans of the shared small
//! world). Two tiny GhostPoint steps each, every term on: finite losses, metrics rows, the encoder
//! exported.
mod common;
use ghostpoint::data::source::ScanSource;
use std::path::Path;

fn pretrain(run: &Path, data: &str) {
    let mut args: Vec<String> = vec![
        "pretrain".into(),
        "--config".into(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint.yaml").into(),
    ];
    for s in [
        format!("data={data}"),
        "ssl.neighbourhood.max_q=1024".into(),
        "ssl.warmup=none".into(),
        "threads=1".into(),
        "device=cpu".into(),
        "loader.batch_size=1".into(),
        "optim.max_steps=2".into(),
        "checkpoint_every=0".into(),
    ] {
        args.push("--set".into());
        args.push(s);
    }
    args.push("--run-dir".into());
    args.push(run.display().to_string());
    let out = common::gp().args(&args).output().unwrap();
    assert!(out.status.success(), "{args:?}\n{}", String::from_utf8_lossy(&out.stderr));
}

fn check_run(run: &Path) {
    let rows: Vec<serde_json::Value> =
        std::fs::read_to_string(run.join("metrics.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 2);
    for r in &rows {
        for k in ["loss.total", "loss.sem_vis", "loss.geo_vis", "loss.sem_nvis", "loss.geo_nvis"] {
            let v = r[k].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite(), "{k} = {v}: {r}");
        }
        assert!(r["loss.sem_vis"].as_f64().unwrap() > 0.0, "{r}");
    }
    // Every term ran on at least one of the two steps.
    assert!(rows.iter().any(|r| r["q.unobs"].as_u64().unwrap() > 0 && r["loss.sem_nvis"].as_f64().unwrap() > 0.0), "{rows:?}");
    assert!(run.join("encoder.safetensors").exists());
    let names = tch::Tensor::read_safetensors(run.join("encoder.safetensors")).unwrap();
    assert!(names.iter().any(|(n, _)| n.starts_with("embedding.stem")));
}

#[test]
fn pretrains_from_a_waymo_segment_folder() {
    use ghostpoint::data::synth::{Occlusion, SynthConfig};
    use ghostpoint_synth::{write_waymo_tree, WaymoTreeSpec};
    let base = common::scratch("pretrain-waymo");
    let sim = SynthConfig {
        seed: 5,
        scenes: 1,
        scene_seconds: 1.0,
        sweeps_per_keyframe: 2,
        beams: 32,
        beam_drop: 0.0,
        occlusion: Occlusion::Normal,
        world_version: 1,
    };
    // Keyframes only (2 Hz) and a quarter of the TOP laser's columns keep the segment small.
    let mut spec = WaymoTreeSpec::new(base.join("tree"), sim);
    spec.frame_rate_hz = 2;
    spec.top.columns /= 4;
    write_waymo_tree(&spec, &indicatif::ProgressBar::hidden()).unwrap();
    let root = base.join("tree/training");
    let run = base.join("run");
    pretrain(&run, &format!("{{type: waymo, root: {}, sweeps: 1, every: 1}}", root.display()));
    check_run(&run);
    let info = std::fs::read_to_string(run.join("run.json")).unwrap();
    assert!(info.to_lowercase().contains("waymo"), "{info}");
}

#[test]
fn pretrains_from_an_mcap_folder() {
    use ghostpoint::data::mcap::McapSceneWriter;
    let world = common::small_world();
    let src = ghostpoint::data::nuscenes::source::NuScenesSource::open(ghostpoint::data::nuscenes::source::NuScenesView {
        dataroot: world,
        version: "v1.0-synth".into(),
        split: "train".into(),
        sweeps: 1,
        point_labels: false,
    })
    .unwrap();
    let base = common::scratch("pretrain-mcap");
    let dir = base.join("mcap");
    // Two files (two scans, then one), foxglove.PointCloud on one topic.
    for (f, scans) in [("a.mcap", 0..2), ("b.mcap", 2..3)] {
        let mut w = McapSceneWriter::create(dir.join(f)).unwrap();
        for i in scans {
            let scan = src.load(i).unwrap();
            w.write_point_cloud("/lidar/points", "lidar_top", 1_000_000_000 + i as u64 * 500_000_000, &scan.points).unwrap();
        }
        w.finish().unwrap();
    }
    let run = base.join("run");
    pretrain(&run, &format!("{{type: mcap, root: {}, topic: /lidar/points, sweeps: 1}}", dir.display()));
    check_run(&run);
}
