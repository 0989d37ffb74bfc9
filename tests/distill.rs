//! `ghostpoint distill` end to end on the shared small world: a two-step tiny GhostPoint pretraining is
//! the teacher; distillation into the tiny CNN writes typed rows, checkpoints and an OpenPCDet-named
//! encoder that `probe` with `configs/detect/tiny-spunet.yaml` loads; a resumed run continues the
//! bit-identical loss trajectory; wrong teachers and configs are refused naming the file or key.
mod common;
use ghostpoint::records::pretrain::PretrainRow;
use std::path::{Path, PathBuf};

const DISTILL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/distill/tiny.yaml");

fn distill_args(teacher: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> =
        vec!["distill".into(), "--teacher".into(), teacher.display().to_string(), "--config".into(), DISTILL.into()];
    for s in ["threads=1", "device=cpu", "loader.workers=1"].iter().chain(extra) {
        a.extend(["--set".to_string(), s.to_string()]);
    }
    a
}

fn rows(run: &Path) -> Vec<PretrainRow> {
    ghostpoint::records::read_jsonl(&run.join("metrics.jsonl"), "a distillation row").unwrap()
}

fn teacher_run(root: &Path, base: &Path) -> PathBuf {
    let run = base.join("teacher");
    let mut args = common::tiny_pretrain_args(
        root,
        &[
            "optim.max_steps=2".into(),
            "threads=1".into(),
            "device=cpu".into(),
            "loader.batch_size=1".into(),
            "ssl.neighbourhood.max_q=1024".into(),
        ],
    );
    args.extend(["--run-dir".into(), run.display().to_string()]);
    common::gp_ok(&args);
    run
}

/// One `probe` step of the tiny CNN detector on `encoder` (OpenPCDet names) into `run`.
fn probe_cnn(root: &Path, encoder: &Path, run: &Path) {
    let mut p: Vec<String> =
        vec!["probe".into(), "--config".into(), concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny-spunet.yaml").into()];
    for s in [
        format!("train.dataroot={}", root.display()),
        "train.version=v1.0-synth".into(),
        "train.split=train".into(),
        "val=null".into(),
        "optim.max_steps=1".into(),
        "loader.batch_size=1".into(),
        "loader.workers=1".into(),
        "device=cpu".into(),
    ] {
        p.extend(["--set".into(), s]);
    }
    p.extend(["--encoder".into(), encoder.display().to_string(), "--run-dir".into(), run.display().to_string()]);
    common::gp_ok(&p);
}

#[test]
fn distill_trains_the_cnn_resumes_exactly_and_its_encoder_probes() {
    let root = common::small_world();
    let base = common::scratch("distill");
    let teacher = teacher_run(&root, &base);
    // Four steps straight; then a run started from its step-2 checkpoint reproduces steps 3 and 4.
    let (full, part) = (base.join("full"), base.join("part"));
    let mut a = distill_args(&teacher, &["optim.max_steps=4", "checkpoint_every=2"]);
    a.extend(["--run-dir".into(), full.display().to_string()]);
    common::gp_ok(&a);
    let r_full = rows(&full);
    assert_eq!(r_full.len(), 4);
    for r in &r_full {
        let (l, c) = (&r.losses, &r.counts);
        assert!(l.total.is_finite() && l.sem_vis > 0.0 && r.momentum == 0.0, "{r:?}");
        assert!(c.n_vis > 0 && c.n_vis < c.n_o, "V^vis ⊂ V^o: {r:?}");
        assert!(c.top1_agreement.is_some_and(|a| (0.0..=1.0).contains(&a)), "{r:?}");
        assert!((l.total - (l.sem_vis + 0.1 * l.geo_vis)).abs() < 1e-4 && c.q_vis == 0, "L = sem + λ geo, no Q: {r:?}");
    }
    assert!(r_full.iter().any(|r| r.counts.n_instances > 0 && r.losses.geo_vis > 0.0), "GhostPoint teacher: offsets distilled");
    common::copy_checkpoint(&full.join("ckpt/step_2"), &part.join("ckpt/step_2"));
    std::fs::write(part.join("ckpt/LATEST"), "step_2\n").unwrap();
    let mut a = distill_args(&teacher, &["optim.max_steps=4", "checkpoint_every=2"]);
    a.extend(["--resume".into(), part.display().to_string()]);
    common::gp_ok(&a);
    let r_part = rows(&part);
    assert_eq!(r_part.len(), 2);
    for (x, y) in r_full[2..].iter().zip(&r_part) {
        assert_eq!(
            (x.step, x.losses.total, x.grad_norm),
            (y.step, y.losses.total, y.grad_norm),
            "resume continues the same trajectory"
        );
    }
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(full.join("run.json")).unwrap()).unwrap();
    assert_eq!((info["command"].as_str(), info["method"].as_str()), (Some("distill"), Some("distill-ghostpoint")));

    // The exported CNN loads into the tiny CNN detector under probe (1 step).
    let enc = full.join("encoder.safetensors");
    let names: Vec<String> = tch::Tensor::read_safetensors(&enc).unwrap().into_iter().map(|(n, _)| n).collect();
    assert!(
        names.iter().any(|n| n == "conv_input.0.weight")
            && names.iter().all(|n| !n.starts_with("cnn.") && !n.starts_with("sem."))
    );
    probe_cnn(&root, &enc, &base.join("probe"));

    // The encoder file as teacher (its run supplies the heads) gives the same first step.
    let via_file = base.join("via-file");
    let mut a = distill_args(&teacher.join("encoder.safetensors"), &["optim.max_steps=1"]);
    a.extend(["--run-dir".into(), via_file.display().to_string()]);
    common::gp_ok(&a);
    assert_eq!(rows(&via_file)[0].losses.total, r_full[0].losses.total);

    // The predictor-level terms: Q around the teacher's instances, the teacher predictor's targets
    // on Q_unobs, and the step dump `ghostpoint viz dump` reads.
    let pred = base.join("predictor");
    let mut a = distill_args(&teacher, &["optim.max_steps=2", "predictor=true", "dump_every=2"]);
    a.extend(["--run-dir".into(), pred.display().to_string()]);
    common::gp_ok(&a);
    let last = rows(&pred).pop().unwrap();
    assert!(last.counts.q_unobs > 0 && last.counts.q_mask > 0 && last.losses.sem_nvis > 0.0, "{last:?}");
    let dump = tch::Tensor::read_safetensors(pred.join("dumps/step_2.safetensors")).unwrap();
    assert!(dump.iter().any(|(n, _)| n == "view0/q_kind"));
    let pngs = base.join("dump-png");
    common::gp_ok(&[
        "viz",
        "dump",
        &pred.join("dumps/step_2.safetensors").display().to_string(),
        "--out-dir",
        &pngs.display().to_string(),
    ]);
    assert!(std::fs::read_dir(&pngs).unwrap().flatten().any(|e| e.path().extension().is_some_and(|x| x == "png")));
}

#[test]
fn wrong_teachers_and_configs_are_refused_naming_the_file_or_key() {
    let root = common::small_world();
    let base = common::scratch("distill-bad");
    let teacher = teacher_run(&root, &base);
    let fails = |teacher: &Path, extra: &[&str], dir: &str| -> String {
        let mut a = distill_args(teacher, extra);
        a.extend(["--run-dir".into(), base.join(dir).display().to_string()]);
        let o = common::gp_output(&a);
        assert!(!o.status.success(), "{a:?} succeeded");
        assert!(!base.join(dir).join("encoder.safetensors").exists(), "nothing half-written");
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let e = fails(&base.join("nowhere"), &[], "a");
    assert!(e.contains("nowhere") && e.contains("no such teacher"), "{e}");
    // An encoder file away from its run: no heads.
    std::fs::create_dir_all(base.join("lone")).unwrap();
    std::fs::copy(teacher.join("encoder.safetensors"), base.join("lone/encoder.safetensors")).unwrap();
    let e = fails(&base.join("lone/encoder.safetensors"), &[], "b");
    assert!(e.contains("lone") && e.contains("not a pretraining run"), "{e}");
    // A file that is not an encoder, inside the run.
    std::fs::write(teacher.join("notes.safetensors"), b"not a tensor file").unwrap();
    let e = fails(&teacher.join("notes.safetensors"), &[], "c");
    assert!(e.contains("notes.safetensors"), "{e}");
    // A teacher config that does not match its weights.
    let edited = base.join("edited");
    common::copy_tree(&teacher, &edited);
    let cfg = std::fs::read_to_string(edited.join("config.yaml")).unwrap();
    std::fs::write(edited.join("config.yaml"), cfg.replace("head_embed: 64", "head_embed: 32")).unwrap();
    let e = fails(&edited, &[], "d");
    assert!(e.contains("teacher.safetensors"), "{e}");
    // Keys of the distillation config.
    let e = fails(&teacher, &["student.in_channels=4"], "f");
    assert!(e.contains("student.in_channels"), "{e}");
}

/// GhostPoint trained directly on the CNN (`cnn:` in the pretraining config): Q has all three
/// parts, the CNN is exported under OpenPCDet's names, the tiny CNN detector probes it, and it can
/// itself be a distillation teacher.
#[test]
fn ghostpoint_pretrains_the_cnn_directly() {
    let root = common::small_world();
    let base = common::scratch("pretrain-cnn");
    let run = base.join("run");
    let mut args = common::tiny_pretrain_args(
        &root,
        &[
            "optim.max_steps=2".into(),
            "threads=1".into(),
            "device=cpu".into(),
            "loader.batch_size=1".into(),
            "ssl.neighbourhood.max_q=1024".into(),
        ],
    );
    args[2] = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint-cnn.yaml").into();
    args.extend(["--run-dir".into(), run.display().to_string()]);
    common::gp_ok(&args);
    let pre: Vec<ghostpoint::records::pretrain::PretrainRow> =
        ghostpoint::records::read_jsonl(&run.join("metrics.jsonl"), "a pretraining row").unwrap();
    assert_eq!(pre.len(), 2);
    let last = &pre[1];
    assert!(last.losses.total.is_finite() && last.losses.sem_vis > 0.0, "{last:?}");
    assert!(last.counts.q_vis > 0 && last.counts.q_mask > 0 && last.counts.q_unobs > 0, "{:?}", last.counts);
    let enc = run.join("encoder.safetensors");
    let names: Vec<String> = tch::Tensor::read_safetensors(&enc).unwrap().into_iter().map(|(n, _)| n).collect();
    assert!(names.iter().any(|n| n == "conv4.0.0.weight") && names.iter().all(|n| !n.starts_with("encoder.")), "{names:?}");
    probe_cnn(&root, &enc, &base.join("probe"));
    // Reports name the rows by these: the pretraining run and the probe on its encoder.
    for (dir, want) in [(run.clone(), "ghostpoint-cnn"), (base.join("probe"), "ghostpoint-cnn")] {
        let info: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap();
        assert_eq!(info["method"].as_str(), Some(want), "{}", dir.display());
    }
    let d = base.join("distill");
    let mut a = distill_args(&enc, &["optim.max_steps=1"]);
    a.extend(["--run-dir".into(), d.display().to_string()]);
    common::gp_ok(&a);
    assert!(rows(&d)[0].losses.total.is_finite());
}
