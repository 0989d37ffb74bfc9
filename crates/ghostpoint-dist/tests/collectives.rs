//! c10d through the shim, proved across real processes: the test re-runs its own binary as the
//! ranks (the `rank_worker` test, ignored unless `GP_DIST_ROLE` is set), over Gloo on loopback.
//! Expected values are hand computations from each rank's inputs.
use ghostpoint_dist::World;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};
use tch::Tensor;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Start `world` ranks of `role`, wait for all (at most `limit`), return their outputs by rank.
fn launch(world: usize, role: &str, limit: Duration) -> Vec<Output> {
    let port = free_port();
    let children: Vec<_> = (0..world)
        .map(|rank| {
            Command::new(std::env::current_exe().unwrap())
                .args(["--exact", "rank_worker", "--ignored", "--nocapture", "--test-threads", "1"])
                .env("GP_DIST_ROLE", role)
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
        .collect();
    let start = Instant::now();
    let outs: Vec<Output> = children.into_iter().map(|c| c.wait_with_output().unwrap()).collect();
    assert!(start.elapsed() < limit, "the ranks took {:?} (limit {limit:?})", start.elapsed());
    outs
}

fn line<'a>(out: &'a Output, key: &str) -> &'a str {
    let text = std::str::from_utf8(&out.stdout).unwrap();
    text.lines().find_map(|l| l.split_once(&format!("@{key}")).map(|(_, v)| v)).unwrap_or_else(|| panic!("no {key} in {text}\n{}", String::from_utf8_lossy(&out.stderr)))
}

/// What each rank does, by `GP_DIST_ROLE`.
#[test]
#[ignore = "a rank of the multi-process tests, started by them"]
fn rank_worker() {
    let Ok(role) = std::env::var("GP_DIST_ROLE") else { return };
    let world = World::from_env(Duration::from_secs(8)).unwrap();
    let r = world.rank as f32;
    match role.as_str() {
        "collectives" => {
            let mut t = Tensor::from_slice(&[r + 1.0, 10.0 * (r + 1.0)]);
            world.all_reduce_sum(&mut t).unwrap();
            println!("@SUM {:?}", Vec::<f32>::try_from(&t).unwrap());
            let mut b = Tensor::from_slice(&[r, r * r]);
            world.broadcast(&mut b, 1).unwrap();
            println!("@BCAST {:?}", Vec::<f32>::try_from(&b).unwrap());
            let g = world.all_gather(&Tensor::from_slice(&[r, -r])).unwrap();
            println!("@GATHER {:?} {:?}", g.size(), Vec::<f32>::try_from(&g.flatten(0, -1)).unwrap());
            world.barrier().unwrap();
            println!("@SUMF64 {}", world.sum_f64(0.5 + world.rank as f64).unwrap());
        }
        "autograd" => {
            let x = Tensor::from_slice(&[r, 10.0 + r]).set_requires_grad(true);
            let y = world.all_reduce_sum_autograd(&x).unwrap();
            println!("@Y {:?}", Vec::<f32>::try_from(&y.detach()).unwrap());
            (y * (r as f64 + 1.0)).sum(tch::Kind::Float).backward();
            println!("@GRAD {:?}", Vec::<f32>::try_from(&x.grad()).unwrap());
        }
        "reducer" => reducer_rank(&world),
        "killed" => {
            if world.rank == 1 {
                std::process::exit(0); // leaves without a word: rank 0's collective must fail, not hang
            }
            let mut t = Tensor::from_slice(&[1.0f32]);
            let e = world.all_reduce_sum(&mut t).unwrap_err();
            println!("@ERROR {e}");
        }
        other => panic!("unknown role {other}"),
    }
}

#[test]
fn gloo_collectives_across_three_processes() {
    let outs = launch(3, "collectives", Duration::from_secs(60));
    for (rank, out) in outs.iter().enumerate() {
        assert!(out.status.success(), "rank {rank}: {}", String::from_utf8_lossy(&out.stderr));
        // Σ (r+1) over r = 0, 1, 2 is 6; ×10 is 60.
        assert_eq!(line(out, "SUM "), "[6.0, 60.0]");
        // Rank 1's [r, r²].
        assert_eq!(line(out, "BCAST "), "[1.0, 1.0]");
        assert_eq!(line(out, "GATHER "), "[3, 2] [0.0, -0.0, 1.0, -1.0, 2.0, -2.0]");
        // 0.5 + 1.5 + 2.5.
        assert_eq!(line(out, "SUMF64 "), "4.5");
    }
}

#[test]
fn a_vanished_rank_fails_the_others_collective_within_the_timeout() {
    let outs = launch(2, "killed", Duration::from_secs(45));
    assert!(outs[1].status.success());
    let e = line(&outs[0], "ERROR ");
    assert!(e.starts_with("all_reduce: "), "{e}");
}

/// The differentiable sum: with y = Σ_r x_r on every rank and rank r's loss L_r = Σ (r + 1) · y,
/// the total Σ_r L_r has ∂/∂x_r = Σ_s (s + 1) = 1 + 2 = 3 for every element on 2 ranks (by hand).
#[test]
fn the_differentiable_sum_sends_every_ranks_gradient_back() {
    let outs = launch(2, "autograd", Duration::from_secs(60));
    for (rank, out) in outs.iter().enumerate() {
        assert!(out.status.success(), "rank {rank}: {}", String::from_utf8_lossy(&out.stderr));
        // y = [0 + 1, 10 + 11] = [1, 21] (x_r = [r, 10 + r]).
        assert_eq!(line(out, "Y "), "[1.0, 21.0]");
        assert_eq!(line(out, "GRAD "), "[3.0, 3.0]");
    }
}

/// Rank r of the reducer test: parameters a [3], b [2, 2], c [1] (used on rank 0 only), d [4] (used
/// nowhere), buckets of at most 4 elements (so a, b, c and d are four buckets). Each optimizer step
/// accumulates two micro-batches m = 0, 1 of L = Σ a·(r + 1 + m) + (r + 1)·Σ b² + [r = 0]·3·Σ c; only
/// the second backward is armed. Prints the gradients after the first backward (this rank's own)
/// and after each of two steps (the averages).
fn reducer_rank(world: &World) {
    let r = world.rank as f64;
    let a = Tensor::zeros([3], (tch::Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
    let b = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).view([2, 2]).set_requires_grad(true);
    let c = Tensor::from_slice(&[5.0f32]).set_requires_grad(true);
    let d = Tensor::zeros([4], (tch::Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
    let show = |t: &Tensor| if t.grad().defined() { format!("{:?}", Vec::<f32>::try_from(&t.grad().flatten(0, -1)).unwrap()) } else { "none".into() };
    let mut red = world.reducer(&[a.shallow_clone(), b.shallow_clone(), c.shallow_clone(), d.shallow_clone()], 4).unwrap().unwrap();
    for step in 0..2 {
        for m in 0..2 {
            if m == 1 {
                red.arm().unwrap();
            }
            let mut loss = (&a * (r + 1.0 + m as f64)).sum(tch::Kind::Float) + (&b * &b).sum(tch::Kind::Float) * (r + 1.0);
            if world.rank == 0 {
                loss += (&c * 3.0).sum(tch::Kind::Float);
            }
            loss.backward();
            if step == 0 && m == 0 {
                println!("@OWN a {} b {}", show(&a), show(&b));
            }
        }
        let early = red.finish().unwrap();
        println!("@STEP{step} a {} b {} c {} d {}", show(&a), show(&b), show(&c), show(&d));
        println!("@EARLY{step} {}", early > 0);
        for t in [&a, &b, &c] {
            let _ = t.grad().zero_();
        }
    }
}

/// The overlapped reducer, by hand: rank r's accumulated gradients are ∂a = (r+1) + (r+2) = 2r + 3,
/// ∂b = 2·2(r+1)·b, ∂c = 2·3 on rank 0 only; their averages over 2 ranks are ∂a = (3 + 5)/2 = 4,
/// ∂b = (4 + 8)/2·b = 6b, ∂c = (6 + 0)/2 = 3 (rank 1 takes part with zeros and ends with it), and d
/// keeps no gradient. An unarmed backward leaves this rank's own gradient alone. The second step runs
/// on the buckets rebuilt from rank 0's arrival order. Overlap: in the first step the buckets follow
/// the reverse parameter order, so d's bucket (never ready) comes first and nothing starts before
/// `finish`; rank 0's arrival order puts d last, so in the second step rank 0's first bucket starts
/// during the backward.
#[test]
fn the_overlapped_reducer_averages_accumulated_gradients_over_ranks() {
    let outs = launch(2, "reducer", Duration::from_secs(60));
    for (rank, out) in outs.iter().enumerate() {
        assert!(out.status.success(), "rank {rank}: {}", String::from_utf8_lossy(&out.stderr));
        let own = if rank == 0 { "a [1.0, 1.0, 1.0] b [2.0, 4.0, 6.0, 8.0]" } else { "a [2.0, 2.0, 2.0] b [4.0, 8.0, 12.0, 16.0]" };
        assert_eq!(line(out, "OWN "), own, "rank {rank}");
        for step in ["STEP0 ", "STEP1 "] {
            assert_eq!(line(out, step), "a [4.0, 4.0, 4.0] b [6.0, 12.0, 18.0, 24.0] c [3.0] d none", "rank {rank}, {step}");
        }
        assert_eq!(line(out, "EARLY0 "), "false", "rank {rank}");
    }
    assert_eq!(line(&outs[0], "EARLY1 "), "true");
}
