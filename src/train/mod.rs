//! Training infrastructure shared by pretraining and detection: an AdamW whose state can be
//! checkpointed (tch's optimizers cannot save theirs), the lr and EMA schedules, the EMA teacher
//! update, gradient clipping, and the kit (optimiser config, train state, the optimizer-step block,
//! the NaN stop), crash-safe checkpoints (`ckpt`: step directories, manifests, pointers), and data parallelism over
//! c10d (`dist`); `view_loop`, the loop pretraining and distillation share.
pub mod adamw;
pub mod ckpt;
pub mod dist;
pub mod ema;
pub mod kit;
pub mod schedule;
pub mod view_loop;
