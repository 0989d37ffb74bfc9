//! Data-parallel pretraining over c10d (Gloo on loopback), ranks started as torchrun would start
//! them (`RANK`, `WORLD_SIZE`, `MASTER_ADDR`, `MASTER_PORT`), and once through torchrun itself.
//!
//! The reference is arithmetic, not a stored value. Pretraining and distillation: with SyncBatchNorm
//! (`dist.sync_bn`), the objective's marginals over all ranks (`dist.sync_marginals`, the default)
//! and the per-view step RNG, 2 ranks × 1 scan must give the parameters of 1 process with batches
//! of 2 scans (the same config: `loader.batch_size=2`), up to float summation order; with per-rank
//! BatchNorm or per-rank marginals they must not. Fine-tuning the same (the BEV network's 2D
//! BatchNorms synced, the focal loss's positive count over all ranks). The resume test compares 2
//! ranks × 1 scan with 1 process accumulating 2 micro-batches of 1.
mod common;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn args(root: &Path, sets: &[&str], dir_flag: &str, dir: &Path) -> Vec<String> {
    let mut base: Vec<String> = [
        "ssl.neighbourhood.max_q=1024",
        "threads=1",
        "device=cpu",
        "loader.batch_size=2",
        "optim.accum_steps=1",
        "dist.sync_bn=true",
        // ε = 1 makes AdamW's update about lr·g for these gradients, so that equal parameters mean
        // equal gradients: at ε = 1e-8 the first update is lr·sign(g), and float rounding in a
        // gradient of ~0 can flip it by 2·lr.
        "optim.adamw.eps=1.0",
        // 10× the default rate, so that two steps move the weights far above float rounding.
        "optim.lr=2e-3",
        "loader.workers=1",
        "dist.timeout_s=60",
        "dist.check_every=1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    base.extend(sets.iter().map(|s| s.to_string()));
    let mut a = common::tiny_pretrain_args(root, &base);
    a.push(dir_flag.into());
    a.push(dir.display().to_string());
    a
}

/// Start `world` ranks of `ghostpoint` with per-rank arguments.
fn spawn_ranks(world: usize, args: impl Fn(usize) -> Vec<String>) -> Vec<Child> {
    let port = free_port();
    (0..world)
        .map(|rank| {
            common::gp()
                .args(args(rank))
                .env("WORLD_SIZE", world.to_string())
                .env("RANK", rank.to_string())
                .env("LOCAL_RANK", rank.to_string())
                .env("MASTER_ADDR", "127.0.0.1")
                .env("MASTER_PORT", port.to_string())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect()
}

fn wait_all(children: Vec<Child>) -> Vec<Output> {
    children.into_iter().map(|c| c.wait_with_output().unwrap()).collect()
}

fn ok(outs: &[Output]) {
    for (r, o) in outs.iter().enumerate() {
        assert!(o.status.success(), "rank {r}:\n{}", String::from_utf8_lossy(&o.stderr));
    }
}

fn single(a: &[String]) {
    common::gp_ok(a);
}

/// The trainable tensors of a checkpoint file (BatchNorm's running statistics are buffers: with
/// per-rank BatchNorm rank 0's are saved, a single process's saw both micro-batches).
fn params(run: &Path, step: u64, file: &str) -> Vec<(String, tch::Tensor)> {
    let mut t = tch::Tensor::read_safetensors(run.join(format!("ckpt/step_{step}/{file}"))).unwrap();
    t.retain(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var") && !n.ends_with("num_batches_tracked"));
    t.sort_by(|a, b| a.0.cmp(&b.0));
    t
}

/// Largest |a − b| over all tensors (same names required).
fn max_diff(a: &[(String, tch::Tensor)], b: &[(String, tch::Tensor)]) -> f64 {
    assert_eq!(a.iter().map(|x| &x.0).collect::<Vec<_>>(), b.iter().map(|x| &x.0).collect::<Vec<_>>());
    a.iter().zip(b).map(|((_, x), (_, y))| (x - y).abs().max().double_value(&[])).fold(0.0, f64::max)
}

/// Both the student and the EMA teacher of two runs at `step` agree to `tol`; returns the largest
/// difference, and requires that training moved the weights by far more than that.
fn same_weights(a: &Path, b: &Path, step: u64, tol: f64) -> f64 {
    let mut worst = 0.0f64;
    for file in ["model.safetensors", "teacher.safetensors"] {
        let d = max_diff(&params(a, step, file), &params(b, step, file));
        assert!(d <= tol, "{file} at step {step}: {} vs {}: max |Δ| = {d:e} > {tol:e}", a.display(), b.display());
        worst = worst.max(d);
    }
    worst
}

/// How far the student moved from its initial weights over the run (so that equality is not trivial).
fn moved(run: &Path, step: u64, other_step: u64) -> f64 {
    max_diff(&params(run, step, "model.safetensors"), &params(run, other_step, "model.safetensors"))
}

/// `model.safetensors` of two runs at step 3 agree to 1e-6, and steps 1 → 3 moved it far more.
fn equal_after_three_steps(one: &Path, two: &Path, what: &str) {
    let d = max_diff(&params(one, 3, "model.safetensors"), &params(two, 3, "model.safetensors"));
    let mv = moved(one, 3, 1);
    eprintln!("{what}: max |Δ| between 1 process and 2 ranks {d:e}; steps 1→3 moved the weights by {mv:e}");
    assert!(d <= 1e-6, "{what}: max |Δ| = {d:e}");
    assert!(mv > 1e-5 && mv > 100.0 * d, "{what}: the weights moved only {mv:e}");
}

#[test]
fn two_ranks_of_one_scan_equal_one_process_of_two_scans_for_every_method() {
    let root = common::small_world();
    let base = common::scratch("dist-equal");
    for method in ["dos", "pointins", "ghostpoint"] {
        let m = format!("ssl.method={method}");
        let sets = [m.as_str(), "optim.max_steps=2", "checkpoint_every=1"];
        let (one, two): (PathBuf, PathBuf) = (base.join(format!("{method}-1")), base.join(format!("{method}-2")));
        single(&args(&root, &sets, "--run-dir", &one));
        ok(&wait_all(spawn_ranks(2, |_| args(&root, &sets, "--run-dir", &two))));
        // Over these 2 steps no discrete choice of the objective (k-means, thresholds) flips on the
        // different float summation order (see a_run_resumes_at_another_world_size).
        let d = same_weights(&one, &two, 2, 1e-6);
        let mv = moved(&one, 2, 1);
        eprintln!("{method}: max |Δ| between 1 process and 2 ranks {d:e}; step 2 moved the student by {mv:e}");
        assert!(mv > 1e-5 && mv > 100.0 * d, "{method}: the weights moved only {mv:e} in step 2");
        // Rank 0 wrote the run; run.json records the world size; the logged loss is the batch's.
        let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(two.join("run.json")).unwrap()).unwrap();
        assert_eq!(info["world_size"], 2, "{info}");
        let info1: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(one.join("run.json")).unwrap()).unwrap();
        assert_eq!(info1["world_size"], 1);
        let loss = |run: &Path| -> Vec<f64> {
            let m = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
            m.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["loss.total"].as_f64().unwrap()).collect()
        };
        let (l1, l2) = (loss(&one), loss(&two));
        assert_eq!(l2.len(), 2);
        assert!(l1.iter().zip(&l2).all(|(a, b)| (a - b).abs() <= 1e-5 * (1.0 + a.abs())), "{method}: logged losses {l1:?} vs {l2:?}");
        assert!(two.join("encoder.safetensors").exists());
        if method == "dos" {
            // Controls: per-rank BatchNorm statistics, or per-rank Softmap marginals, train another model.
            for (name, off) in [("per-rank BatchNorm", "dist.sync_bn=false"), ("per-rank marginals", "dist.sync_marginals=false")] {
                let other = base.join(format!("dos-{}", &off[5..12]));
                let sets_off = [sets[0], sets[1], sets[2], off];
                ok(&wait_all(spawn_ranks(2, |_| args(&root, &sets_off, "--run-dir", &other))));
                let d_off = max_diff(&params(&one, 2, "model.safetensors"), &params(&other, 2, "model.safetensors"));
                eprintln!("dos with {name}: max |Δ| from 1 process of 2 scans {d_off:e}");
                // At least 20× the equality's tolerance (and so 20× its measured difference).
                assert!(d_off > 20.0 * 1e-6f64.max(d), "{name}: only {d_off:e} from the batch of 2");
            }
        }
    }
}

/// The gradient average overlapped with the backward (`dist.overlap_grads`, the default: the shim's
/// reducer with post-accumulation hooks) against the one after the backward: on 2 ranks the sum
/// a + b is the same float whatever the bucket layout, so the parameters must agree bit for bit.
/// Pretraining accumulates 2 micro-batches a step on each rank (only the second backward reduces),
/// with buckets of 0.5 MiB so that there are several; fine-tuning trains a head on a frozen
/// encoder, whose parameters get no gradient at all.
#[test]
fn the_overlapped_gradient_average_equals_the_one_after_the_backward() {
    let root = common::small_world();
    let base = common::scratch("dist-overlap");
    let pre = ["ssl.method=ghostpoint", "optim.max_steps=2", "checkpoint_every=1", "optim.accum_steps=2", "dist.bucket_mb=0.5"];
    let mut runs = Vec::new();
    for overlap in ["true", "false"] {
        let dir = base.join(format!("pretrain-{overlap}"));
        let sets: Vec<String> = pre.iter().map(|s| s.to_string()).chain([format!("dist.overlap_grads={overlap}")]).collect();
        let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
        let outs = wait_all(spawn_ranks(2, |_| {
            let mut a = args(&root, &sets, "--run-dir", &dir);
            a.push("-v".into());
            a
        }));
        ok(&outs);
        // The reducer ran: buckets started inside the backward (logged at the end of the loop).
        let log = String::from_utf8_lossy(&outs[0].stderr).into_owned();
        let early = log.lines().find_map(|l| l.split_once("gradient all-reduce: ").and_then(|(_, r)| r.split(' ').next()?.parse::<u64>().ok()));
        match overlap {
            "true" => assert!(early.is_some_and(|n| n > 0), "no bucket started during the backward: {early:?}"),
            _ => assert_eq!(early, None, "the reducer ran with overlap_grads=false"),
        }
        let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("ckpt/step_2/state.json")).unwrap()).unwrap();
        assert_eq!(state["layout"]["micro_batch"], 1, "{state}");
        runs.push(dir);
    }
    for file in ["model.safetensors", "teacher.safetensors"] {
        let d = max_diff(&params(&runs[0], 2, file), &params(&runs[1], 2, file));
        assert_eq!(d, 0.0, "pretrain {file}: overlapped and after-backward averages differ by {d:e}");
    }
    assert!(moved(&runs[0], 2, 1) > 1e-5, "the weights moved");
    let mut ft = Vec::new();
    for overlap in ["true", "false"] {
        let dir = base.join(format!("probe-{overlap}"));
        let o = format!("dist.overlap_grads={overlap}");
        let sets = ["optim.max_steps=2", "checkpoint_every=1", "dist.bucket_mb=0.5", o.as_str()];
        ok(&wait_all(spawn_ranks(2, |_| {
            let mut a = finetune_args(&root, &sets, &dir);
            a[0] = "probe".into();
            a
        })));
        ft.push(dir);
    }
    let d = max_diff(&params(&ft[0], 2, "model.safetensors"), &params(&ft[1], 2, "model.safetensors"));
    assert_eq!(d, 0.0, "probe: overlapped and after-backward averages differ by {d:e}");
    assert!(moved(&ft[0], 2, 1) > 1e-5, "the probe's head moved");
}

#[test]
fn a_run_resumes_at_another_world_size() {
    let root = common::small_world();
    let base = common::scratch("dist-resume");
    // Per-rank BatchNorm and marginals, 1 scan a micro-batch: two ranks do one process's arithmetic
    // of 2 accumulated micro-batches, so 4 steps stay equal to float rounding. (With SyncBatchNorm
    // the sums run in another order, and over 4 steps a discrete choice of the objective — a k-means
    // assignment, a threshold — flips on that rounding, as it does between 1 and 2 threads.)
    let sets = [
        "ssl.method=ghostpoint",
        "optim.max_steps=4",
        "checkpoint_every=2",
        "loader.batch_size=1",
        "optim.accum_steps=2",
        "dist.sync_bn=false",
        "dist.sync_marginals=false",
    ];
    // References: one process and two ranks, straight through 4 steps.
    let (one, two) = (base.join("one"), base.join("two"));
    single(&args(&root, &sets, "--run-dir", &one));
    ok(&wait_all(spawn_ranks(2, |_| args(&root, &sets, "--run-dir", &two))));
    same_weights(&one, &two, 4, 1e-6);
    // 2 ranks → 1: the two-rank run's step-2 checkpoint, continued by one process.
    let down = base.join("down");
    common::copy_checkpoint(&two.join("ckpt/step_2"), &down.join("ckpt/step_2"));
    std::fs::write(down.join("ckpt/LATEST"), "step_2\n").unwrap();
    single(&args(&root, &sets, "--resume", &down));
    same_weights(&one, &down, 4, 1e-6);
    // 1 → 2 ranks.
    let up = base.join("up");
    common::copy_checkpoint(&one.join("ckpt/step_2"), &up.join("ckpt/step_2"));
    std::fs::write(up.join("ckpt/LATEST"), "step_2\n").unwrap();
    ok(&wait_all(spawn_ranks(2, |_| args(&root, &sets, "--resume", &up))));
    same_weights(&one, &up, 4, 1e-6);
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(up.join("ckpt/step_4/state.json")).unwrap()).unwrap();
    assert_eq!(state["layout"]["world_size"], 2, "{state}");
}

#[test]
fn a_rank_with_another_config_is_refused_at_start() {
    let root = common::small_world();
    let base = common::scratch("dist-config");
    let run = base.join("run");
    let outs = wait_all(spawn_ranks(2, |rank| {
        let seed = format!("seed={rank}");
        args(&root, &["optim.max_steps=1", seed.as_str()], "--run-dir", &run)
    }));
    for (r, o) in outs.iter().enumerate() {
        assert_eq!(o.status.code(), Some(2), "rank {r}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains("rank(s) [1] resolved a config different from rank 0's"), "rank {r}: {e}");
    }
    // Nothing was started.
    assert!(!run.join("config.yaml").exists());
}

#[test]
fn a_killed_rank_stops_the_others_with_an_error_not_a_hang() {
    let root = common::small_world();
    let base = common::scratch("dist-killed");
    let run = base.join("run");
    let mut ranks = spawn_ranks(2, |_| args(&root, &["optim.max_steps=200", "dist.timeout_s=30"], "--run-dir", &run));
    // Wait for the first logged step, then kill rank 1 outright.
    let start = Instant::now();
    while !run.join("metrics.jsonl").exists() {
        assert!(start.elapsed() < Duration::from_secs(120), "no step logged");
        std::thread::sleep(Duration::from_millis(100));
    }
    ranks[1].kill().unwrap();
    let t = Instant::now();
    let outs = wait_all(ranks);
    assert!(t.elapsed() < Duration::from_secs(40), "rank 0 took {:?} to notice", t.elapsed());
    assert!(!outs[0].status.success());
    let e = String::from_utf8_lossy(&outs[0].stderr);
    assert!(e.contains("distributed:"), "{e}");
}

#[test]
fn torchrun_launches_the_binary_as_its_workers() {
    let root = common::small_world();
    let base = common::scratch("dist-torchrun");
    let run = base.join("run");
    let torchrun = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/torchrun");
    assert!(torchrun.exists(), "{} (scripts/setup installs it)", torchrun.display());
    let port = free_port().to_string();
    let mut cmd = Command::new(&torchrun);
    cmd.args(["--no-python", "--nproc-per-node", "2", "--master-port", port.as_str(), env!("CARGO_BIN_EXE_ghostpoint")]);
    cmd.args(args(&root, &["optim.max_steps=1"], "--run-dir", &run));
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
    assert_eq!(info["world_size"], 2);
    assert!(run.join("encoder.safetensors").exists());
}

/// `head… --set <small world> --set <base> --set <sets> --run-dir dir`.
fn transfer_args(root: &Path, head: &[&str], base: &[&str], sets: &[&str], dir: &Path) -> Vec<String> {
    let mut a: Vec<String> = head.iter().map(|s| s.to_string()).collect();
    let all = common::small_world_sets(root).into_iter().chain(base.iter().chain(sets).map(|s| s.to_string()));
    for s in all {
        a.push("--set".into());
        a.push(s);
    }
    a.extend(["--run-dir".to_string(), dir.display().to_string()]);
    a
}

fn finetune_args(root: &Path, sets: &[&str], dir: &Path) -> Vec<String> {
    let head = ["finetune", "--config", concat!(env!("CARGO_MANIFEST_DIR"), "/configs/detect/tiny.yaml")];
    let base = [
        "threads=1",
        "device=cpu",
        "loader.batch_size=2",
        "dist.sync_bn=true",
        // As for pretraining: the update about lr·g, so equal parameters mean equal gradients.
        "optim.adamw.eps=1.0",
        "loader.workers=1",
        "dist.check_every=1",
        "val_every=0",
    ];
    transfer_args(root, &head, &base, sets, dir)
}

/// Fine-tuning's float noise is larger than pretraining's (a fresh detector's focal loss is in the
/// hundreds and its gradients are clipped): one process on 1 and on 2 threads already differ by
/// ~1e-5 after 3 steps. The tolerance is that measured floor, and per-rank BatchNorm must land far
/// beyond it.
#[test]
fn finetune_on_two_ranks_of_one_scan_equals_one_process_of_two() {
    let root = common::small_world();
    let base = common::scratch("dist-finetune");
    let (one, one_t2, two) = (base.join("one"), base.join("one-2-threads"), base.join("two"));
    let sets = ["optim.max_steps=3", "checkpoint_every=1"];
    single(&finetune_args(&root, &sets, &one));
    single(&finetune_args(&root, &[sets[0], sets[1], "threads=2"], &one_t2));
    ok(&wait_all(spawn_ranks(2, |_| finetune_args(&root, &sets, &two))));
    let p1 = params(&one, 3, "model.safetensors");
    // The frozen encoder and the small head give one process the same bits on 1 and 2 threads, so
    // the floor is float32 rounding of the summation order: 1e-6, as for pretraining.
    let floor = max_diff(&p1, &params(&one_t2, 3, "model.safetensors")).max(5e-7);
    let d = max_diff(&p1, &params(&two, 3, "model.safetensors"));
    let mv = moved(&one, 3, 1);
    eprintln!("finetune: max |Δ| 1 process vs 2 ranks {d:e}, vs itself on 2 threads {floor:e}; steps 1→3 moved {mv:e}");
    assert!(d <= 2.0 * floor, "finetune: 2 ranks differ by {d:e}, more than twice the thread-count floor {floor:e}");
    assert!(mv > 100.0 * d, "finetune: the weights moved only {mv:e}");
    // Both ranks predicted their shard of the val split; rank 0 gathered and scored all of it and
    // wrote the official files: every val scan once, with the single-process model's boxes. (An
    // untrained heatmap is nearly flat, so float noise moves a 3×3 peak to a neighbouring cell:
    // sorted scores, not boxes one by one, and not the metrics, which such moves shift by ~1e-3.)
    let last_val = |run: &Path| -> serde_json::Value {
        let v = std::fs::read_to_string(run.join("val.jsonl")).unwrap();
        serde_json::from_str(v.lines().last().unwrap()).unwrap()
    };
    assert_eq!(last_val(&one)["scans"], last_val(&two)["scans"]);
    let results = |run: &Path| -> serde_json::Map<String, serde_json::Value> {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("eval/results_nusc.json")).unwrap()).unwrap();
        v["results"].as_object().unwrap().clone()
    };
    let (r1, r2) = (results(&one), results(&two));
    assert_eq!(r1.keys().collect::<Vec<_>>(), r2.keys().collect::<Vec<_>>(), "the same val samples");
    for (token, boxes) in &r1 {
        let sorted = |b: &serde_json::Value| {
            let mut s: Vec<f64> = b.as_array().unwrap().iter().map(|x| x["detection_score"].as_f64().unwrap()).collect();
            s.sort_by(f64::total_cmp);
            s
        };
        let (s1, s2) = (sorted(boxes), sorted(&r2[token]));
        assert_eq!(s1.len(), s2.len(), "{token}: box count");
        let worst = s1.iter().zip(&s2).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-3, "{token}: sorted scores differ by {worst}");
    }
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(two.join("run.json")).unwrap()).unwrap();
    assert_eq!(info["world_size"], 2);
    // Control: per-rank BatchNorm (1D and the BEV network's 2D) trains another detector.
    let other = base.join("per-rank-bn");
    let sets_off = [sets[0], sets[1], "dist.sync_bn=false"];
    ok(&wait_all(spawn_ranks(2, |_| finetune_args(&root, &sets_off, &other))));
    let d_off = max_diff(&p1, &params(&other, 3, "model.safetensors"));
    eprintln!("finetune with per-rank BatchNorm: max |Δ| from 1 process of 2 scans {d_off:e}");
    assert!(d_off > 20.0 * floor, "per-rank BatchNorm: only {d_off:e} from the batch of 2 (floor {floor:e})");
}

#[test]
fn commands_that_run_as_one_process_refuse_a_launch_as_ranks() {
    let out = common::gp()
        .args(["synth", "--out", common::scratch("dist-refused").join("tree").to_str().unwrap()])
        .env("WORLD_SIZE", "2")
        .env("RANK", "0")
        .env("MASTER_ADDR", "127.0.0.1")
        .env("MASTER_PORT", "1")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("`synth` runs as one process (WORLD_SIZE=2)"), "{e}");
}

/// The extent probe as ranks: the same arithmetic as fine-tuning (the head's 2D BatchNorms synced,
/// the BCE's mean over every cell of the global batch), so the same tolerance rule: twice the
/// 1-vs-2-thread floor of one process (at least 5e-7), and per-rank BatchNorm far beyond it. The sharded validation
/// gives rank 0 every val scan once, in the val order (the ranks score alternate scans).
#[test]
fn extent_probe_on_two_ranks_of_one_scan_equals_one_process_of_two() {
    let root = common::small_world();
    let base = common::scratch("dist-extent");
    let (one, one_t2, two, per_rank) = (base.join("one"), base.join("one-2-threads"), base.join("two"), base.join("per-rank-bn"));
    let args = |sets: &[&str], dir: &Path| -> Vec<String> {
        let mut a = finetune_args(&root, sets, dir);
        a.splice(0..1, ["probe".to_string(), "--task".into(), "extent".into()]);
        a
    };
    // A 100× rate: the head's gradients are small at ε = 1, and the steps must move it far above
    // float noise for the per-rank BatchNorm control to show.
    let sets = ["optim.max_steps=3", "checkpoint_every=1", "optim.lr=2e-1"];
    single(&args(&sets, &one));
    single(&args(&[sets[0], sets[1], sets[2], "threads=2"], &one_t2));
    ok(&wait_all(spawn_ranks(2, |_| args(&sets, &two))));
    ok(&wait_all(spawn_ranks(2, |_| args(&[sets[0], sets[1], sets[2], "dist.sync_bn=false"], &per_rank))));
    let p1 = params(&one, 3, "model.safetensors");
    // The frozen encoder and the small head give one process the same bits on 1 and 2 threads, so
    // the floor is float32 rounding of the summation order: 1e-6, as for pretraining.
    let floor = max_diff(&p1, &params(&one_t2, 3, "model.safetensors")).max(5e-7);
    let d = max_diff(&p1, &params(&two, 3, "model.safetensors"));
    let d_off = max_diff(&p1, &params(&per_rank, 3, "model.safetensors"));
    let mv = moved(&one, 3, 1);
    eprintln!("extent: max |Δ| 1 process vs 2 ranks {d:e}, vs 2 threads {floor:e}, per-rank BN {d_off:e}; steps 1→3 moved {mv:e}");
    assert!(d <= 2.0 * floor, "extent: 2 ranks differ by {d:e}, more than twice the thread-count floor {floor:e}");
    assert!(mv > 100.0 * d, "extent: the weights moved only {mv:e}");
    assert!(d_off > 20.0 * floor, "per-rank BatchNorm: only {d_off:e} from the batch of 2 (floor {floor:e})");
    // Rank 0 wrote the histograms of all 4 val scans in the val order; every (cell, class) of a
    // scan counted once, and the APs those of the single process up to logits' float noise.
    let read = |run: &Path| ghostpoint::det::extent::ExtentHistograms::read(&run.join("eval")).unwrap();
    let (h1, h2) = (read(&one), read(&two));
    assert_eq!(h1.samples.len(), 4);
    assert_eq!(h1.samples, h2.samples, "the val samples, in the val order");
    for s in 0..4 {
        let total = |h: &ghostpoint::det::extent::ExtentHistograms| h.sample_counts(s).iter().map(|&c| c as u64).sum::<u64>();
        assert_eq!(total(&h1), total(&h2), "{}: cells counted", h1.samples[s]);
    }
    use ghostpoint::det::extent::CellSet;
    for set in [CellSet::WithReturns, CellSet::WithoutReturns] {
        let (a, b) = (h1.ap(None, set, None).unwrap(), h2.ap(None, set, None).unwrap());
        assert!((a - b).abs() < 1e-3, "{set:?}: AP {a} (1 process) vs {b} (2 ranks)");
    }
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(two.join("run.json")).unwrap()).unwrap();
    assert_eq!(info["world_size"], 2);
}

#[test]
fn distill_on_two_ranks_of_one_scan_equals_one_process_of_two() {
    let root = common::small_world();
    let base = common::scratch("dist-distill");
    let teacher = base.join("teacher");
    single(&args(&root, &["optim.max_steps=2"], "--run-dir", &teacher));
    let distill = |dir: &Path| -> Vec<String> {
        let mut a: Vec<String> = vec![
            "distill".into(),
            "--teacher".into(),
            teacher.display().to_string(),
            "--config".into(),
            concat!(env!("CARGO_MANIFEST_DIR"), "/configs/distill/tiny.yaml").into(),
        ];
        for s in ["threads=1", "device=cpu", "loader.workers=1", "loader.batch_size=2", "dist.sync_bn=true", "optim.adamw.eps=1.0", "optim.max_steps=3", "checkpoint_every=1", "dist.check_every=1"] {
            a.extend(["--set".to_string(), s.to_string()]);
        }
        a.extend(["--run-dir".to_string(), dir.display().to_string()]);
        a
    };
    let (one, two) = (base.join("one"), base.join("two"));
    single(&distill(&one));
    ok(&wait_all(spawn_ranks(2, |_| distill(&two))));
    equal_after_three_steps(&one, &two, "distill");
    assert!(two.join("encoder.safetensors").exists());
}

/// One rank of the SyncBatchNorm test (started by it; ignored otherwise).
#[test]
#[ignore = "a rank of sync_batch_norm_over_two_ranks_is_torch_batch_norm_over_all_rows, started by it"]
fn sync_bn_rank() {
    if std::env::var("GP_SYNC_BN_RANK").is_err() {
        return;
    }
    let world = std::rc::Rc::new(ghostpoint::train::dist::World::from_env(Duration::from_secs(30)).unwrap());
    ghostpoint::train::dist::install_sync_bn(world.clone());
    let (bn, _vs) = sync_bn_layer();
    let (x, c) = sync_bn_inputs();
    let rows = x.size()[0] / 2;
    let mine = x.narrow(0, rows * world.rank as i64, rows).detach().set_requires_grad(true);
    let y = bn.forward(&mine, true).unwrap();
    (&y * c.narrow(0, rows * world.rank as i64, rows)).sum(tch::Kind::Double).backward();
    let mut wg = bn.weight.grad().contiguous();
    world.all_reduce_sum(&mut wg).unwrap();
    let show = |t: &tch::Tensor| format!("{:?}", Vec::<f64>::try_from(t.flatten(0, -1)).unwrap());
    println!("@Y {}", show(&y.detach()));
    println!("@XGRAD {}", show(&mine.grad()));
    println!("@WGRAD {}", show(&wg));
    println!("@RUNNING {} {}", show(&bn.running_mean), show(&bn.running_var));
}

fn sync_bn_layer() -> (ghostpoint::nn::layers::BatchNorm1d, tch::nn::VarStore) {
    let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let bn = ghostpoint::nn::layers::BatchNorm1d::new(&vs.root(), 3).unwrap();
    vs.double();
    tch::no_grad(|| {
        bn.weight.shallow_clone().copy_(&tch::Tensor::from_slice(&[0.5f64, 1.5, -2.0]));
        bn.bias.shallow_clone().copy_(&tch::Tensor::from_slice(&[0.1f64, -0.2, 0.3]));
    });
    (bn, vs)
}

/// 8 rows × 3 channels and the loss weights, fixed numbers (no RNG).
fn sync_bn_inputs() -> (tch::Tensor, tch::Tensor) {
    let x: Vec<f64> = (0..24).map(|i| ((i * 7 % 11) as f64 - 5.0) * 0.3 + (i / 3) as f64 * 0.05).collect();
    let c: Vec<f64> = (0..24).map(|i| ((i * 5 % 7) as f64) - 3.0).collect();
    (tch::Tensor::from_slice(&x).view([8, 3]), tch::Tensor::from_slice(&c).view([8, 3]))
}

/// SyncBatchNorm (two ranks with 4 rows each) against libtorch's own batch_norm over all 8 rows in
/// one process: the output rows, the input gradient rows, the weight gradient summed over ranks and
/// the running statistics agree to float64 rounding.
#[test]
fn sync_batch_norm_over_two_ranks_is_torch_batch_norm_over_all_rows() {
    let port = free_port();
    let children: Vec<Child> = (0..2)
        .map(|rank| {
            Command::new(std::env::current_exe().unwrap())
                .args(["--exact", "sync_bn_rank", "--ignored", "--nocapture", "--test-threads", "1"])
                .env("GP_SYNC_BN_RANK", "1")
                .env("WORLD_SIZE", "2")
                .env("RANK", rank.to_string())
                .env("MASTER_ADDR", "127.0.0.1")
                .env("MASTER_PORT", port.to_string())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let outs = wait_all(children);
    // The reference: libtorch's batch_norm over every row, no ranks.
    let (bn, _vs) = sync_bn_layer();
    let (x, c) = sync_bn_inputs();
    let x = x.set_requires_grad(true);
    let y = bn.forward(&x, true).unwrap();
    (&y * &c).sum(tch::Kind::Double).backward();
    let parse = |out: &Output, key: &str| -> Vec<f64> {
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        let line = text.lines().find_map(|l| l.split_once(&format!("@{key} ")).map(|(_, v)| v.to_string()));
        let line = line.unwrap_or_else(|| panic!("no {key}: {text}\n{}", String::from_utf8_lossy(&out.stderr)));
        line.trim_matches(|ch| ch == '[' || ch == ']').split(", ").map(|v| v.parse().unwrap()).collect()
    };
    let close = |a: &[f64], b: &[f64], what: &str| {
        assert_eq!(a.len(), b.len(), "{what}");
        let d = a.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
        assert!(d < 1e-12, "{what}: max |Δ| {d:e}\n{a:?}\n{b:?}");
    };
    let all = |t: &tch::Tensor| Vec::<f64>::try_from(t.flatten(0, -1)).unwrap();
    let (y_ref, g_ref) = (all(&y.detach()), all(&x.grad()));
    for (rank, out) in outs.iter().enumerate() {
        assert!(out.status.success(), "rank {rank}: {}", String::from_utf8_lossy(&out.stderr));
        close(&parse(out, "Y"), &y_ref[rank * 12..(rank + 1) * 12], "output rows");
        close(&parse(out, "XGRAD"), &g_ref[rank * 12..(rank + 1) * 12], "input gradient rows");
        close(&parse(out, "WGRAD"), &all(&bn.weight.grad()), "weight gradient");
    }
    // Running statistics: the line holds both (mean then var), three values each.
    let text = String::from_utf8_lossy(&outs[0].stdout).into_owned();
    let running = text.lines().find_map(|l| l.split_once("@RUNNING ").map(|(_, v)| v.to_string())).unwrap();
    let want = format!("{:?} {:?}", all(&bn.running_mean), all(&bn.running_var));
    let (got_m, got_v) = running.split_once("] [").unwrap();
    let (want_m, want_v) = want.split_once("] [").unwrap();
    let nums = |s: &str| -> Vec<f64> { s.trim_matches(|ch| ch == '[' || ch == ']').split(", ").map(|v| v.parse().unwrap()).collect() };
    close(&nums(got_m), &nums(want_m), "running mean");
    close(&nums(got_v), &nums(want_v), "running var");
}

fn seg_args(root: &Path, protocol: &str, sets: &[&str], dir: &Path) -> Vec<String> {
    let head = [protocol, "--task", "panoptic", "--config", concat!(env!("CARGO_MANIFEST_DIR"), "/configs/seg/tiny.yaml")];
    let base = [
        "threads=1",
        "device=cpu",
        "loader.batch_size=2",
        "loader.workers=1",
        "dist.sync_bn=true",
        "optim.adamw.eps=1.0",
        "dist.check_every=1",
        "optim.max_steps=3",
        "checkpoint_every=1",
        // 10× the default rate, so that three steps move the weights far above float rounding.
        "optim.lr=2e-2",
    ];
    transfer_args(root, &head, &base, sets, dir)
}

/// Segmentation as ranks: the cross-entropy's mean and the offset L1 over every rank's points, the
/// Lovász-softmax over their joint order (each rank dots its errors with its entries of the whole
/// batch's Lovász gradient), the encoder's drop path from each scan's key, SyncBatchNorm in the
/// encoder. So 2 ranks × 1 scan train the model of one process with batches of 2, for the panoptic
/// probe (frozen encoder) and the end-to-end fine-tune (drop path and BatchNorm in the trained
/// encoder); with per-rank marginals (each rank's own CE mean and Lovász) the probe lands far away.
/// Rank 0 scores the val keyframes that both ranks predicted: every keyframe has its files, with
/// the single process's labels up to argmax flips of float noise.
#[test]
fn segmentation_on_two_ranks_of_one_scan_equals_one_process_of_two() {
    let root = common::small_world();
    let base = common::scratch("dist-seg");
    for protocol in ["probe", "finetune"] {
        let dir = base.join(protocol);
        let (one, one_t2, two) = (dir.join("one"), dir.join("one-2-threads"), dir.join("two"));
        single(&seg_args(&root, protocol, &[], &one));
        single(&seg_args(&root, protocol, &["threads=2"], &one_t2));
        ok(&wait_all(spawn_ranks(2, |_| seg_args(&root, protocol, &[], &two))));
        let p1 = params(&one, 3, "model.safetensors");
        let floor = max_diff(&p1, &params(&one_t2, 3, "model.safetensors")).max(5e-7);
        let d = max_diff(&p1, &params(&two, 3, "model.safetensors"));
        let mv = moved(&one, 3, 1);
        eprintln!("{protocol} --task panoptic: max |Δ| 1 process vs 2 ranks {d:e}, vs 2 threads {floor:e}; steps 1→3 moved {mv:e}");
        assert!(d <= 2.0 * floor, "{protocol}: 2 ranks differ by {d:e}, more than twice the floor {floor:e}");
        // Fine-tuning amplifies the thread-count noise as it trains (the floor grows with the rate),
        // so "moved" is held against the floor, not against 0.
        assert!(mv > 20.0 * floor.max(d), "{protocol}: the weights moved only {mv:e}");
        // Every val keyframe predicted once (by one of the ranks), with the same labels.
        let files = |run: &Path| -> Vec<(String, Vec<u8>)> {
            let d = run.join("eval/predictions/lidarseg/val");
            let mut v: Vec<_> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().path()).collect();
            v.sort();
            v.into_iter().map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap())).collect()
        };
        let (f1, f2) = (files(&one), files(&two));
        assert_eq!(f1.len(), 4, "{protocol}: the 4 val keyframes");
        assert_eq!(f1.iter().map(|f| &f.0).collect::<Vec<_>>(), f2.iter().map(|f| &f.0).collect::<Vec<_>>());
        for ((name, a), (_, b)) in f1.iter().zip(&f2) {
            assert_eq!(a.len(), b.len(), "{name}");
            let same = a.iter().zip(b).filter(|(x, y)| x == y).count();
            assert!(same as f64 >= 0.999 * a.len() as f64, "{protocol} {name}: {same} of {} labels agree", a.len());
        }
        for f in ["eval/lidarseg_metrics.json", "eval/panoptic_metrics.json"] {
            assert!(two.join(f).is_file(), "rank 0 wrote {f}");
        }
        let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(two.join("run.json")).unwrap()).unwrap();
        assert_eq!(info["world_size"], 2);
        if protocol == "probe" {
            let other = dir.join("per-rank-marginals");
            ok(&wait_all(spawn_ranks(2, |_| seg_args(&root, protocol, &["dist.sync_marginals=false"], &other))));
            let d_off = max_diff(&p1, &params(&other, 3, "model.safetensors"));
            eprintln!("probe with per-rank marginals: max |Δ| from 1 process of 2 scans {d_off:e}");
            assert!(d_off > 20.0 * floor, "per-rank marginals: only {d_off:e} from the batch of 2 (floor {floor:e})");
        }
    }
}
