//! PTv3 forward / forward+backward benchmark on one procedural LiDAR-like scan.
//!
//! `cargo bench --bench ptv3 -- --config tiny|nuscenes-base|pointcept-m1 --device cpu|cuda[:N] --points 30000
//!  --iters 2 [--input SWEEP.pcd.bin] [--mode encoder-only|encoder-decoder] [--spconv-exec auto|pairs|im2col]
//!  [--warmup 1] [--seed 0]`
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
//! Figures measured with it are in issue notes and `docs/results/` (each with its date, commit, machine
//! and command); none are kept here, where they would go stale.
use ghostpoint::nn::ptv3::procedural_scan::{concat, synthetic_scan};
use ghostpoint::nn::ptv3::flops::forward_flops;
use ghostpoint::nn::ptv3::level::Hierarchy;
use ghostpoint::nn::ptv3::{timing, PointBatch, Ptv3, Ptv3Config, Ptv3Mode};
use ghostpoint::nn::spconv::ExecPolicy;
use ghostpoint::util::procstat::{cpu_secs, mem_mib};
use ghostpoint::util::rng::Rng;
use clap::{Parser, ValueEnum};
use std::time::Instant;
use tch::{nn, Device, Kind};

/// `cargo bench --bench ptv3 -- [flags]`.
#[derive(Parser, Debug)]
#[command(name = "ptv3 bench", about = "PTv3 forward / forward+backward on one procedural scan")]
struct Args {
    /// A PTv3 preset: tiny | nuscenes-base.
    #[arg(long, default_value = "tiny")]
    config: String,
    /// cpu | cuda | cuda:N.
    #[arg(long, default_value = "cpu", value_parser = parse_device)]
    device: Device,
    /// Points of the scan after 0.05 m grid sampling (±3 %).
    #[arg(long, default_value_t = 30_000)]
    points: usize,
    /// Measured iterations.
    #[arg(long, default_value_t = 2)]
    iters: usize,
    /// Unmeasured iterations first.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    #[arg(long, value_enum, default_value = "encoder-only")]
    mode: ModeArg,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sparse-convolution execution.
    #[arg(long = "spconv-exec", value_enum, default_value = "auto")]
    exec: ExecArg,
    /// A real sweep (nuScenes `.pcd.bin`: x, y, z, intensity, ring) instead of the procedural scan,
    /// preprocessed as Pointcept's nuScenes pipeline: the whole sweep, 0.05 m grid, the first point
    /// per voxel in file order, features x, y, z, intensity/255 (the model gets 4 input channels).
    /// `--points` is then ignored.
    #[arg(long)]
    input: Option<std::path::PathBuf>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
enum ModeArg {
    /// The encoder with the up-cast to level 2 (pretraining, detection).
    EncoderOnly,
    /// Encoder and decoder (Pointcept's PT-v3m1 segmentation layout).
    EncoderDecoder,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
enum ExecArg {
    Auto,
    Pairs,
    Im2col,
}

fn parse_device(s: &str) -> Result<Device, String> {
    match s {
        "cpu" => Ok(Device::Cpu),
        "cuda" => Ok(Device::Cuda(0)),
        _ => match s.strip_prefix("cuda:").map(str::parse) {
            Some(Ok(i)) => Ok(Device::Cuda(i)),
            _ => Err(format!("{s:?}: expected cpu | cuda | cuda:N")),
        },
    }
}

impl Args {
    fn ptv3_mode(&self) -> Ptv3Mode {
        match self.mode {
            ModeArg::EncoderOnly => Ptv3Mode::EncoderOnly { up_cast_level: 2 },
            ModeArg::EncoderDecoder => Ptv3Mode::EncoderDecoder,
        }
    }

    fn exec_policy(&self) -> ExecPolicy {
        match self.exec {
            ExecArg::Auto => ExecPolicy::Auto,
            ExecArg::Pairs => ExecPolicy::Pairs,
            ExecArg::Im2col => ExecPolicy::Im2col,
        }
    }
}

fn sync(d: Device) {
    if let Device::Cuda(i) = d {
        tch::Cuda::synchronize(i as i64);
    }
}

/// A scan with about `target` points after 0.05 m grid sampling (32 beams, 50 m).
fn scan(rng_seed: u64, target: usize) -> ghostpoint::nn::ptv3::procedural_scan::SynthScan {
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

/// GFLOP/s of a float32 `[4096, 512] × [512, 2048]` matmul on `device` (best of 5 after a warm-up).
fn gemm_gflops(device: Device) -> f64 {
    let a = tch::Tensor::randn([4096, 512], (Kind::Float, device));
    let b = tch::Tensor::randn([512, 2048], (Kind::Float, device));
    let _ = a.matmul(&b);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        sync(device);
        let t = Instant::now();
        let _c = a.matmul(&b);
        sync(device);
        best = best.min(t.elapsed().as_secs_f64());
    }
    2.0 * 4096.0 * 512.0 * 2048.0 / best / 1e9
}

fn main() {
    let a = Args::parse();
    let cfg = match Ptv3Config::preset(&a.config) {
        Ok(c) => {
            let in_channels = if a.input.is_some() { 4 } else { c.in_channels };
            Ptv3Config { spconv_exec: a.exec_policy(), in_channels, ..c.with_mode(a.ptv3_mode()) }
        }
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
    let batch = match &a.input {
        Some(path) => {
            let (raw, _) = ghostpoint::data::pcd::read(path)?;
            let b = PointBatch::pointcept_grid_sample(&raw, 0.05, a.device)?;
            println!("sweep {}: {} points, {} after 0.05 m grid sampling (first point per voxel)", path.display(), raw.len(), b.len());
            b
        }
        None => {
            let (p, g, o) = concat(&[scan(a.seed, a.points)]);
            let b = PointBatch::from_parts(&p, &g, &o, a.device)?;
            println!("scan: {} points after 0.05 m grid sampling ({:.2} s to generate)", b.len(), t.elapsed().as_secs_f64());
            b
        }
    };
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
    // The work of one forward on this input and the rate a plain GEMM reaches here: their ratio is
    // the floor a forward cannot beat on this machine (backward ≈ 2× the forward's FLOPs).
    let h = Hierarchy::build(&batch, cfg.num_stages(), &cfg.orders, cfg.shuffle_plan(), cfg.kmap, &mut Rng::new(a.seed), None)?;
    let flops = forward_flops(cfg, &h)?;
    drop(h);
    let gemm = gemm_gflops(a.device);
    let floor = flops.total() / 1e9 / gemm;
    println!(
        "work: forward {:.1} GFLOP (linear {:.1}, attention {:.1}, sparse conv {:.1}); GEMM [4096×512]·[512×2048] here {gemm:.1} GFLOP/s → floor {floor:.2} s forward, {:.2} s forward+backward",
        flops.total() / 1e9,
        flops.linear / 1e9,
        flops.attention / 1e9,
        flops.sparse_conv / 1e9,
        3.0 * floor
    );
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
        "{{\"config\":\"{}\",\"input\":{},\"device\":\"{:?}\",\"points\":{},\"params\":{params},\"iters\":{},\"forward_flops\":{},\"gemm_gflops\":{gemm:.2},\"floor_forward_s\":{floor:.4},\"floor_fwd_bwd_s\":{:.4},\"results\":[{}]}}",
        a.config,
        a.input.as_ref().map_or("null".to_string(), |p| serde_json::to_string(&p.display().to_string()).unwrap_or_default()),
        a.device,
        batch.len(),
        a.iters,
        serde_json::to_string(&flops).unwrap_or_default(),
        3.0 * floor,
        rows.join(",")
    );
    Ok(())
}
