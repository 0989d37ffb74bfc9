//! Fault tests: a micro pretraining run (tiny model, one libtorch thread, a checkpoint every step)
//! killed with SIGKILL at scripted points — while it starts, during steps and during checkpoint
//! writes — always resumes from a valid checkpoint and ends with weights and metrics rows
//! (`time.*` aside) bit-identical to an uninterrupted run; SIGINT / SIGTERM stop it with 130 / 143,
//! a checkpoint and a message saying how to resume; run directories refuse reuse without `--resume`;
//! a corrupted dataset errors naming the file or, under `skip`, finishes listing the bad scans.
mod common;
use ghostpoint::train::ckpt;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const STEPS: u64 = 4;

fn args(root: &Path, run: &Path, resume: bool) -> Vec<String> {
    let sets: Vec<String> = vec![
        "ssl.method=dos".into(),
        "ssl.neighbourhood.max_q=256".into(),
        // 0.25 m voxels (1 m loss cells): a ~2 s step on the shared CPU.
        "model.grid_size=0.25".into(),
        "threads=1".into(),
        "device=cpu".into(),
        "loader.batch_size=1".into(),
        "loader.workers=1".into(),
        format!("optim.max_steps={STEPS}"),
        "checkpoint_every=1".into(),
    ];
    let mut a = common::tiny_pretrain_args(root, &sets);
    a.push(if resume { "--resume" } else { "--run-dir" }.into());
    a.push(run.display().to_string());
    a
}

fn spawn(root: &Path, run: &Path, resume: bool, stderr: Stdio) -> Child {
    common::gp()
        .args(args(root, run, resume))
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap()
}

fn finish(root: &Path, run: &Path, resume: bool) -> String {
    let out = spawn(root, run, resume, Stdio::piped()).wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    err
}

/// Metrics rows without their timings.
fn rows(run: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap_or_default();
    text.lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().retain(|k, _| !k.starts_with("time."));
            v
        })
        .collect()
}

fn tensors(path: &Path) -> Vec<(String, tch::Tensor)> {
    let mut t = tch::Tensor::read_safetensors(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    t.sort_by(|a, b| a.0.cmp(&b.0));
    t
}

fn assert_same_tensors(a: &Path, b: &Path) {
    let (ta, tb) = (tensors(a), tensors(b));
    assert_eq!(ta.len(), tb.len(), "{}", a.display());
    for ((na, xa), (nb, xb)) in ta.iter().zip(&tb) {
        assert_eq!(na, nb);
        assert!(xa.equal(xb), "{na} differs between {} and {}", a.display(), b.display());
    }
}

/// About start-up plus one step of a finished run, in seconds, from the files' times: `run.json` is
/// written at start-up, a step's manifest after the step (a step's time plus 1.5 s of start-up).
fn span_to_first_row(run: &Path) -> f64 {
    let t = |p: PathBuf| std::fs::metadata(p).unwrap().modified().unwrap();
    let last_ckpt = t(run.join(format!("ckpt/step_{STEPS}/manifest.json")));
    last_ckpt.duration_since(t(run.join("run.json"))).unwrap().as_secs_f64() / STEPS as f64 + 1.5
}

/// Whether process `pid` is writing a checkpoint right now (its temporary step directory exists).
fn writing_checkpoint(run: &Path, pid: u32) -> bool {
    let tag = format!(".{pid}.tmp");
    std::fs::read_dir(run.join("ckpt"))
        .map(|rd| {
            rd.flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with(".step_") && e.file_name().to_string_lossy().ends_with(&tag))
        })
        .unwrap_or(false)
}

/// Whether a kill left a torn write behind (a temporary step directory or pointer file).
fn torn_write(run: &Path) -> bool {
    std::fs::read_dir(run.join("ckpt"))
        .map(|rd| rd.flatten().any(|e| e.file_name().to_string_lossy().ends_with(".tmp")))
        .unwrap_or(false)
}

fn latest_step(run: &Path) -> Option<u64> {
    let found =
        ckpt::find(&run.join("ckpt"), ckpt::LATEST, None).unwrap_or_else(|e| panic!("no valid checkpoint after a kill: {e}"))?;
    assert!(found.validated);
    let state: serde_json::Value = serde_json::from_slice(&std::fs::read(found.dir.join("state.json")).unwrap()).unwrap();
    state["step"].as_u64()
}

fn wait_for_rows(run: &Path, n: usize, limit: Duration) {
    let t0 = Instant::now();
    while rows(run).len() < n {
        assert!(t0.elapsed() < limit, "no progress in {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn killed_at_scripted_points_resumes_bit_identically() {
    let root = common::small_world();
    let base = common::scratch("faults-kill");
    let (reference, killed) = (base.join("reference"), base.join("killed"));
    finish(&root, &reference, false);
    let want = rows(&reference);
    assert_eq!(want.len() as u64, STEPS);

    // Scripted kill points. Two of three tries are killed after a fixed delay spread over start-up
    // and the first step (data loading, checkpoint loading, forward, backward); every third is killed
    // while it writes a checkpoint: as soon as its temporary step directory `.step_N.<pid>.tmp`
    // appears, plus 0–240 ms. Tries go on until 20 processes have been killed.
    std::fs::create_dir_all(&killed).unwrap();
    let first_step = span_to_first_row(&reference);
    let (mut kills, mut in_ckpt, mut tries, mut progress) = (0, 0, 0u64, vec![]);
    while kills < 20 && tries < 60 {
        let i = tries;
        tries += 1;
        let log_path = base.join("child.log");
        let mut child = spawn(&root, &killed, true, Stdio::from(std::fs::File::create(&log_path).unwrap()));
        let pid = child.id();
        let during_ckpt = i % 3 == 2 && latest_step(&killed).unwrap_or(0) < STEPS;
        if during_ckpt {
            let t0 = Instant::now();
            while !writing_checkpoint(&killed, pid)
                && child.try_wait().unwrap().is_none()
                && t0.elapsed() < Duration::from_secs(90)
            {
                std::thread::sleep(Duration::from_millis(2));
            }
            std::thread::sleep(Duration::from_millis((i * 40) % 280));
        } else {
            let frac = ((i * 7) % 20) as f64 / 20.0;
            std::thread::sleep(Duration::from_secs_f64(0.1 + frac * first_step));
        }
        let status = child.try_wait().unwrap();
        if let Some(st) = status {
            assert!(st.success(), "try {i} failed: {}", std::fs::read_to_string(&log_path).unwrap_or_default());
        }
        let done = status.is_some();
        if !done {
            in_ckpt += writing_checkpoint(&killed, pid) as usize;
            child.kill().unwrap();
            kills += 1;
        }
        let _ = child.wait();
        // After every kill the checkpoint LATEST resolves to is valid (or there is none yet).
        progress.push(latest_step(&killed).unwrap_or(0));
    }
    assert!(kills >= 20, "only {kills} kills in {tries} tries ({progress:?})");
    assert!(in_ckpt >= 3, "only {in_ckpt} kills landed in a checkpoint write ({progress:?})");
    eprintln!("{kills} SIGKILLs in {tries} tries survived, {in_ckpt} during checkpoint writes; step after each: {progress:?}");

    finish(&root, &killed, true);
    assert_eq!(rows(&killed), want, "metrics rows differ from the uninterrupted run");
    for f in ["model.safetensors", "teacher.safetensors", "optim.safetensors"] {
        assert_same_tensors(&reference.join(format!("ckpt/step_{STEPS}/{f}")), &killed.join(format!("ckpt/step_{STEPS}/{f}")));
    }
    assert_same_tensors(&reference.join("encoder.safetensors"), &killed.join("encoder.safetensors"));
    let _ = std::fs::remove_dir_all(&base);
}

/// SIGINT, then SIGTERM, each after a step: exit 130 / 143 with a message naming `--resume`, a valid
/// checkpoint at the last logged step, no temporaries; the resumed run then finishes all steps once.
#[test]
fn sigint_and_sigterm_checkpoint_and_say_how_to_resume() {
    let root = common::small_world();
    let dir = common::scratch("faults-signals");
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    for (sig, code, name) in [(libc::SIGINT, 130, "SIGINT"), (libc::SIGTERM, 143, "SIGTERM")] {
        let before = rows(&run).len();
        let child = spawn(&root, &run, true, Stdio::piped());
        wait_for_rows(&run, before + 1, Duration::from_secs(120));
        // SAFETY: signalling our own child by its pid.
        unsafe {
            libc::kill(child.id() as i32, sig);
        }
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(code), "{err}");
        assert!(err.contains(name) && err.contains(&format!("--resume {}", run.display())), "{err}");
        let last = rows(&run).last().unwrap()["step"].as_u64().unwrap();
        assert!(last < STEPS, "stopped at {last}");
        assert_eq!(latest_step(&run), Some(last));
        assert!(!torn_write(&run));
    }
    finish(&root, &run, true);
    let steps: Vec<u64> = rows(&run).iter().map(|r| r["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, (1..=STEPS).collect::<Vec<_>>());
    let _ = std::fs::remove_dir_all(run.parent().unwrap());
}

#[test]
fn run_directories_refuse_reuse_and_changed_configs() {
    let root = common::small_world();
    let base = common::scratch("faults-rundir");
    let run: PathBuf = base.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("notes.txt"), "mine").unwrap();
    // A non-empty directory without --resume: refused (exit 2), nothing touched.
    let out = common::gp().args(args(&root, &run, false)).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("not empty") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read_to_string(run.join("notes.txt")).unwrap(), "mine");
    // Resume with a changed seed: refused before anything is written.
    let mut a = args(&root, &run, true);
    std::fs::remove_file(run.join("notes.txt")).unwrap();
    finish(&root, &run, false);
    let config = std::fs::read(run.join("config.yaml")).unwrap();
    let metrics = std::fs::read(run.join("metrics.jsonl")).unwrap();
    a.splice(3..3, ["--set".to_string(), "seed=5".to_string()]);
    let out = common::gp().args(&a).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("seed") && err.contains("config.yaml"), "{err}");
    assert_eq!(std::fs::read(run.join("config.yaml")).unwrap(), config);
    assert_eq!(std::fs::read(run.join("metrics.jsonl")).unwrap(), metrics);
    let _ = std::fs::remove_dir_all(&base);
}

/// A copy of the small world with the keyframes of scans 0–4 (in source order) truncated, empty,
/// all-NaN, all-1e30 and missing; returns the tree and those five file names.
/// The scratch guard (the world lives as long as it), the world's root and the corrupted files.
fn corrupted_world(name: &str) -> (common::Scratch, PathBuf, Vec<String>) {
    use ghostpoint::data::nuscenes::source::{NuScenesSource, NuScenesView};
    use ghostpoint::data::source::ScanSource;
    let dir = common::scratch(name);
    let root = dir.join("w");
    common::copy_tree(&common::small_world(), &root);
    let view = NuScenesView {
        dataroot: root.clone(),
        version: "v1.0-synth".into(),
        split: "train".into(),
        sweeps: 1,
        point_labels: false,
    };
    let src = NuScenesSource::open(view).unwrap();
    assert!(src.len() >= 8, "{}", src.len());
    let files: Vec<PathBuf> = (0..5).map(|i| root.join(&src.db.lidar_of(src.samples[i]).unwrap().filename)).collect();
    let bytes = std::fs::read(&files[0]).unwrap();
    std::fs::write(&files[0], &bytes[..bytes.len() - 9]).unwrap();
    std::fs::write(&files[1], b"").unwrap();
    // Same row counts, so the lidarseg labels still line up.
    for (f, p) in [(&files[2], [f32::NAN, 0.0, 0.0, 1.0, 0.0]), (&files[3], [1e30, 2.0, 0.0, 1.0, 0.0])] {
        let n = std::fs::metadata(f).unwrap().len() as usize / 20;
        std::fs::write(f, ghostpoint::data::pcd::encode(&vec![p; n])).unwrap();
    }
    std::fs::remove_file(&files[4]).unwrap();
    (dir, root, files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect())
}

fn pretrain_on(root: &Path, run: &Path, policy: &str) -> std::process::Output {
    let sets: Vec<String> = [
        "ssl.method=dos",
        "ssl.neighbourhood.max_q=256",
        "model.grid_size=0.25",
        "threads=1",
        "device=cpu",
        "loader.batch_size=1",
        "loader.shuffle=false",
        "optim.max_steps=1",
    ]
    .map(String::from)
    .to_vec();
    let mut a = common::tiny_pretrain_args(root, &sets);
    a.extend(["--on-bad-scan".into(), policy.into(), "--run-dir".into(), run.display().to_string()]);
    common::gp().args(a).output().unwrap()
}

/// `--on-bad-scan error` stops at the first bad scan naming its file (exit 1); `skip` trains on the
/// rest and lists the five bad ones, each with its file and what was wrong. Before, an empty scan
/// aborted pretraining and a 1e30 point panicked a loader worker (a hang).
#[test]
fn corrupted_dataset_errors_name_the_file_and_skip_lists_them() {
    let (_world, root, files) = corrupted_world("faults-corrupt");
    let base = common::scratch("faults-corrupt-runs");
    let out = pretrain_on(&root, &base.join("error"), "error");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&files[0]) && err.contains("truncated"), "{err}");

    let out = pretrain_on(&root, &base.join("skip"), "skip");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let listed: Vec<serde_json::Value> = std::fs::read_to_string(base.join("skip/skipped_scans.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(listed.len(), 5, "{listed:?}");
    // The empty file no longer matches its lidarseg labels; the all-NaN / all-1e30 ones lose every
    // point to the finite / range filter and are empty scans.
    // Workers finish in any order, so the rows are matched by content, not position.
    let why = ["truncated", "lidarseg labels for a keyframe of 0 points", "empty scan", "empty scan", "No such file"];
    let errors: Vec<&str> = listed.iter().map(|r| r["error"].as_str().unwrap()).collect();
    assert!(listed.iter().all(|r| r["step"] == 1), "{listed:?}");
    for (i, reason) in why.iter().enumerate() {
        let n_want = why.iter().filter(|w| *w == reason).count();
        let hits: Vec<&&str> = errors.iter().filter(|e| e.contains(reason)).collect();
        assert_eq!(hits.len(), n_want, "{reason}: {errors:?}");
        // Each error names its file, the empty scans (found after reading) too.
        assert!(errors.iter().any(|e| e.contains(reason) && e.contains(&files[i])), "{reason} names {}: {errors:?}", files[i]);
    }
    assert_eq!(rows(&base.join("skip")).len(), 1);
    let _ = std::fs::remove_dir_all(&base);
}

/// `pretrain` on `data` (a YAML data-source mapping) under `--on-bad-scan policy`: one step of one
/// batch of `batch` scans (every scan of the source, so the bad ones are all loaded before the run
/// ends, whatever the prefetch timing).
fn pretrain_source(data: &str, run: &Path, policy: &str, batch: usize) -> std::process::Output {
    let mut a: Vec<String> = vec![
        "pretrain".into(),
        "--config".into(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint.yaml").into(),
    ];
    for s in [&format!("data={data}"), "ssl.method=dos", "ssl.neighbourhood.max_q=256", "threads=1", "device=cpu"]
        .into_iter()
        .chain(["loader.shuffle=false", "optim.max_steps=1", "checkpoint_every=0"])
    {
        a.extend(["--set".into(), s.to_string()]);
    }
    a.extend(["--set".into(), format!("loader.batch_size={batch}")]);
    a.extend(["--on-bad-scan".into(), policy.into(), "--run-dir".into(), run.display().to_string()]);
    common::gp().args(a).output().unwrap()
}

fn skipped(run: &Path) -> Vec<String> {
    std::fs::read_to_string(run.join("skipped_scans.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["error"].as_str().unwrap().to_string())
        .collect()
}

/// A Waymo segment with a corrupted record (payload CRC) and a cut-off last record: `error` stops at
/// the open naming the segment; `skip` trains on the good record and lists both bad ones. Before, the
/// cut-off record failed the open whatever the policy.
#[test]
fn waymo_segment_with_bad_records_errors_or_is_skipped() {
    use ghostpoint::data::synth::{Occlusion, SynthConfig};
    use ghostpoint::data::waymo::tfrecord;
    use ghostpoint_synth::{write_waymo_tree, WaymoTreeSpec};
    let base = common::scratch("faults-waymo");
    let sim =
        SynthConfig { seed: 7, scenes: 1, scene_seconds: 1.5, sweeps_per_keyframe: 0, beams: 32, beam_drop: 0.0, world_version: 1, occlusion: Occlusion::Normal };
    let mut spec = WaymoTreeSpec::new(base.join("tree"), sim);
    spec.frame_rate_hz = 2;
    spec.top.columns /= 4;
    write_waymo_tree(&spec, &indicatif::ProgressBar::hidden()).unwrap();
    let dir = base.join("tree/training");
    let seg = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).find(|p| p.extension().is_some_and(|e| e == "tfrecord")).unwrap();
    let records = tfrecord::scan_index(&seg).unwrap();
    assert!(records.len() >= 3, "{}", records.len());
    let mut bytes = std::fs::read(&seg).unwrap();
    // Record 0: one payload byte flipped (12-byte header, then the payload).
    let r0 = records[0];
    bytes[(r0.offset + 12 + r0.len / 2) as usize] ^= 0x55;
    // Record 2 and later: cut off in the middle of record 2's payload.
    bytes.truncate((records[2].offset + 12 + records[2].len / 2) as usize);
    std::fs::write(&seg, &bytes).unwrap();
    let name = seg.file_name().unwrap().to_string_lossy().into_owned();
    let data = format!("{{type: waymo, root: {}, sweeps: 1, every: 1}}", dir.display());

    let out = pretrain_source(&data, &base.join("error"), "error", 3);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&name) && err.contains("truncated"), "{err}");

    // Records 0 (bad), 1 and the lost rest: one batch of three.
    let out = pretrain_source(&data, &base.join("skip"), "skip", 3);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let errors = skipped(&base.join("skip"));
    assert_eq!(errors.len(), 2, "{errors:?}");
    assert!(errors.iter().any(|e| e.contains(&format!("{name}#0")) && e.contains("CRC")), "{errors:?}");
    assert!(errors.iter().any(|e| e.contains(&format!("{name}#2")) && e.contains("records from 2 on are lost") && e.contains("truncated")), "{errors:?}");
    assert_eq!(rows(&base.join("skip")).len(), 1);
    let _ = std::fs::remove_dir_all(&base);
}

/// A folder of two MCAP logs, the second cut off in the middle of its data: `error` stops at the open
/// naming it; `skip` trains on the rest and lists the lost part of the cut-off log. Before, the cut-off
/// log failed the open whatever the policy.
#[test]
fn mcap_log_cut_off_errors_or_is_skipped() {
    use ghostpoint::data::mcap::McapSceneWriter;
    use ghostpoint::data::nuscenes::source::{NuScenesSource, NuScenesView};
    use ghostpoint::data::source::ScanSource;
    let view = NuScenesView { dataroot: common::small_world(), version: "v1.0-synth".into(), split: "train".into(), sweeps: 1, point_labels: false };
    let src = NuScenesSource::open(view).unwrap();
    let base = common::scratch("faults-mcap");
    let dir = base.join("logs");
    for (f, scans) in [("a.mcap", 0..2), ("b.mcap", 2..4)] {
        let mut w = McapSceneWriter::create(dir.join(f)).unwrap();
        for i in scans {
            w.write_point_cloud("/lidar/points", "lidar_top", 1_000_000_000 + i as u64 * 500_000_000, &src.load(i).unwrap().points).unwrap();
        }
        w.finish().unwrap();
    }
    let b = dir.join("b.mcap");
    let bytes = std::fs::read(&b).unwrap();
    std::fs::write(&b, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let data = format!("{{type: mcap, root: {}, topic: /lidar/points, sweeps: 1}}", dir.display());

    let out = pretrain_source(&data, &base.join("error"), "error", 4);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("b.mcap"), "{err}");

    // At most a#0, a#1, b#0 and b's lost rest: one batch of four.
    let out = pretrain_source(&data, &base.join("skip"), "skip", 4);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let errors = skipped(&base.join("skip"));
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(errors[0].contains("b.mcap#rest") && errors[0].contains("the rest of the file is lost"), "{errors:?}");
    assert_eq!(rows(&base.join("skip")).len(), 1);
    let _ = std::fs::remove_dir_all(&base);
}
