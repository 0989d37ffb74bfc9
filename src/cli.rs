//! Command-line definitions (clap). Subcommands exist only when they really work.
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// ghostpoint: self-supervised LiDAR pretraining (GhostPoint / DOS / PointINS) and 3D detection transfer.
#[derive(Parser, Debug)]
#[command(version, about)]
pub struct Cli {
    /// More log output (-v info, -vv debug, -vvv trace); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Simulate the occlusion-heavy synthetic world and write it as a nuScenes tree (+ truth/).
    Synth(SynthArgs),
    /// Inspect a file or dataset: .pcd.bin, nuScenes dataroot, Waymo .tfrecord / Objects, .mcap.
    Inspect(InspectArgs),
    /// Self-supervised pretraining (DOS, PointINS, GhostPoint) from a YAML config.
    Pretrain(PretrainArgs),
    /// Print the parameter counts of a PTv3 config per module, encoder-only and with the decoder.
    Model(ModelArgs),
    /// Official detection metrics: `eval nuscenes` (mAP, NDS, TP errors) or `eval waymo` (AP/APH L1/L2).
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Benchmarks: `loader` streams a dataset through the loader and reports throughput; `pretrain` times
    /// the three methods' training steps.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Output dataroot.
    #[arg(long, default_value = "data/synth-mini")]
    pub out: PathBuf,
    /// Table version (nuScenes format); v1.0-mini names the 10 scenes like the official mini split.
    #[arg(long, default_value = "v1.0-mini")]
    pub version: String,
    /// Output format.
    #[arg(long, value_enum, default_value_t = SynthFormat::Nuscenes)]
    pub format: SynthFormat,
    /// YAML file with the generator settings (keys of SynthConfig); flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override a config key: --set scene_seconds=20 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long)]
    pub scenes: Option<usize>,
    #[arg(long)]
    pub scene_seconds: Option<f64>,
    /// Non-key sweeps between keyframes (2 Hz keyframes; 9 = real nuScenes 20 Hz).
    #[arg(long)]
    pub sweeps_per_keyframe: Option<usize>,
    /// 32 (HDL-32E) or 16.
    #[arg(long)]
    pub beams: Option<usize>,
    /// Probability that a whole beam is dead in a scene.
    #[arg(long)]
    pub beam_drop: Option<f64>,
    #[arg(long, value_enum)]
    pub occlusion: Option<OcclusionArg>,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SynthFormat {
    /// A nuScenes tree (samples/, sweeps/, 13 tables, lidarseg/, panoptic/, maps/, truth/).
    Nuscenes,
    /// Waymo v1 segments (64-beam TOP range images, laser labels, poses) + gt.bin Objects.
    Waymo,
}

#[derive(Args, Debug)]
pub struct PretrainArgs {
    /// YAML config (keys of PretrainConfig: model, ssl, data, loader, augments, optim, ...).
    #[arg(long)]
    pub config: PathBuf,
    /// Override a key: --set ssl.mask_ratio=0.7 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run directory (default runs/pretrain-<UTC stamp>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in DIR from its latest checkpoint.
    #[arg(long)]
    pub resume: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct ModelArgs {
    /// A PTv3 config YAML (configs/model/*.yaml) or a preset name (tiny, nuscenes-base).
    #[arg(long)]
    pub config: String,
}

#[derive(Args, Debug)]
pub struct InspectArgs {
    /// File or dataset root.
    pub path: PathBuf,
    /// nuScenes table version (auto-detected when the root holds one).
    #[arg(long)]
    pub version: Option<String>,
    /// Print JSON (kind, points, frames, labels_by_type, topics, ...).
    #[arg(long)]
    pub json: bool,
}

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// nuScenes detection (detection_cvpr_2019): writes metrics_summary.json + metrics_details.json.
    Nuscenes(EvalNuscenesArgs),
    /// Waymo 3D detection AP/APH at LEVEL_1/LEVEL_2 by type and range, from Objects files.
    Waymo(EvalWaymoArgs),
}

#[derive(Args, Debug)]
pub struct EvalNuscenesArgs {
    #[arg(long)]
    pub dataroot: PathBuf,
    #[arg(long, default_value = "v1.0-mini")]
    pub version: String,
    #[arg(long, default_value = "mini_val")]
    pub split: String,
    /// Submission JSON ({"meta": ..., "results": {sample_token: [boxes]}}).
    #[arg(long)]
    pub results: PathBuf,
    /// metrics_summary.json path (metrics_details.json is written beside it); default: beside the results.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A devkit-style detection config JSON (default: detection_cvpr_2019).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct EvalWaymoArgs {
    /// Ground-truth Objects file.
    #[arg(long)]
    pub gt: PathBuf,
    /// Prediction Objects file.
    #[arg(long)]
    pub pred: PathBuf,
    /// Metrics JSON output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Waymo metrics config as JSON (default: compute_detection_metrics_main's).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Stream a nuScenes tree through the loader (augment + 0.05 m grid sampling) and report scans/s.
    Loader(BenchLoaderArgs),
    /// Training steps of DOS, PointINS and GhostPoint on the same scans, round-robin in one process:
    /// median step time, its split, and the method ratios.
    Pretrain(BenchPretrainArgs),
}

#[derive(Args, Debug)]
pub struct BenchPretrainArgs {
    /// Pretraining YAML (model, ssl, data; `loader.batch_size` scans are used).
    #[arg(long)]
    pub config: PathBuf,
    /// Override a config key: --set loader.batch_size=1 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Measured steps per method.
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// Unmeasured steps per method first.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Comma-separated methods.
    #[arg(long, default_value = "dos,pointins,ghostpoint")]
    pub methods: String,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct BenchLoaderArgs {
    #[arg(long, default_value = "data/synth-mini")]
    pub dataroot: PathBuf,
    #[arg(long, default_value = "v1.0-mini")]
    pub version: String,
    #[arg(long, default_value = "all")]
    pub split: String,
    /// Sweeps per scan including the keyframe.
    #[arg(long, default_value_t = 1)]
    pub sweeps: usize,
    #[arg(long, default_value_t = 4)]
    pub batch_size: usize,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
    #[arg(long, default_value_t = 1)]
    pub epochs: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Where config.yaml, run.json and metrics.jsonl go (default runs/bench-loader-<UTC stamp>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

/// `--occlusion`.
#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum OcclusionArg {
    Normal,
    Heavy,
}
