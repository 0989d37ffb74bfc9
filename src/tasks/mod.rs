//! The jobs behind the subcommands. Each reads top to bottom: resolve config, build, loop, write.
pub mod bench_loader;
pub mod bench_pretrain;
pub mod detect;
pub mod distill;
pub mod eval;
pub mod evidence;
pub mod export;
pub mod extent;
pub mod inspect;
pub mod predict;
pub mod pretrain;
pub mod report;
pub mod seg;
pub mod synth;
pub mod viz;
