//! The job configs, one struct per `configs/` folder (`pretrain`, `detect`), with the paper's defaults
//! and their validation, and what reads a finished job back. The tasks (`crate::tasks`) run them;
//! `bench pretrain` and `predict` use them without importing another task.
pub mod detect;
pub mod distill;
pub mod pretrain;
pub mod seg;
