//! CenterPoint's sparse CNN (`VoxelResBackBone8x`) forward / forward+backward on one real sweep, the
//! backbone a PTv3 teacher is distilled into.
//!
//! `cargo bench --bench spunet -- --input SWEEP.pcd.bin [--config configs/model/spunet-nuscenes.yaml]
//!  [--iters 2] [--warmup 1]`
//!
//! The sweep (nuScenes `.pcd.bin`: x, y, z, intensity, ring) is voxelized as OpenPCDet does (features
//! x, y, z, intensity, Δt = 0; spconv's Point2VoxelCPU3d rules; mean VFE); the whole sweep, no crop.
//! Prints wall and CPU seconds per iteration and VmHWM / VmRSS, then one JSON line.
use clap::Parser;
use ghostpoint::nn::spunet::{SpUnet, SpUnetConfig};
use ghostpoint::util::procstat::{cpu_secs, mem_mib};
use std::path::PathBuf;
use std::time::Instant;
use tch::{nn, Device, Kind, Tensor};

#[derive(Parser, Debug)]
#[command(name = "spunet bench", about = "VoxelResBackBone8x forward / forward+backward on one real sweep")]
struct Args {
    #[arg(long)]
    input: PathBuf,
    /// A `type: spunet` model config (default: OpenPCDet's nuScenes backbone).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value_t = 2)]
    iters: usize,
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

fn main() {
    let a = Args::parse();
    if let Err(e) = run(&a) {
        eprintln!("spunet bench: {e}");
        std::process::exit(1);
    }
}

fn run(a: &Args) -> ghostpoint::Result<()> {
    let cfg: SpUnetConfig = ghostpoint::config::load(a.config.as_deref(), &[])?;
    let (raw, _) = ghostpoint::data::pcd::read(&a.input)?;
    let pts: Vec<f32> = raw.iter().flat_map(|p| [p[0], p[1], p[2], p[3], 0.0]).collect();
    let v = cfg.grid().voxelize(&pts, 5, cfg.max_points_per_voxel, cfg.max_voxels)?;
    let n = v.coords.len() as i64;
    println!("sweep {}: {} points, {n} voxels", a.input.display(), raw.len());
    let feat = Tensor::f_from_slice(&v.features.concat())?.f_view([n, 5])?;
    let zyx = Tensor::f_from_slice(&v.coords.iter().flat_map(|c| c.map(|x| x as i64)).collect::<Vec<_>>())?.f_view([n, 3])?;
    let batch = Tensor::f_zeros([n], (Kind::Int64, Device::Cpu))?;
    let vs = nn::VarStore::new(Device::Cpu);
    let model = SpUnet::new(&vs.root(), &cfg)?;
    let params: i64 = vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
    println!("model: VoxelResBackBone8x, {params} parameters, torch threads {}", tch::get_num_threads());
    let mut rows = Vec::new();
    for (name, train) in [("forward", false), ("forward+backward", true)] {
        let (mut wall, mut cpu) = (0.0, 0.0);
        for it in 0..a.warmup + a.iters {
            let (t0, c0) = (Instant::now(), cpu_secs());
            if train {
                let y = model.forward(&feat, &batch, &zyx, true)?;
                y.encoded.feat.f_square()?.f_mean(Kind::Float)?.backward();
                vs.trainable_variables().iter().for_each(|v| {
                    let mut g = v.grad();
                    if g.defined() {
                        let _ = g.zero_();
                    }
                });
            } else {
                let _y = tch::no_grad(|| model.forward(&feat, &batch, &zyx, false))?;
            }
            if it >= a.warmup {
                wall += t0.elapsed().as_secs_f64();
                cpu += cpu_secs() - c0;
            }
        }
        let k = a.iters.max(1) as f64;
        let (hwm, rss) = (mem_mib("VmHWM:").unwrap_or(-1.0).round(), mem_mib("VmRSS:").unwrap_or(-1.0).round());
        println!("{name:<17} {:8.3} s/iter wall, {:8.3} s CPU  VmHWM {hwm} MiB, VmRSS {rss} MiB", wall / k, cpu / k);
        rows.push(format!(
            "{{\"pass\":\"{name}\",\"sec_per_iter\":{:.4},\"cpu_sec_per_iter\":{:.4},\"vmhwm_mib\":{hwm},\"vmrss_mib\":{rss}}}",
            wall / k,
            cpu / k
        ));
    }
    println!("{{\"model\":\"spunet\",\"voxels\":{n},\"params\":{params},\"iters\":{},\"results\":[{}]}}", a.iters, rows.join(","));
    Ok(())
}
