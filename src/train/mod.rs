//! Training infrastructure shared by pretraining and detection: an AdamW whose state can be
//! checkpointed (tch's optimizers cannot save theirs), the EMA teacher update, gradient clipping.
pub mod adamw;
pub mod ema;
