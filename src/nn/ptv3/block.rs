//! The PTv3 embedding stem (§A3) and the pre-norm transformer block with xCPE (§A4).
use crate::error::Result;
use crate::nn::attention::{AttnPrecision, SerializedAttention};
use crate::nn::layers::{drop_path, gelu, BatchNorm1d, DropPath, LayerNorm, Linear, SampleKeys, WeightInit};
use crate::nn::ptv3::level::SparseLevel;
use crate::nn::ptv3::timing::{self, Part};
use crate::nn::spconv::{ExecPolicy, SparseConv3d};
use crate::util::rng::Rng;
use tch::{nn, Tensor};

/// `embedding.stem`: SubMConv3d(k, no bias) → BatchNorm1d(eps 1e-3, momentum 0.01) → GELU.
#[derive(Debug)]
pub struct Embedding {
    pub conv: SparseConv3d,
    pub norm: BatchNorm1d,
}

impl Embedding {
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64, k: usize, init: WeightInit, exec: ExecPolicy) -> Result<Self> {
        let p = p / "stem";
        Ok(Embedding {
            conv: SparseConv3d::new(&(&p / "conv"), c_in, c_out, k, false, init)?.with_exec(exec),
            norm: BatchNorm1d::new(&(&p / "norm"), c_out)?,
        })
    }

    /// `x [N0, C_in] → [N0, C0]`.
    pub fn forward(&self, x: &Tensor, level: &SparseLevel, train: bool) -> Result<Tensor> {
        let map = level.kmap(self.conv.k)?;
        let t = timing::start();
        let y = self.conv.forward(x, &map)?;
        timing::stop(Part::SparseConv, t);
        Ok(gelu(&self.norm.forward(&y, train)?))
    }
}

/// Per-block settings fixed at construction.
#[derive(Debug, Clone, Copy)]
pub struct BlockSpec {
    pub channels: i64,
    pub heads: i64,
    pub patch: i64,
    pub mlp_ratio: f64,
    pub qkv_bias: bool,
    pub drop_path: f64,
    pub cpe_kernel: usize,
    /// Curve row this block attends along (`block index mod #orders`).
    pub order_row: i64,
    pub init: WeightInit,
    pub precision: AttnPrecision,
    pub exec: ExecPolicy,
}

/// xCPE: SubMConv3d(k3, bias) → Linear → LayerNorm (`cpe.0`, `cpe.1`, `cpe.2`).
#[derive(Debug)]
pub struct Cpe {
    pub conv: SparseConv3d,
    pub linear: Linear,
    pub norm: LayerNorm,
}

/// `mlp.0`: fc1 (C → rC) → GELU → fc2 (rC → C); dropouts are 0 in every config.
#[derive(Debug)]
pub struct Mlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

#[derive(Debug)]
pub struct Block {
    pub cpe: Cpe,
    pub norm1: LayerNorm,
    pub attn: SerializedAttention,
    pub norm2: LayerNorm,
    pub mlp: Mlp,
    pub drop_path: Option<DropPath>,
    pub spec: BlockSpec,
}

impl Block {
    pub fn new(p: &nn::Path, s: BlockSpec) -> Result<Self> {
        let c = s.channels;
        let hidden = (c as f64 * s.mlp_ratio) as i64;
        let cpe = p / "cpe";
        let mlp = p / "mlp" / "0";
        Ok(Block {
            cpe: Cpe {
                conv: SparseConv3d::new(&(&cpe / "0"), c, c, s.cpe_kernel, true, s.init)?.with_exec(s.exec),
                linear: Linear::new(&(&cpe / "1"), c, c, true, s.init)?,
                norm: LayerNorm::new(&(&cpe / "2"), c)?,
            },
            norm1: LayerNorm::new(&(p / "norm1" / "0"), c)?,
            attn: SerializedAttention::new(&(p / "attn"), c, s.heads, s.patch, s.qkv_bias, s.init, s.precision)?,
            norm2: LayerNorm::new(&(p / "norm2" / "0"), c)?,
            mlp: Mlp {
                fc1: Linear::new(&(&mlp / "fc1"), c, hidden, true, s.init)?,
                fc2: Linear::new(&(&mlp / "fc2"), hidden, c, true, s.init)?,
            },
            drop_path: DropPath::new(s.drop_path),
            spec: s,
        })
    }

    /// `x [N, C] → [N, C]` at `level`. `cpe_in` is what the xCPE convolves (normally `x`; PT-v3m1's
    /// first decoder block sees only the projected skip features).
    pub fn forward(&self, x: &Tensor, cpe_in: &Tensor, level: &SparseLevel, train: bool, rng: &mut Rng) -> Result<Tensor> {
        // 1. x ← x + LN(Linear(SubMConv(x)))   (no drop-path on this branch)
        let map = level.kmap(self.cpe.conv.k)?;
        let t = timing::start();
        let conv = self.cpe.conv.forward(cpe_in, &map)?; // [N, C]
        timing::stop(Part::SparseConv, t);
        let x = x + self.cpe.norm.forward(&self.cpe.linear.forward(&conv));
        // 2. x ← x + DropPath(Attn(LN1(x)))   along curve row `order_row`
        let ser = &level.ser;
        let r = self.spec.order_row % ser.rows() as i64;
        let patches = level.patches(self.spec.patch)?;
        let t = timing::start();
        let a = self.attn.forward(&self.norm1.forward(&x), &patches, &ser.order.f_get(r)?, &ser.inverse.f_get(r)?)?;
        timing::stop(Part::Attention, t);
        let samples = level.keys.as_deref().map(|keys| SampleKeys { counts: &level.counts, keys });
        let x = &x + drop_path(&self.drop_path, a, train, rng, samples)?;
        // 3. x ← x + DropPath(MLP(LN2(x)))
        let m = self.mlp.fc2.forward(&gelu(&self.mlp.fc1.forward(&self.norm2.forward(&x))));
        Ok(&x + drop_path(&self.drop_path, m, train, rng, samples)?)
    }
}
