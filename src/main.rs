use clap::Parser;

/// ghostpoint: self-supervised LiDAR pretraining (GhostPoint / DOS / PointINS) and 3D detection transfer.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    /// More log output (-v info, -vv debug, -vvv trace); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
}

fn main() {
    let cli = Cli::parse();
    let _ = cli.verbose;
}
