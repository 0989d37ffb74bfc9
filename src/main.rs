use clap::Parser;
use ghostpoint::cli::{BenchCommand, Cli, Command};
use ghostpoint::data::loader::LoaderConfig;
use ghostpoint::data::nuscenes::source::NuScenesView;
use ghostpoint::tasks;
use ghostpoint::Result;

fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("ghostpoint={level},warn")));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).try_init();
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Inspect(a) => {
            let report = tasks::inspect::inspect(&a.path, a.version.as_deref())?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
            } else {
                print!("{}", tasks::inspect::render(&report));
            }
        }
        Command::Bench(BenchCommand::Loader(a)) => {
            let view =
                NuScenesView { dataroot: a.dataroot, version: a.version, split: a.split, sweeps: a.sweeps, point_labels: true };
            let cfg = LoaderConfig { batch_size: a.batch_size, workers: a.workers, ..Default::default() };
            cfg.validate("bench")?;
            let r = tasks::bench::bench_loader(view, cfg, a.epochs, a.seed)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
            } else {
                println!(
                    "{}\n  {} scans in {:.2} s: {:.1} scans/s, {:.2} M points/s ({:.0} raw → {:.0} grid-sampled points a scan)\n  consumer waited {:.3} s; merge of one keyframe + sweeps: {:.2} ms (single thread)",
                    r["source"].as_str().unwrap_or(""),
                    r["scans"],
                    r["seconds"].as_f64().unwrap_or(0.0),
                    r["scans_per_s"].as_f64().unwrap_or(0.0),
                    r["points_per_s"].as_f64().unwrap_or(0.0) / 1e6,
                    r["raw_points_per_scan"].as_f64().unwrap_or(0.0),
                    r["grid_sampled_points_per_scan"].as_f64().unwrap_or(0.0),
                    r["consumer_wait_s"].as_f64().unwrap_or(0.0),
                    r["merge_ms_per_keyframe_single_thread"].as_f64().unwrap_or(0.0),
                );
                if let Some(w) = r["warnings"].as_str() {
                    println!("  {w}");
                }
            }
        }
    }
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    init_logging(cli.verbose);
    if let Err(e) = run(cli) {
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
