//! PTv3 forward / forward+backward benchmark on one procedural LiDAR-like scan.
//!
//! `cargo bench --bench ptv3 -- --config tiny|nuscenes-base --device cpu|cuda[:N] --points 30000 --iters 2
//!  [--mode encoder-only|encoder-decoder] [--spconv-exec auto|pairs|im2col] [--warmup 1] [--seed 0]`
//!
//! Reports wall time per iteration, the forward-time shares of kernel-map building, sparse convolution
//! and patch attention (opt-in timers; on CUDA they synchronise), and host peak / current memory
//! (VmHWM / VmRSS from /proc/self/status), and process CPU time. Prints one JSON line at the end.
//!
//! `cargo bench` rebuilds everything with the release profile; on a shared machine
//! `cargo build --bench ptv3` (dev profile, optimised) and running `target/debug/deps/ptv3-*` is cheaper.
//! On an oversubscribed CPU set `OMP_WAIT_POLICY=passive` (libgomp reads it at load time), otherwise
//! OpenMP workers spin and inflate both wall and CPU time.
//!
//! Measured 2026-12-13 on the shared 2-core CPU dev box (other jobs running; about one core
//! effectively available, so treat these as ±40 %), 29,177 points, `OMP_WAIT_POLICY=passive`, 2 iters:
//!
//! | config (mode)                   | forward | fwd+bwd | peak RSS | fwd shares: kmap / spconv / attn |
//! |---------------------------------|---------|---------|----------|----------------------------------|
//! | tiny (encoder-only, 3.56 M)     | 0.48 s  | 1.18 s  | 1.2 GiB  | 11 % / 54 % / 11 %               |
//! | nuscenes-base (enc-only, 38.7 M)| 2.9 s   | 10.2 s  | 3.2 GiB  | 2 % / 32 % / 44 %                |
//! | nuscenes-base (enc-dec, 46.2 M) | 5.3 s   | 19.2 s  | 4.9 GiB  | 1 % / 35 % / 44 %                |
//!
//! No CUDA numbers yet (no GPU was available when this was written).
use ghostpoint::nn::ptv3::synth::{concat, synthetic_scan};
use ghostpoint::nn::ptv3::{timing, PointBatch, Ptv3, Ptv3Config, Ptv3Mode};
use ghostpoint::nn::spconv::ExecPolicy;
use ghostpoint::util::procstat::{cpu_secs, mem_mib};
use ghostpoint::util::rng::Rng;
use std::time::Instant;
use tch::{nn, Device, Kind};

struct Args {
    config: String,
    device: Device,
    points: usize,
    iters: usize,
    warmup: usize,
    mode: Ptv3Mode,
    seed: u64,
    exec: ExecPolicy,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        config: "tiny".into(),
        device: Device::Cpu,
        points: 30_000,
        iters: 2,
        warmup: 1,
        mode: Ptv3Mode::EncoderOnly { up_cast_level: 2 },
        seed: 0,
        exec: ExecPolicy::Auto,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or(format!("{k} needs a value"));
        match k.as_str() {
            "--config" => a.config = val()?,
            "--device" => {
                let v = val()?;
                a.device = match v.as_str() {
                    "cpu" => Device::Cpu,
                    "cuda" => Device::Cuda(0),
                    s if s.starts_with("cuda:") => Device::Cuda(s[5..].parse().map_err(|_| format!("bad device {s}"))?),
                    s => return Err(format!("unknown device {s} (cpu | cuda | cuda:N)")),
                }
            }
            "--points" => a.points = val()?.parse().map_err(|e| format!("--points: {e}"))?,
            "--iters" => a.iters = val()?.parse().map_err(|e| format!("--iters: {e}"))?,
            "--warmup" => a.warmup = val()?.parse().map_err(|e| format!("--warmup: {e}"))?,
            "--seed" => a.seed = val()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--mode" => {
                a.mode = match val()?.as_str() {
                    "encoder-only" => Ptv3Mode::EncoderOnly { up_cast_level: 2 },
                    "encoder-decoder" => Ptv3Mode::EncoderDecoder,
                    s => return Err(format!("unknown mode {s}")),
                }
            }
            "--spconv-exec" => {
                a.exec = match val()?.as_str() {
                    "auto" => ExecPolicy::Auto,
                    "pairs" => ExecPolicy::Pairs,
                    "im2col" => ExecPolicy::Im2col,
                    s => return Err(format!("unknown sparse-conv execution {s} (auto | pairs | im2col)")),
                }
            }
            "--bench" => {} // passed by `cargo bench`
            s => return Err(format!("unknown argument {s}")),
        }
    }
    Ok(a)
}

fn sync(d: Device) {
    if let Device::Cuda(i) = d {
        tch::Cuda::synchronize(i as i64);
    }
}

/// A scan with about `target` points after 0.05 m grid sampling (32 beams, 50 m).
fn scan(rng_seed: u64, target: usize) -> ghostpoint::nn::ptv3::synth::SynthScan {
    let mut az = (target as f64 / 32.0 * 1.6) as usize;
    loop {
        let s = synthetic_scan(&mut Rng::new(rng_seed), 32, az.max(16), 50.0);
        let n = s.points.len();
        if (n as f64 - target as f64).abs() <= 0.03 * target as f64 || az > 200_000 {
            return s;
        }
        az = ((az as f64) * target as f64 / n.max(1) as f64).round() as usize;
    }
}

fn main() {
    let a = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("ptv3 bench: {e}");
            std::process::exit(2);
        }
    };
    let cfg = match Ptv3Config::preset(&a.config) {
        Ok(c) => Ptv3Config { spconv_exec: a.exec, ..c.with_mode(a.mode) },
        Err(e) => {
            eprintln!("ptv3 bench: {e}");
            std::process::exit(2);
        }
    };
    if let Err(e) = run(&a, &cfg) {
        eprintln!("ptv3 bench: {e}");
        std::process::exit(1);
    }
}

fn run(a: &Args, cfg: &Ptv3Config) -> ghostpoint::Result<()> {
    let t = Instant::now();
    let s = scan(a.seed, a.points);
    let (p, g, o) = concat(&[s]);
    let batch = PointBatch::from_parts(&p, &g, &o, a.device)?;
    println!("scan: {} points after 0.05 m grid sampling ({:.2} s to generate)", batch.len(), t.elapsed().as_secs_f64());
    let vs = nn::VarStore::new(a.device);
    let model = Ptv3::new(&vs.root(), cfg)?;
    let params: i64 = vs.trainable_variables().iter().map(|v| v.numel() as i64).sum();
    println!(
        "model: {} ({:?}, sparse conv {:?}), {params} parameters, device {:?}, torch threads {}",
        a.config,
        cfg.mode,
        cfg.spconv_exec,
        a.device,
        tch::get_num_threads()
    );
    let cuda = if let Device::Cuda(i) = a.device { Some(i) } else { None };
    let mut rng = Rng::new(a.seed);
    let mut rows = Vec::new();
    for (name, train) in [("forward", false), ("forward+backward", true)] {
        let mut times = Vec::new();
        let mut cpu = 0.0;
        let mut parts = timing::Times::default();
        let mut fwd = 0.0;
        for it in 0..a.warmup + a.iters {
            let measured = it >= a.warmup;
            if measured {
                timing::enable(cuda);
            }
            sync(a.device);
            let t0 = Instant::now();
            let c0 = cpu_secs();
            let out = if train {
                let out = model.forward(&batch, &mut rng, true)?;
                let y = out.decoder.or(out.upcast.map(|u| u.feat)).expect("one of the outputs exists");
                sync(a.device);
                let tf = t0.elapsed().as_secs_f64();
                timing::disable();
                (y.square().mean(Kind::Float)).backward();
                sync(a.device);
                (tf, t0.elapsed().as_secs_f64())
            } else {
                let _y = tch::no_grad(|| model.forward(&batch, &mut rng, false))?;
                sync(a.device);
                let tt = t0.elapsed().as_secs_f64();
                (tt, tt)
            };
            timing::disable();
            let pt = timing::take();
            if measured {
                cpu += cpu_secs() - c0;
                times.push(out.1);
                fwd += out.0;
                parts += pt;
            }
            for v in vs.trainable_variables() {
                let mut g = v.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
        }
        let n = times.len().max(1) as f64;
        let mean = times.iter().sum::<f64>() / n;
        let fwd = fwd / n;
        let cpu = cpu / n;
        let share = |x: f64| 100.0 * x / n / fwd.max(1e-12);
        println!(
            "{name:<17} {mean:8.3} s/iter wall, {cpu:8.3} s CPU (forward part {fwd:.3} s: kernel maps {:.1}%, sparse conv {:.1}%, attention {:.1}%, serialization+pooling geometry {:.1}%, other {:.1}%)  VmHWM {} MiB, VmRSS {} MiB",
            share(parts.kernel_map),
            share(parts.sparse_conv),
            share(parts.attention),
            share(parts.hierarchy),
            100.0 - share(parts.kernel_map) - share(parts.sparse_conv) - share(parts.attention) - share(parts.hierarchy),
            mem_mib("VmHWM:").unwrap_or(-1.0).round(),
            mem_mib("VmRSS:").unwrap_or(-1.0).round()
        );
        rows.push(format!(
            "{{\"pass\":\"{name}\",\"sec_per_iter\":{mean:.4},\"cpu_sec_per_iter\":{cpu:.4},\"forward_sec\":{fwd:.4},\"kmap_pct\":{:.2},\"spconv_pct\":{:.2},\"attn_pct\":{:.2},\"hierarchy_pct\":{:.2},\"vmhwm_mib\":{},\"vmrss_mib\":{}}}",
            share(parts.kernel_map),
            share(parts.sparse_conv),
            share(parts.attention),
            share(parts.hierarchy),
            mem_mib("VmHWM:").unwrap_or(-1.0).round(),
            mem_mib("VmRSS:").unwrap_or(-1.0).round()
        ));
    }
    println!(
        "{{\"config\":\"{}\",\"device\":\"{:?}\",\"points\":{},\"params\":{params},\"iters\":{},\"results\":[{}]}}",
        a.config,
        a.device,
        batch.len(),
        a.iters,
        rows.join(",")
    );
    Ok(())
}
