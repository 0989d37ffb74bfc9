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
    /// Distil a frozen pretrained PTv3 teacher into CenterPoint's sparse CNN (configs/distill/*.yaml).
    Distill(DistillArgs),
    /// Train a CenterPoint detector on a frozen encoder (decoder probing; no --encoder = random-encoder control).
    Probe(DetectArgs),
    /// Train a CenterPoint detector end to end (from --encoder weights, or from scratch without them).
    Finetune(DetectArgs),
    /// Run a trained detector on a nuScenes tree, Waymo segments or MCAP logs and write the boxes.
    Predict(PredictArgs),
    /// Print the parameter counts of a PTv3 config per module, encoder-only and with the decoder.
    Model(ModelArgs),
    /// Official detection metrics: `eval nuscenes` (mAP, NDS, TP errors) or `eval waymo` (AP/APH L1/L2).
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Benchmarks: `loader` streams a dataset through the loader and reports throughput; `pretrain` times
    /// the three methods' training steps.
    #[command(subcommand)]
    Bench(BenchCommand),
    // --- viz / export / report (docs/ARCHITECTURE.md, viz stage) ---
    /// PNG renderings: `bev` (scan + boxes), `dump` (pretraining internals), `curves` (metrics.jsonl), `pr` (PR curves).
    #[command(subcommand)]
    Viz(VizCommand),
    /// Export a scan (or a pretraining dump's view) for Foxglove (--mcap) and CloudCompare / Open3D (--ply).
    Export(ExportArgs),
    /// Gather finished runs into Markdown tables laid out like the paper's (main results, ablation, label efficiency).
    Report(ReportArgs),
}

impl Command {
    /// The subcommand's name, as typed.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Synth(_) => "synth",
            Command::Inspect(_) => "inspect",
            Command::Pretrain(_) => "pretrain",
            Command::Distill(_) => "distill",
            Command::Probe(_) => "probe",
            Command::Finetune(_) => "finetune",
            Command::Predict(_) => "predict",
            Command::Model(_) => "model",
            Command::Eval(_) => "eval",
            Command::Bench(_) => "bench",
            Command::Viz(_) => "viz",
            Command::Export(_) => "export",
            Command::Report(_) => "report",
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum VizCommand {
    /// Bird's-eye view of one scan: points coloured by height, ground-truth boxes (green) and
    /// predictions from a results JSON (red, dashed), scale bar and legend.
    Bev(VizBevArgs),
    /// Pictures of a `pretrain --set dump_every=N` dump: pseudo-instances (with and without their
    /// hallucinated voxels), PCA of teacher features, the neighbourhood set Q by part, centroid-bias arrows.
    Dump(VizDumpArgs),
    /// Training curves of a run's metrics.jsonl (and val.jsonl): losses, lr, momentum, Q composition, ...
    Curves(VizCurvesArgs),
    /// Precision-recall curves per class and distance threshold from `eval nuscenes`'s metrics_details.json.
    Pr(VizPrArgs),
}

/// Which scan of a nuScenes tree (shared by `viz bev` and `export`).
#[derive(Args, Debug, Clone)]
pub struct ScanArgs {
    #[arg(long, default_value = "data/synth-mini")]
    pub dataroot: PathBuf,
    #[arg(long, default_value = "v1.0-mini")]
    pub version: String,
    #[arg(long, default_value = "all")]
    pub split: String,
    /// Sample token (default: the --index-th sample of the split).
    #[arg(long)]
    pub sample: Option<String>,
    #[arg(long, default_value_t = 0)]
    pub index: usize,
    /// Sweeps merged into the scan, keyframe included.
    #[arg(long, default_value_t = 1)]
    pub sweeps: usize,
    /// nuScenes results JSON whose boxes for this sample are drawn / exported as predictions.
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// Predictions below this score are left out.
    #[arg(long, default_value_t = 0.3)]
    pub score_threshold: f64,
}

impl ScanArgs {
    /// The scan these flags name.
    pub fn query(&self) -> crate::viz::scene::ScanQuery {
        crate::viz::scene::ScanQuery {
            dataroot: self.dataroot.clone(),
            version: self.version.clone(),
            split: self.split.clone(),
            sweeps: self.sweeps,
            sample: self.sample.clone(),
            index: self.index,
            results: self.results.clone(),
            score_threshold: self.score_threshold,
        }
    }
}

#[derive(Args, Debug)]
pub struct VizBevArgs {
    #[command(flatten)]
    pub scan: ScanArgs,
    /// Half-extent of the view around the sensor, metres.
    #[arg(long, default_value_t = 50.0)]
    pub range: f64,
    /// Image side in pixels.
    #[arg(long, default_value_t = 1024)]
    pub size: u32,
    #[arg(long, default_value = "bev.png")]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct VizDumpArgs {
    /// A dump (dumps/step_N.safetensors) or a pretraining run directory (its latest dump).
    pub dump: PathBuf,
    /// Which view of the dump (0 or 1).
    #[arg(long, default_value_t = 0)]
    pub view: usize,
    /// Output folder (default: <run>/viz/step_N).
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Half-extent of the view around the sensor in metres (default: fitted to the pseudo-instances).
    #[arg(long)]
    pub range: Option<f64>,
    /// Image side in pixels.
    #[arg(long, default_value_t = 900)]
    pub size: u32,
    /// Dilation kernel size used to attach Q_unobs voxels to instances (default: the run's ssl.neighbourhood.ks, else 5).
    #[arg(long)]
    pub ks: Option<usize>,
}

#[derive(Args, Debug)]
pub struct VizCurvesArgs {
    /// Run directory with metrics.jsonl (val.jsonl too for detection runs), or a metrics.jsonl file.
    pub run: PathBuf,
    /// Output PNG (default: <run>/viz/curves.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct VizPrArgs {
    /// metrics_details.json, or a run directory holding eval/metrics_details.json.
    pub details: PathBuf,
    /// Output PNG (default: pr.png beside the details file).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Only these classes (comma-separated nuScenes detection names).
    #[arg(long, value_delimiter = ',')]
    pub classes: Vec<String>,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// Write an MCAP (foxglove.PointCloud + foxglove.SceneUpdate) here.
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// Write a binary little-endian PLY (x, y, z, intensity, red, green, blue, label) here.
    #[arg(long)]
    pub ply: Option<PathBuf>,
    /// Export a view of a pretraining dump (points, pseudo-instances, ghost voxels, boxes) instead of a scan.
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// View of the dump.
    #[arg(long, default_value_t = 0)]
    pub view: usize,
    /// Dilation kernel size for attaching ghost voxels to instances (default: the run's, else 5).
    #[arg(long)]
    pub ks: Option<usize>,
    #[command(flatten)]
    pub scan: ScanArgs,
}

#[derive(Args, Debug)]
pub struct ReportArgs {
    /// Run directories (pretrain, probe, finetune); a folder without run.json is searched one level down.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Markdown output; images go to <stem>_files/ beside it.
    #[arg(long, default_value = "report.md")]
    pub out: PathBuf,
    /// The evidence protocol's report: RUNS is one directory filled by `scripts/evidence`; per encoder
    /// mean ± sd over seeds, paired contrasts with bootstrap intervals over validation samples.
    #[arg(long)]
    pub evidence: bool,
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
    /// Write only the 13 tables (no ray casting, no point files) of `--scenes` scenes of
    /// `--scene-seconds` (2 keyframes a second, `--sweeps-per-keyframe` sweeps between): a
    /// trainval-sized table set for measuring what opening one costs.
    #[arg(long)]
    pub tables_only: bool,
    /// Objects a scene with `--tables-only` (nuScenes trainval: ≈ 76).
    #[arg(long, default_value_t = 80, requires = "tables_only")]
    pub objects_per_scene: usize,
    /// 32 (HDL-32E) or 16.
    #[arg(long)]
    pub beams: Option<usize>,
    /// Probability that a whole beam is dead in a scene.
    #[arg(long)]
    pub beam_drop: Option<f64>,
    #[arg(long, value_enum)]
    pub occlusion: Option<OcclusionArg>,
    /// World version: 2 (default without --config) adds flat.other forecourts, noise returns and void
    /// points in box overlaps; 1 is the world before them. A --config file without the key is 1.
    #[arg(long)]
    pub world_version: Option<u32>,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SynthFormat {
    /// A nuScenes tree (samples/, sweeps/, 13 tables, lidarseg/, panoptic/, maps/, truth/).
    Nuscenes,
    /// Waymo v1 segments (64-beam TOP range images, laser labels, poses) + gt.bin Objects.
    Waymo,
}

/// The job config and its overrides (`pretrain`, `probe`, `finetune`, `bench pretrain`).
#[derive(Args, Debug, Clone)]
pub struct ConfigArgs {
    /// YAML config (configs/pretrain/*.yaml: PretrainConfig's keys; configs/detect/*.yaml: DetectConfig's).
    #[arg(long)]
    pub config: PathBuf,
    /// Override a key: --set ssl.mask_ratio=0.7, --set optim.max_steps=100 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// Where a training job runs and what it does with bad scans (`pretrain`, `probe`, `finetune`).
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Run directory (default runs/<command>-<UTC stamp>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in DIR from its latest valid checkpoint (ckpt/LATEST; from step 0 if it has none yet).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Start a new run in a non-empty --run-dir, deleting what it holds.
    #[arg(long)]
    pub force: bool,
    /// A bad scan (unreadable, truncated, empty, non-finite): `error` stops naming it (default),
    /// `skip` leaves it out, listed in RUN/skipped_scans.jsonl (= --set loader.on_bad_scan=…).
    #[arg(long, value_enum)]
    pub on_bad_scan: Option<crate::data::loader::OnBadScan>,
}

impl ConfigArgs {
    /// The overrides, with `--on-bad-scan` as the `loader.on_bad_scan` key.
    pub fn overrides_with(&self, run: &RunArgs) -> Vec<String> {
        let mut o = self.overrides.clone();
        if let Some(p) = run.on_bad_scan {
            o.push(format!("loader.on_bad_scan={}", p.name()));
        }
        o
    }
}

#[derive(Args, Debug)]
pub struct PretrainArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Args, Debug)]
pub struct DistillArgs {
    /// The frozen teacher: a pretraining run directory, or its `encoder.safetensors` (the run's
    /// checkpoint supplies the Softmap and offset heads).
    #[arg(long)]
    pub teacher: PathBuf,
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub run: RunArgs,
}

/// The transfer task of `probe` / `finetune`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TransferTask {
    /// CenterPoint 3D detection, scored with the official metrics.
    Detect,
    /// Per-cell box extent on the frozen encoder's BEV features (issue 13's extent probe).
    Extent,
    /// Semantic segmentation over lidarseg's 16 classes (a `configs/seg/*.yaml` config): predictions
    /// of the val split in the devkit's layout and `eval/lidarseg_metrics.json`.
    Semseg,
    /// Panoptic segmentation: the semantic head plus centre offsets grouped into instances; both
    /// submission layouts, `eval/lidarseg_metrics.json` and `eval/panoptic_metrics.json`.
    Panoptic,
}

impl TransferTask {
    /// The value of `--task`.
    pub fn name(self) -> &'static str {
        match self {
            TransferTask::Detect => "detect",
            TransferTask::Extent => "extent",
            TransferTask::Semseg => "semseg",
            TransferTask::Panoptic => "panoptic",
        }
    }
}

#[derive(Args, Debug)]
pub struct DetectArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// What to train on the encoder: the CenterPoint detector, or (probe only) the extent probe, a
    /// small BEV head scored as AP on cells with and without LiDAR returns (`eval/extent_metrics.json`).
    #[arg(long, value_enum, default_value = "detect")]
    pub task: TransferTask,
    /// Pretrained encoder (`encoder.safetensors` of a pretrain run, Pointcept names).
    #[arg(long)]
    pub encoder: Option<PathBuf>,
    /// Labelled fraction of the training keyframes (0.001 | 0.01 | 0.1 | 1.0 in the paper's tables).
    #[arg(long)]
    pub label_fraction: Option<f64>,
    /// Seed (overrides the config's).
    #[arg(long)]
    pub seed: Option<u64>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Args, Debug)]
pub struct PredictArgs {
    /// A probe/finetune run directory (config.yaml + ckpt/).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Which checkpoint of the run: best (by validation) or last.
    #[arg(long, value_enum, default_value = "last")]
    pub which: crate::jobs::detect::Which,
    /// Input: a nuScenes dataroot, a folder of Waymo .tfrecord segments (or one), or .mcap log(s).
    #[arg(long)]
    pub input: PathBuf,
    /// Output by extension: .json (nuScenes results), .bin (Waymo Objects), .mcap (points + foxglove.SceneUpdate boxes).
    #[arg(long)]
    pub out: PathBuf,
    /// nuScenes input: table version folder (default: the only v1.0-* folder).
    #[arg(long)]
    pub version: Option<String>,
    /// nuScenes input: split (default all).
    #[arg(long, default_value = "all")]
    pub split: String,
    /// Sweeps a scan (default: as in training).
    #[arg(long)]
    pub sweeps: Option<usize>,
    /// MCAP input: point-cloud topic (default: the only one).
    #[arg(long)]
    pub topic: Option<String>,
    /// Device (auto | cpu | cuda:N).
    #[arg(long, default_value = "auto")]
    pub device: String,
    /// A bad scan (unreadable, truncated, empty, non-finite, a cut-off segment or log): `error` stops
    /// naming its file; `skip` predicts nothing for it and lists it in OUT.skipped_scans.jsonl.
    #[arg(long, value_enum, default_value = "error")]
    pub on_bad_scan: crate::data::loader::OnBadScan,
    /// Corrupt every scan first, as Robo3D's nuScenes-C: NAME:SEVERITY with NAME fog, wet-ground, snow,
    /// motion-blur, beam-missing, crosstalk, incomplete-echo or cross-sensor and SEVERITY 1 (light),
    /// 2 (moderate) or 3 (heavy); keyframe points only (docs/ROBUSTNESS.md).
    #[arg(long, value_parser = parse_corruption)]
    pub corrupt: Option<crate::data::corrupt::Corruption>,
}

fn parse_corruption(s: &str) -> std::result::Result<crate::data::corrupt::Corruption, String> {
    s.parse().map_err(|e: crate::error::CoreError| e.to_string())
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
    /// nuScenes-lidarseg mIoU (the devkit's LidarSegEval) of `PREDICTIONS/lidarseg/<split>/*.bin`:
    /// writes OUT/lidarseg_metrics.json.
    Lidarseg(EvalSegArgs),
    /// Panoptic nuScenes PQ / SQ / RQ, mIoU and PQ† (the devkit's NuScenesPanopticEval, task
    /// segmentation) of `PREDICTIONS/panoptic/<split>/*.npz`: writes OUT/panoptic_metrics.json.
    Panoptic(EvalPanopticArgs),
}

#[derive(Args, Debug)]
pub struct EvalSegArgs {
    #[arg(long)]
    pub dataroot: PathBuf,
    #[arg(long, default_value = "v1.0-mini")]
    pub version: String,
    #[arg(long, default_value = "mini_val")]
    pub split: String,
    /// The submission folder (holding lidarseg/<split>/ or panoptic/<split>/, and optionally
    /// <split>/submission.json).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct EvalPanopticArgs {
    #[command(flatten)]
    pub seg: EvalSegArgs,
    /// Ground-truth and predicted segments smaller than this are neither FN nor FP (the devkit's
    /// --min_inst_points).
    #[arg(long, default_value_t = crate::eval::seg::panoptic::MIN_INST_POINTS)]
    pub min_inst_points: u64,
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
    /// Also break the metrics down: `visibility` writes metrics_by_visibility.json beside the summary
    /// (AP per GT visibility level 1–4; predictions matched to another level's boxes are ignored).
    #[arg(long, value_enum)]
    pub by: Option<crate::tasks::eval::Breakdown>,
    /// Also write sample_matches.json.gz beside the summary: every prediction's outcome (TP / FP)
    /// per class and distance threshold, by sample, and the GT count of each sample (for every
    /// visibility level too with `--by visibility`): what a bootstrap over samples resamples, much
    /// smaller than the submission (`ghostpoint report --evidence` reads it).
    #[arg(long)]
    pub matches: bool,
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
    /// Open a nuScenes table set with every link check (what every command does first): seconds,
    /// row counts and the process's peak memory, as one JSON line.
    Tables(BenchTablesArgs),
}

#[derive(Args, Debug)]
pub struct BenchTablesArgs {
    #[arg(long)]
    pub dataroot: PathBuf,
    #[arg(long, default_value = "v1.0-trainval")]
    pub version: String,
}

#[derive(Args, Debug)]
pub struct BenchPretrainArgs {
    /// Pretraining YAML (model, ssl, data; `loader.batch_size` scans are used) and overrides.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Measured steps per method.
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// Unmeasured steps per method first.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Comma-separated methods.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "dos,pointins,ghostpoint")]
    pub methods: Vec<crate::ssl::config::Method>,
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
