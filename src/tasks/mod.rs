//! The jobs behind the subcommands. Each reads top to bottom: resolve config, build, loop, write.
pub mod bench;
pub mod bench_pretrain;
pub mod eval;
pub mod inspect;
pub mod pretrain;
pub mod synth;
