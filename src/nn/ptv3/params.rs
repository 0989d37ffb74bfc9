//! Parameter counts per module (for `ghostpoint model --config …`), for both modes.
use crate::error::Result;
use crate::nn::ptv3::config::{Ptv3Config, Ptv3Mode};
use crate::nn::ptv3::model::Ptv3;
use std::fmt;
use tch::{nn, Device};

/// Trainable parameters per module (embedding, each pooling / unpooling, each block) of the
/// encoder–decoder model, with the totals of both modes (the encoder-only model is the same minus
/// `dec.*`).
#[derive(Debug, Clone, PartialEq)]
pub struct ParamTable {
    pub rows: Vec<(String, i64)>,
    pub total_encoder_only: i64,
    pub total_with_decoder: i64,
}

impl ParamTable {
    /// Rows of a built model (grouped by module).
    pub fn of_model(model: &Ptv3) -> Vec<(String, i64)> {
        let mut rows: Vec<(String, i64)> = Vec::new();
        for e in model.pointcept_entries().into_iter().filter(|e| e.trainable) {
            let parts: Vec<&str> = e.name.split('.').collect();
            let module = if parts[0] == "embedding" { "embedding".to_string() } else { parts[..3].join(".") };
            match rows.last_mut() {
                Some((m, n)) if *m == module => *n += e.numel(),
                _ => rows.push((module, e.numel())),
            }
        }
        rows
    }

    /// Build the encoder–decoder model for `cfg` on the CPU and count.
    pub fn for_config(cfg: &Ptv3Config) -> Result<Self> {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = cfg.clone().with_mode(Ptv3Mode::EncoderDecoder);
        let model = tch::no_grad(|| Ptv3::new(&vs.root(), &cfg))?;
        let rows = Self::of_model(&model);
        let total_with_decoder = rows.iter().map(|r| r.1).sum();
        let total_encoder_only = rows.iter().filter(|r| !r.0.starts_with("dec.")).map(|r| r.1).sum();
        Ok(ParamTable { rows, total_encoder_only, total_with_decoder })
    }
}

impl fmt::Display for ParamTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<24} {:>12}", "module", "parameters")?;
        for (m, n) in &self.rows {
            writeln!(f, "{m:<24} {n:>12}")?;
        }
        writeln!(f, "{:<24} {:>12}", "total (encoder only)", self.total_encoder_only)?;
        write!(f, "{:<24} {:>12}", "total (with decoder)", self.total_with_decoder)
    }
}
