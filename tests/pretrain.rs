//! Pretraining end to end on the shared small world with the tiny model: every method runs and moves
//! its losses, GhostPoint's Q has all three parts, the encoder is exported, and a resumed run continues
//! the bit-identical loss trajectory (2N steps vs N + resume + N, one libtorch thread).
mod common;
use std::path::Path;

fn pretrain(root: &Path, run: &Path, extra: &[&str], resume: bool) {
    let mut args: Vec<String> = vec![
        "pretrain".into(),
        "--config".into(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint.yaml").into(),
    ];
    let sets = [
        format!("data.dataroot={}", root.display()),
        "data.version=v1.0-synth".into(),
        "data.split=train".into(),
        "ssl.neighbourhood.max_q=1024".into(),
        "threads=1".into(),
        "device=cpu".into(),
        "loader.batch_size=1".into(),
    ];
    for s in sets.iter().map(|s| s.as_str()).chain(extra.iter().copied()) {
        args.push("--set".into());
        args.push(s.into());
    }
    if resume {
        args.push("--resume".into());
    } else {
        args.push("--run-dir".into());
    }
    args.push(run.display().to_string());
    let out = common::gp().args(&args).output().unwrap();
    assert!(out.status.success(), "{args:?}\n{}", String::from_utf8_lossy(&out.stderr));
}

fn rows(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn ghostpoint_runs_resumes_bit_identically_and_exports_the_encoder() {
    let root = common::small_world();
    let base = common::scratch("pretrain-resume");
    let (a, b) = (base.join("a"), base.join("b"));
    pretrain(&root, &a, &["optim.max_steps=4", "checkpoint_every=2", "dump_every=2"], false);
    let ra = rows(&a);
    // Hallucination quality against the synthetic ground truth, and the step dumps.
    let f = ra[3]["halluc.unobs_in_box"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&f), "{}", ra[3]);
    assert!(ra[3]["halluc.objects"].as_u64().is_some());
    let dump = tch::Tensor::read_safetensors(a.join("dumps/step_2.safetensors")).unwrap();
    let names: Vec<&str> = dump.iter().map(|(n, _)| n.as_str()).collect();
    for k in ["view0/points", "view0/visible", "view0/instance", "view0/q_kind", "view0/q_pred_offset", "view0/teacher_feat"] {
        assert!(names.contains(&k), "dump lacks {k}: {names:?}");
    }
    assert_eq!(ra.len(), 4);
    for key in [
        "loss.total",
        "loss.sem_vis",
        "loss.geo_vis",
        "loss.sem_nvis",
        "loss.geo_nvis",
        "q.vis",
        "q.mask",
        "q.unobs",
        "n_instances",
        "sinkhorn_err",
        "time.load_ms",
        "time.teacher_ms",
        "time.student_ms",
        "time.cluster_ms",
        "time.sample_ms",
        "time.predictor_ms",
        "time.backward_ms",
        "lr",
        "momentum",
        "phase",
    ] {
        assert!(ra[3].get(key).is_some(), "metrics row lacks {key}");
    }
    let last = &ra[3];
    assert!(
        last["q.vis"].as_u64().unwrap() > 0 && last["q.mask"].as_u64().unwrap() > 0 && last["q.unobs"].as_u64().unwrap() > 0,
        "{last}"
    );
    assert!(last["n_instances"].as_u64().unwrap() > 0);
    assert!(a.join("encoder.safetensors").exists() && a.join("ckpt/step_4/state.json").exists());
    assert_eq!(std::fs::read_to_string(a.join("ckpt/LATEST")).unwrap(), "step_4\n");
    assert!(ghostpoint::train::ckpt::validate(&a.join("ckpt/step_2")).unwrap());
    // Resume: b starts from a's step-2 checkpoint and must reproduce a's steps 3 and 4 exactly. A
    // corrupted step_3 beside it (newer, and named by LATEST) is refused and step_2 used instead.
    common::copy_checkpoint(&a.join("ckpt/step_2"), &b.join("ckpt/step_2"));
    common::copy_checkpoint(&a.join("ckpt/step_2"), &b.join("ckpt/step_3"));
    let torn = b.join("ckpt/step_3/model.safetensors");
    let len = std::fs::metadata(&torn).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(&torn).unwrap().set_len(len / 2).unwrap();
    std::fs::write(b.join("ckpt/LATEST"), "step_3\n").unwrap();
    pretrain(&root, &b, &["optim.max_steps=4", "checkpoint_every=2"], true);
    let rb = rows(&b);
    assert_eq!(rb.len(), 2);
    for (x, y) in ra[2..].iter().zip(&rb) {
        assert_eq!(x["step"], y["step"]);
        assert_eq!(x["loss.total"], y["loss.total"], "resumed loss differs at step {}", x["step"]);
        assert_eq!(x["loss.geo_nvis"], y["loss.geo_nvis"]);
    }
    // The exported encoder uses Pointcept's names.
    let names = tch::Tensor::read_safetensors(a.join("encoder.safetensors")).unwrap();
    assert!(
        names.iter().any(|(n, _)| n.starts_with("embedding.stem")),
        "{:?}",
        names.iter().take(3).map(|x| &x.0).collect::<Vec<_>>()
    );
}

/// DOS and PointINS as published: their same-view and cross-view terms (½ each), PointINS' offsets on
/// its own schedule (off for the first 10 %, never detached); no predictor terms.
#[test]
fn dos_and_pointins_train_their_terms_only() {
    let root = common::small_world();
    let base = common::scratch("pretrain-methods");
    for (m, geo) in [("dos", false), ("pointins", true)] {
        let run = base.join(m);
        // 10 steps: PointINS' offsets start at step round(0.1 · 10) = 1.
        pretrain(&root, &run, &[&format!("ssl.method={m}"), "optim.epochs=2", "optim.max_steps=10", "checkpoint_every=0"], false);
        let r = rows(&run);
        assert_eq!(r.len(), 10);
        assert!(r[0]["loss.sem_vis"].as_f64().unwrap() > 0.0);
        assert_eq!(r[0]["loss.geo_vis"].as_f64().unwrap(), 0.0, "{m}: offsets are off in the first 10 %");
        for row in &r {
            let (sv, sc) = (row["loss.sem_vis"].as_f64().unwrap(), row["loss.sem_cross"].as_f64().unwrap());
            assert!(sc > 0.0 && row["cross_matched"].as_u64().unwrap() > 0, "{m}: {row}");
            let offsets_on = geo && row["step"].as_u64().unwrap() >= 2;
            assert_eq!(row["loss.geo_cross"].is_number(), offsets_on, "{m}: {row}");
            assert_eq!(row["loss.sem_nvis"].as_f64().unwrap(), 0.0);
            assert_eq!(row["q.unobs"].as_u64().unwrap(), 0);
            assert_ne!(row["phase"], "detached", "{m}: no detached stage");
            // L = ½ (sem_vis + sem_cross) + λ ½ (geo_vis + geo_cross).
            let geo_sum = row["loss.geo_vis"].as_f64().unwrap() + row["loss.geo_cross"].as_f64().unwrap_or(0.0);
            let want = 0.5 * (sv + sc) + if geo { 0.25 * 0.5 * geo_sum } else { 0.0 };
            let total = row["loss.total"].as_f64().unwrap();
            assert!((total - want).abs() < 1e-4 * want.abs().max(1.0), "{m}: total {total} vs {want}: {row}");
        }
        assert_eq!(r[1]["loss.geo_vis"].as_f64().unwrap() > 0.0, geo, "{m}: {}", r[1]);
        assert_ne!(r[0]["loss.sem_vis"], r[1]["loss.sem_vis"]);
    }
}

/// GhostPoint distils within one view (no cross-view keys); the "no hallucination" row runs the
/// predictor on Q_vis ∪ Q_mask only.
#[test]
fn ghostpoint_rows_are_same_view_and_no_hallucination_drops_q_unobs() {
    let root = common::small_world();
    let base = common::scratch("pretrain-variants");
    let run = base.join("nohal");
    pretrain(
        &root,
        &run,
        &["ssl.variant=no_hallucination", "ssl.warmup=one_stage", "ssl.warmup_geo=0", "optim.max_steps=2", "checkpoint_every=0"],
        false,
    );
    for row in rows(&run) {
        assert!(row.get("loss.sem_cross").is_none() && row.get("loss.geo_cross").is_none(), "{row}");
        assert_eq!(row["q.unobs"].as_u64().unwrap(), 0, "{row}");
        assert!(row["q.mask"].as_u64().unwrap() > 0 && row["loss.sem_nvis"].as_f64().unwrap() > 0.0, "{row}");
        // The spec checks are logged.
        assert!(row["mean_pit_magnitude"].as_f64().unwrap() > 0.0, "{row}");
    }
}

/// The loss grid follows the model: with one up-cast step fewer the loss cell is 0.4 m, so the
/// paper's 1 m mask is refused by name, and a 0.8 m mask trains.
#[test]
fn another_upcast_level_trains_or_is_refused() {
    let root = common::small_world();
    let base = common::scratch("pretrain-grid");
    let up1 = "model.mode={type: encoder-only, up_cast_level: 1}";
    let out = common::gp()
        .args([
            "pretrain",
            "--config",
            concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint.yaml"),
            "--set",
            up1,
        ])
        .arg("--run-dir")
        .arg(base.join("refused"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("ssl.mask_size") && err.contains("0.4 m loss voxel"), "{err}");
    let run = base.join("up1");
    pretrain(&root, &run, &[up1, "ssl.mask_size=0.8", "ssl.warmup=none", "optim.max_steps=1", "checkpoint_every=0"], false);
    let r = rows(&run);
    assert!(r[0]["loss.sem_nvis"].as_f64().unwrap() > 0.0 && r[0]["q.unobs"].as_u64().unwrap() > 0, "{}", r[0]);
}

#[test]
fn phase_one_keeps_offset_and_predictor_gradients_out_of_the_encoder() {
    use ghostpoint::data::source::ScanSource;
    use ghostpoint::ssl::schedules::Branches;
    let root = common::small_world();
    let cfg: ghostpoint::tasks::pretrain::PretrainConfig = ghostpoint::config::load(
        Some(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/pretrain/tiny-ghostpoint.yaml"))),
        &["device=cpu".into(), "ssl.neighbourhood.max_q=1024".into()],
    )
    .unwrap();
    let src = ghostpoint::data::nuscenes::source::NuScenesSource::open(ghostpoint::data::nuscenes::source::NuScenesView {
        dataroot: root.clone(),
        version: "v1.0-synth".into(),
        split: "all".into(),
        sweeps: 1,
        point_labels: false,
    })
    .unwrap();
    let scan = src.load(1).unwrap();
    let mut rng = ghostpoint::util::rng::Rng::new(3);
    let spec = ghostpoint::ssl::views::ViewSpec::new(&cfg.model, &cfg.ssl, &cfg.augments, cfg.measure_hallucination).unwrap();
    let views = ghostpoint::ssl::views::make_views(&scan, &spec, &mut rng).unwrap();
    tch::manual_seed(0);
    let vs_s = tch::nn::VarStore::new(tch::Device::Cpu);
    let student = ghostpoint::ssl::model::SslNet::new(&vs_s.root(), &cfg.model, &cfg.ssl, 0.0).unwrap();
    let vs_t = tch::nn::VarStore::new(tch::Device::Cpu);
    let teacher = ghostpoint::ssl::model::SslNet::new(&vs_t.root(), &cfg.model, &cfg.ssl, 0.0).unwrap();
    ghostpoint::train::ema::copy_into(&vs_t, &vs_s);
    let grad_norms = |prefix: &str| -> f64 {
        vs_s.variables()
            .iter()
            .filter(|(n, v)| n.starts_with(prefix) && v.requires_grad())
            .map(|(_, v)| {
                let g = v.grad();
                if g.defined() {
                    g.abs().sum(tch::Kind::Double).double_value(&[])
                } else {
                    0.0
                }
            })
            .sum()
    };
    for (branches, encoder_gets_grad) in [(Branches::DETACHED, false), (Branches::JOINT, true)] {
        for v in vs_s.trainable_variables() {
            let mut g = v.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        let (parts, st) =
            ghostpoint::ssl::objective::ssl_loss_parts(&student, &teacher, &cfg.ssl, &views, branches, &mut rng.clone(), false)
                .unwrap();
        assert!(st.counts.q_mask + st.counts.q_unobs > 0, "the test needs a neighbourhood: {st:?}");
        // Only the offset and predictor terms: in phase 1 they must not reach the encoder.
        let aux = &parts.geo_vis * parts.lambda + &parts.sem_nvis + &parts.geo_nvis * parts.lambda;
        aux.backward();
        assert!(grad_norms("predictor") > 0.0 && grad_norms("off") > 0.0, "{branches:?}: the branches learn");
        assert_eq!(grad_norms("encoder") > 0.0, encoder_gets_grad, "{branches:?}: encoder gradient {}", grad_norms("encoder"));
    }
}

#[test]
fn a_diverging_run_stops_with_a_clear_error_and_keeps_its_checkpoint() {
    let root = common::small_world();
    let run = common::scratch("pretrain-nan");
    let sets: Vec<String> = [
        "ssl.method=dos",
        "device=cpu",
        "loader.batch_size=1",
        "optim.max_steps=6",
        "optim.warmup=0.0",
        "optim.grad_clip=0",
        "optim.lr=1e30",
        "checkpoint_every=1",
    ]
    .map(String::from)
    .to_vec();
    let mut args = common::tiny_pretrain_args(&root, &sets);
    args.push("--run-dir".into());
    args.push(run.display().to_string());
    let out = common::gp().args(&args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("loss is") && err.contains("last good checkpoint"), "{err}");
    let latest = std::fs::read_to_string(run.join("ckpt/LATEST")).unwrap();
    assert!(ghostpoint::train::ckpt::validate(&run.join("ckpt").join(latest.trim())).unwrap(), "{latest}");
}

#[test]
fn box_regression_fits_boxes_to_pseudo_instances_and_trains_its_head() {
    let root = common::small_world();
    let dir = common::scratch("pretrain-box");
    let run = dir.join("run");
    pretrain(
        &root,
        &run,
        &["ssl.method=pointins", "ssl.box_regression={}", "ssl.warmup=none", "optim.max_steps=2", "checkpoint_every=0"],
        false,
    );
    let r = rows(&run);
    assert_eq!(r.len(), 2);
    for row in &r {
        assert!(row["loss.total"].as_f64().unwrap().is_finite(), "{row}");
        assert!(row["n_boxes"].as_u64().unwrap() > 0, "{row}");
        let b = row["loss.box"].as_f64().unwrap();
        assert!(b.is_finite() && b > 0.0, "{row}");
    }
    assert!(run.join("encoder.safetensors").exists());
}
