use clap::Parser;
use ghostpoint::cli::{BenchCommand, Cli, Command, EvalCommand, OcclusionArg, SynthArgs, SynthFormat, VizCommand};
use ghostpoint::data::loader::LoaderConfig;
use ghostpoint::data::nuscenes::source::NuScenesView;
use ghostpoint::data::synth::SynthConfig;
use ghostpoint::tasks;
use ghostpoint::Result;
use ghostpoint_synth::nuscenes_tree::TreeSpec;

use tracing_subscriber::fmt::format::FmtSpan;

fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("ghostpoint={level},warn")));
    // -vv and above: every step's parts close with their busy time (`util::progress::timed`).
    let spans = if verbose >= 2 { FmtSpan::CLOSE } else { FmtSpan::NONE };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_span_events(spans)
        .try_init();
}

fn synth_config(a: &SynthArgs) -> Result<SynthConfig> {
    // Flags are overrides applied after the file and --set, so they win.
    let mut ov = a.overrides.clone();
    let mut push = |k: &str, v: Option<String>| {
        if let Some(v) = v {
            ov.push(format!("{k}={v}"));
        }
    };
    push("seed", a.seed.map(|v| v.to_string()));
    push("scenes", a.scenes.map(|v| v.to_string()));
    push("scene_seconds", a.scene_seconds.map(|v| v.to_string()));
    push("sweeps_per_keyframe", a.sweeps_per_keyframe.map(|v| v.to_string()));
    push("beams", a.beams.map(|v| v.to_string()));
    push("beam_drop", a.beam_drop.map(|v| v.to_string()));
    push(
        "occlusion",
        a.occlusion.map(|o| match o {
            OcclusionArg::Normal => "normal".to_string(),
            OcclusionArg::Heavy => "heavy".to_string(),
        }),
    );
    // New worlds are the newest version; a config file decides for itself (no key: version 1).
    let version = a.world_version.or(if a.config.is_none() { Some(ghostpoint::data::synth::WORLD_VERSION) } else { None });
    push("world_version", version.map(|v| v.to_string()));
    Ok(ghostpoint::config::load::<SynthConfig>(a.config.as_deref(), &ov)?)
}

/// `probe` / `finetune`: config (+ --seed, --label-fraction) → train → print where the run is.
fn detect(a: &ghostpoint::cli::DetectArgs, protocol: tasks::detect::Protocol) -> Result<()> {
    let mut overrides = a.config.overrides_with(&a.run);
    if let Some(s) = a.seed {
        overrides.push(format!("seed={s}"));
    }
    if let Some(f) = a.label_fraction {
        overrides.push(format!("label_fraction={f}"));
    }
    let seg_task = match a.task {
        ghostpoint::cli::TransferTask::Semseg => Some(tasks::seg::SegTask::Semseg),
        ghostpoint::cli::TransferTask::Panoptic => Some(tasks::seg::SegTask::Panoptic),
        _ => None,
    };
    check_config_kind(&a.config.config, seg_task.is_some())?;
    if let Some(task) = seg_task {
        let cfg: ghostpoint::jobs::seg::SegConfig = ghostpoint::config::load(Some(&a.config.config), &overrides)?;
        let args = tasks::seg::SegArgs { protocol, task, encoder: a.encoder.as_deref() };
        let dir = tasks::seg::run(cfg, args, a.run.run_dir.as_deref(), a.run.resume.as_deref(), a.run.force)?;
        let files = if task == tasks::seg::SegTask::Panoptic { "lidarseg_metrics.json, panoptic_metrics.json" } else { "lidarseg_metrics.json" };
        println!("{} --task {} finished: {} (eval/{files}, eval/predictions/, ckpt/, metrics.jsonl)", protocol.name(), task.name(), dir.display());
        return Ok(());
    }
    let cfg: tasks::detect::DetectConfig = ghostpoint::config::load(Some(&a.config.config), &overrides)?;
    if a.task == ghostpoint::cli::TransferTask::Extent {
        if protocol != tasks::detect::Protocol::Probe {
            return Err(ghostpoint::Error::config(
                "--task",
                "extent is a frozen-encoder probe: use `ghostpoint probe --task extent`",
            ));
        }
        let dir = tasks::extent::run(cfg, a.encoder.as_deref(), a.run.run_dir.as_deref(), a.run.resume.as_deref(), a.run.force)?;
        println!(
            "extent probe finished: {} (eval/extent_metrics.json, eval/extent_hist.safetensors, ckpt/, metrics.jsonl)",
            dir.display()
        );
        return Ok(());
    }
    let args = tasks::detect::DetectArgs { protocol, encoder: a.encoder.clone() };
    let dir = tasks::detect::run(cfg, args, a.run.run_dir.as_deref(), a.run.resume.as_deref(), a.run.force)?;
    println!("{} finished: {} (eval/, ckpt/, metrics.jsonl, val.jsonl, label_subset.json)", protocol.name(), dir.display());
    Ok(())
}

/// A detection config given to a segmentation task, or the reverse, is named as such (the typed load
/// would only report an unknown key).
fn check_config_kind(path: &std::path::Path, seg: bool) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let Ok(serde_yaml::Value::Mapping(top)) = serde_yaml::from_str::<serde_yaml::Value>(&text) else { return Ok(()) };
    let has = |k: &str| top.contains_key(serde_yaml::Value::from(k));
    let (is_det, is_seg) = (has("model"), has("encoder") && !has("model"));
    let msg = match (seg, is_det, is_seg) {
        (true, true, _) => "--task semseg / panoptic takes a segmentation config (configs/seg/*.yaml, with `encoder:` and `head:`); this one is a detection config (`model:`)",
        (false, _, true) => "--task detect / extent takes a detection config (configs/detect/*.yaml, with `model:`); this one is a segmentation config (`encoder:`): add --task semseg or --task panoptic",
        _ => return Ok(()),
    };
    Err(ghostpoint::Error::config(path.display().to_string(), msg))
}

fn run(cli: Cli) -> Result<()> {
    // Test hook for the panic → exit code 1 path (tests/cli.rs); no command panics on purpose.
    if std::env::var_os("GHOSTPOINT_TEST_PANIC").is_some() {
        panic!("GHOSTPOINT_TEST_PANIC is set");
    }
    // Launched as ranks (torchrun): pretraining, distillation and the transfer tasks (`probe`,
    // `finetune`) are data-parallel; the others would run WORLD_SIZE copies of the same job.
    if !matches!(cli.command, Command::Pretrain(_) | Command::Distill(_) | Command::Probe(_) | Command::Finetune(_)) {
        ghostpoint::train::dist::refuse_launch(cli.command.name())?;
    }
    match cli.command {
        Command::Synth(a) if a.format == SynthFormat::Waymo => {
            let sim = synth_config(&a)?;
            let spec = ghostpoint_synth::WaymoTreeSpec::for_cli(a.out.clone(), sim)?;
            let bar = ghostpoint::util::progress::bar(spec.sim.scenes as u64, "synth");
            let s = ghostpoint_synth::write_waymo_tree(&spec, &bar)?;
            bar.finish_and_clear();
            println!(
                "wrote {} (Waymo v1): {} segments ({} training, {} validation), {} frames, {} labels, {} points, {:.1} MB (simulate {:.1} s, write {:.1} s)",
                a.out.display(),
                s.segments,
                s.training_segments,
                s.validation_segments,
                s.frames,
                s.labels,
                s.points,
                s.bytes as f64 / 1e6,
                s.simulate_seconds,
                s.write_seconds
            );
        }
        Command::Synth(a) => {
            let sim = synth_config(&a)?;
            let (s, secs) = if a.tables_only {
                tasks::synth::tables_only(&a.out, &a.version, &sim, a.objects_per_scene)?
            } else {
                tasks::synth::run(&TreeSpec { out: a.out.clone(), version: a.version.clone(), sim })?
            };
            println!(
                "wrote {} ({}): {} scenes, {} keyframes, {} sweeps, {} annotations, {} points, {:.1} MB in {:.1} s{}",
                a.out.display(),
                a.version,
                s.scenes,
                s.samples,
                s.sweeps,
                s.annotations,
                s.points,
                s.bytes as f64 / 1e6,
                secs,
                if a.tables_only { " (tables only: no point files)" } else { "" }
            );
        }
        Command::Inspect(a) => {
            let report = tasks::inspect::inspect(&a.path, a.version.as_deref())?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
            } else {
                print!("{}", tasks::inspect::render(&report));
            }
        }
        Command::Pretrain(a) => {
            let overrides = a.config.overrides_with(&a.run);
            let cfg: ghostpoint::jobs::pretrain::PretrainConfig = ghostpoint::config::load(Some(&a.config.config), &overrides)?;
            let dir = tasks::pretrain::run(cfg, a.run.run_dir.as_deref(), a.run.resume.as_deref(), a.run.force)?;
            println!("pretraining finished: {} (encoder.safetensors, metrics.jsonl, ckpt/)", dir.display());
        }
        Command::Distill(a) => {
            let overrides = a.config.overrides_with(&a.run);
            let cfg: tasks::distill::DistillConfig = ghostpoint::config::load(Some(&a.config.config), &overrides)?;
            let dir = tasks::distill::run(cfg, &a.teacher, a.run.run_dir.as_deref(), a.run.resume.as_deref(), a.run.force)?;
            println!("distillation finished: {} (encoder.safetensors: the CNN, OpenPCDet names; metrics.jsonl, ckpt/)", dir.display());
        }
        Command::Probe(a) => detect(&a, tasks::detect::Protocol::Probe)?,
        Command::Finetune(a) => detect(&a, tasks::detect::Protocol::Finetune)?,
        Command::Predict(a) => match tasks::predict::predict(&a)? {
            tasks::predict::Predicted::Boxes(n) => {
                println!("{} boxes on {} scans → {}", n.boxes, n.scans, a.out.display());
                if let Some(list) = &n.skipped_list {
                    println!("{} bad scan(s) skipped, listed in {}", n.skipped, list.display());
                }
            }
            tasks::predict::Predicted::Labels { keyframes, task } => {
                println!("{} labels for every point of {keyframes} keyframes → {}", task.name(), a.out.display());
            }
        },
        Command::Model(a) => {
            use ghostpoint::nn::ModelFile;
            let path = std::path::Path::new(&a.config);
            let file =
                if path.exists() { ModelFile::load(path)? } else { ModelFile::Ptv3(ghostpoint::nn::ptv3::Ptv3Config::preset(&a.config)?) };
            match file {
                ModelFile::Ptv3(cfg) => print!("{}", ghostpoint::nn::ptv3::ParamTable::for_config(&cfg)?),
                ModelFile::Spunet(cfg) => print!("{}", ghostpoint::nn::spunet::param_table(&cfg)?),
            }
        }
        Command::Eval(EvalCommand::Nuscenes(a)) => {
            let (out_dir, summary) = match &a.out {
                Some(p) if p.extension().map(|e| e == "json").unwrap_or(false) => {
                    (p.parent().map(|d| d.to_path_buf()).unwrap_or_default(), Some(p.clone()))
                }
                Some(p) => (p.clone(), None),
                None => (a.results.parent().map(|d| d.to_path_buf()).unwrap_or_default(), None),
            };
            let ev =
                tasks::eval::eval_nuscenes(&a.dataroot, &a.version, &a.split, &a.results, a.config.as_deref(), &out_dir, a.by, a.matches)?;
            if let Some(s) = summary {
                let written = out_dir.join("metrics_summary.json");
                if s != written {
                    std::fs::rename(&written, &s).map_err(|e| ghostpoint::Error::io(&s, e))?;
                }
            }
            print!("{}", ghostpoint::eval::nuscenes::render_summary(&ev.metrics));
        }
        Command::Eval(EvalCommand::Lidarseg(a)) => {
            let m = tasks::eval::eval_lidarseg(&a.dataroot, &a.version, &a.split, &a.predictions, &a.out)?;
            print!("{}", ghostpoint::eval::seg::output::render_lidarseg(&m));
        }
        Command::Eval(EvalCommand::Panoptic(a)) => {
            let s = &a.seg;
            let m = tasks::eval::eval_panoptic(&s.dataroot, &s.version, &s.split, &s.predictions, &s.out, a.min_inst_points)?;
            print!("{}", ghostpoint::eval::seg::output::render_panoptic(&m));
        }
        Command::Eval(EvalCommand::Waymo(a)) => {
            let m = tasks::eval::eval_waymo(&a.gt, &a.pred, a.config.as_deref())?;
            if let Some(out) = &a.out {
                m.write_json(out)?;
            }
            print!("{}", m.render());
        }
        Command::Bench(BenchCommand::Pretrain(a)) => {
            let cfg: ghostpoint::jobs::pretrain::PretrainConfig =
                ghostpoint::config::load(Some(&a.config.config), &a.config.overrides)?;
            let r = tasks::bench_pretrain::bench_pretrain(&cfg, &a.methods, a.steps, a.warmup)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
            } else {
                print!("{}", tasks::bench_pretrain::render(&r));
                println!("{}", serde_json::to_string(&r).unwrap_or_default());
            }
        }
        Command::Bench(BenchCommand::Tables(a)) => {
            let t0 = std::time::Instant::now();
            let db = ghostpoint::data::nuscenes::db::NuScenesDb::load(&a.dataroot, &a.version)?;
            let secs = t0.elapsed().as_secs_f64();
            let hwm = ghostpoint::util::procstat::mem_mib("VmHWM:").unwrap_or(-1.0);
            println!(
                "{}",
                serde_json::json!({
                    "tool": "ghostpoint", "dataroot": a.dataroot, "version": a.version, "open_s": secs, "peak_rss_mib": hwm,
                    "scenes": db.scene.len(), "samples": db.sample.len(), "sample_data": db.sample_data.len(),
                    "annotations": db.sample_annotation.len(), "instances": db.instance.len(), "ego_poses": db.ego_pose.len(),
                })
            );
        }
        Command::Bench(BenchCommand::Loader(a)) => {
            let view =
                NuScenesView { dataroot: a.dataroot, version: a.version, split: a.split, sweeps: a.sweeps, point_labels: true };
            let cfg = LoaderConfig { batch_size: a.batch_size, workers: a.workers, ..Default::default() };
            cfg.validate("bench")?;
            let mut run = ghostpoint::util::rundir::RunDir::create("bench-loader", a.run_dir.as_deref())?;
            run.write_config(&serde_json::json!({"data": view, "loader": cfg, "epochs": a.epochs, "seed": a.seed}))?;
            let mut info = ghostpoint::util::rundir::RunInfo::new("bench loader");
            info.dataset = Some(format!("{} {} {}", view.dataroot.display(), view.version, view.split));
            run.write_info(&info)?;
            let r = tasks::bench_loader::bench_loader(view, cfg, a.epochs, a.seed)?;
            run.log_metrics(&r)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
            } else {
                println!(
                    "{}\n  {} scans in {:.2} s: {:.1} scans/s, {:.2} M points/s ({:.0} raw → {:.0} grid-sampled points a scan)\n  consumer waited {:.3} s; merge of one keyframe + sweeps ({} points): {:.2} ms (single thread)",
                    r["source"].as_str().unwrap_or(""),
                    r["scans"],
                    r["seconds"].as_f64().unwrap_or(0.0),
                    r["scans_per_s"].as_f64().unwrap_or(0.0),
                    r["points_per_s"].as_f64().unwrap_or(0.0) / 1e6,
                    r["raw_points_per_scan"].as_f64().unwrap_or(0.0),
                    r["grid_sampled_points_per_scan"].as_f64().unwrap_or(0.0),
                    r["consumer_wait_s"].as_f64().unwrap_or(0.0),
                    r["merge_points"],
                    r["merge_ms_per_keyframe_single_thread"].as_f64().unwrap_or(0.0),
                );
                if let Some(w) = r["warnings"].as_str() {
                    println!("  {w}");
                }
            }
        }
        // --- viz / export / report ---
        Command::Viz(VizCommand::Bev(a)) => {
            tasks::viz::bev(&a)?;
            println!("wrote {}", a.out.display());
        }
        Command::Viz(VizCommand::Dump(a)) => {
            let r = tasks::viz::dump(&a)?;
            println!("{} pseudo-instances, {} centroid arrows; wrote:", r.instances, r.arrows);
            for f in &r.files {
                println!("  {}", f.display());
            }
        }
        Command::Viz(VizCommand::Curves(a)) => println!("wrote {}", tasks::viz::curves(&a)?.display()),
        Command::Viz(VizCommand::Pr(a)) => println!("wrote {}", tasks::viz::pr(&a)?.display()),
        Command::Export(a) => {
            let s = tasks::export::run(&a)?;
            let clouds: Vec<String> = s.clouds.iter().map(|(t, n)| format!("{t} {n}")).collect();
            for p in a.mcap.iter().chain(a.ply.iter()) {
                println!("wrote {}: {} points ({}), {} boxes", p.display(), s.points, clouds.join(", "), s.boxes);
            }
        }
        Command::Report(a) if a.evidence => {
            let [dir] = a.runs.as_slice() else {
                return Err(ghostpoint::Error::config("--evidence", "takes exactly one directory (runs/evidence-<world>)"));
            };
            let out = tasks::evidence::run(dir, &a.out)?;
            println!("wrote {}", out.display());
        }
        Command::Report(a) => {
            let (out, n) = tasks::report::run(&a.runs, &a.out)?;
            println!("wrote {} ({n} runs)", out.display());
        }
    }
    Ok(())
}

/// Whether a closed stdout should end the command quietly (the default SIGPIPE action, exit status
/// 128 + 13 = 141 in shells, as `cat` and `ls` do). Training commands keep ignoring SIGPIPE so that a
/// closed pipe never kills a run between checkpoints; their few stdout lines then fail quietly.
fn dies_on_closed_stdout(cmd: &Command) -> bool {
    !matches!(cmd, Command::Pretrain(_) | Command::Probe(_) | Command::Finetune(_))
}

fn main() {
    let cli = Cli::parse();
    init_logging(cli.verbose);
    if dies_on_closed_stdout(&cli.command) {
        // SAFETY: setting a signal's disposition to the default is async-signal-safe and has no
        // preconditions; Rust's runtime set it to SIG_IGN before main.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    // A panic on the main thread is a bug: the hook prints where, this turns it into exit code 1 and
    // a one-line message instead of Rust's silent 101.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(cli))) {
        Ok(Ok(())) => {}
        Ok(Err(e @ ghostpoint::Error::Core(ghostpoint::error::CoreError::Interrupted { .. }))) => {
            eprintln!("{e}");
            std::process::exit(e.exit_code());
        }
        Ok(Err(e)) => {
            eprintln!("error: {e}");
            std::process::exit(e.exit_code());
        }
        Err(panic) => {
            let msg = ghostpoint::data::loader::panic_message(panic.as_ref());
            eprintln!("error: internal error (a bug; please report it with the command line): {msg}");
            std::process::exit(1);
        }
    }
}
