//! `SerializedPooling` (Linear → segment max over stride-2 clusters → BN → GELU) and
//! `SerializedUnpooling` (GELU(BN(Linear(coarse)))[inverse] + GELU(BN(Linear(skip)))), §A7.
use crate::error::Result;
use crate::nn::layers::{gelu, BatchNorm1d, Linear, WeightInit};
use crate::nn::ptv3::config::UnpoolCpeInput;
use crate::nn::segment::{Clusters, Reduce};
use tch::{nn, Tensor};

/// `enc.enc{s}.down`: `proj`, `norm.0`.
#[derive(Debug)]
pub struct SerializedPooling {
    pub proj: Linear,
    pub norm: BatchNorm1d,
}

impl SerializedPooling {
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64, init: WeightInit) -> Result<Self> {
        Ok(SerializedPooling {
            proj: Linear::new(&(p / "proj"), c_in, c_out, true, init)?,
            norm: BatchNorm1d::new(&(p / "norm" / "0"), c_out)?,
        })
    }

    /// `x [N_s, C_in] → [N_{s+1}, C_out]` (Linear before the max).
    pub fn forward(&self, x: &Tensor, clusters: &Clusters, train: bool) -> Result<Tensor> {
        let pooled = clusters.reduce(&self.proj.forward(x), Reduce::Max)?; // [M, C_out]
        Ok(gelu(&self.norm.forward(&pooled, train)?))
    }
}

/// Unpooled features and what the next block's xCPE convolves.
pub struct Unpooled {
    pub feat: Tensor,
    pub cpe_in: Tensor,
}

/// `dec.dec{s}.up`: `proj.0` (Linear), `proj.1` (BN), `proj_skip.0`, `proj_skip.1`.
#[derive(Debug)]
pub struct SerializedUnpooling {
    pub proj: Linear,
    pub proj_norm: BatchNorm1d,
    pub proj_skip: Linear,
    pub proj_skip_norm: BatchNorm1d,
    pub cpe_input: UnpoolCpeInput,
}

impl SerializedUnpooling {
    pub fn new(p: &nn::Path, c_in: i64, c_skip: i64, c_out: i64, cpe_input: UnpoolCpeInput, init: WeightInit) -> Result<Self> {
        Ok(SerializedUnpooling {
            proj: Linear::new(&(p / "proj" / "0"), c_in, c_out, true, init)?,
            proj_norm: BatchNorm1d::new(&(p / "proj" / "1"), c_out)?,
            proj_skip: Linear::new(&(p / "proj_skip" / "0"), c_skip, c_out, true, init)?,
            proj_skip_norm: BatchNorm1d::new(&(p / "proj_skip" / "1"), c_out)?,
            cpe_input,
        })
    }

    /// `coarse [N_{s+1}, C_in]`, `skip [N_s, C_skip]`, `inverse [N_s]` → `[N_s, C_out]`.
    pub fn forward(&self, coarse: &Tensor, skip: &Tensor, inverse: &Tensor, train: bool) -> Result<Unpooled> {
        let up = gelu(&self.proj_norm.forward(&self.proj.forward(coarse), train)?); // [N_{s+1}, C_out]
        let skip = gelu(&self.proj_skip_norm.forward(&self.proj_skip.forward(skip), train)?); // [N_s, C_out]
        let feat = &skip + up.f_index_select(0, inverse)?;
        let cpe_in = match self.cpe_input {
            UnpoolCpeInput::Summed => feat.shallow_clone(),
            UnpoolCpeInput::SkipOnly => skip,
        };
        Ok(Unpooled { feat, cpe_in })
    }
}
