//! The networks of pretraining: the PTv3 encoder F (encoder-only, up-cast to the 0.2 m level), the
//! Softmap head H_sem and offset head H_off shared by both levels, and GhostPoint's predictor G: a
//! projection C → C_G, `depth` PTv3 blocks on the sparse neighbourhood set Q (xCPE on Q's own 0.2 m
//! grid, serialized patch attention), and a projection back to C so that the same heads read its
//! output (spec §6.1). The teacher is a second instance of the same struct in its own VarStore.
use crate::error::Result;
use crate::nn::attention::AttnPrecision;
use crate::nn::kmap::KmapBackend;
use crate::nn::layers::{Linear, WeightInit};
use crate::nn::ptv3::block::{Block, BlockSpec};
use crate::nn::ptv3::level::{Hierarchy, ShufflePlan};
use crate::nn::ptv3::{PointBatch, Ptv3, Ptv3Config};
use crate::nn::serialize::Curve;
use crate::nn::spconv::ExecPolicy;
use crate::nn::spunet::{SpUnet, SpUnetConfig};
use crate::ssl::config::{Method, SslConfig, TokenInit, Variant};
use crate::ssl::heads::{BoxHead, OffsetHead, SoftmapHead};
use crate::util::rng::Rng;
use tch::{nn, Kind, Tensor};

pub struct Predictor {
    pub proj_in: Linear,
    pub blocks: Vec<Block>,
    pub proj_out: Linear,
    /// The learnable mask token m ∈ R^C (mask-token initialisation only).
    pub mask_token: Option<Tensor>,
    orders: Vec<Curve>,
}

impl Predictor {
    pub fn new(p: &nn::Path, c: i64, ssl: &SslConfig, orders: &[Curve]) -> Result<Predictor> {
        let pc = &ssl.predictor;
        let cg = pc.channels as i64;
        let blocks = (0..pc.depth)
            .map(|i| {
                Block::new(
                    &(p / "blocks" / i),
                    BlockSpec {
                        channels: cg,
                        heads: pc.heads as i64,
                        patch: pc.patch as i64,
                        mlp_ratio: 4.0,
                        qkv_bias: true,
                        drop_path: 0.0,
                        cpe_kernel: 3,
                        order_row: i as i64,
                        init: WeightInit::TruncNormal,
                        precision: AttnPrecision::Native,
                        exec: ExecPolicy::Auto,
                    },
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let mask_token = match ssl.token_init {
            TokenInit::MaskToken => Some(p.var("mask_token", &[c], nn::Init::Randn { mean: 0.0, stdev: 0.02 })),
            TokenInit::Knn { .. } => None,
        };
        Ok(Predictor {
            proj_in: Linear::new(&(p / "proj_in"), c, cg, true, WeightInit::TruncNormal)?,
            blocks,
            proj_out: Linear::new(&(p / "proj_out"), cg, c, true, WeightInit::TruncNormal)?,
            mask_token,
            orders: orders.to_vec(),
        })
    }

    /// The mask token in the predictor width, `proj_in(m)` as `[1, C_G]` (mask-token initialisation only).
    pub fn mask_embedding(&self) -> Option<Tensor> {
        self.mask_token.as_ref().map(|m| self.proj_in.forward(&m.unsqueeze(0)))
    }

    /// G's blocks on Q: tokens already in the predictor width (`x0 [M, C_G]` = `proj_in(tokens)`)
    /// to the last block's output `[M, C_G]`. G's output is `proj_out` of it
    /// ([`SslNet::predicted_features`]); the heads read it with `proj_out` folded into their first
    /// layer ([`SslNet::heads_on_predicted`]). `cells` the 0.2 m cells of Q, `centres` their metric
    /// centres, `offsets` cumulative Q sizes per view (strictly increasing), `keys` the views' random
    /// keys (drop path per view; `None`: one stream).
    #[allow(clippy::too_many_arguments)]
    pub fn forward_blocks(
        &self,
        x0: &Tensor,
        cells: &[[i32; 3]],
        centres: &[[f32; 3]],
        offsets: &[usize],
        keys: Option<&[u64]>,
        rng: &mut Rng,
        train: bool,
    ) -> Result<Tensor> {
        let dummy = vec![0f32; cells.len()];
        let pb = PointBatch::from_rows(&dummy, 1, centres, cells, offsets, x0.device())?;
        let pb = match keys {
            Some(k) => pb.with_keys(k)?,
            None => pb,
        };
        let h = Hierarchy::build(&pb, 1, &self.orders, ShufflePlan::ALWAYS, KmapBackend::Auto, rng, None)?;
        let level = &h.levels[0];
        let mut x = x0.shallow_clone();
        for b in &self.blocks {
            x = b.forward(&x, &x, level, train, rng)?;
        }
        Ok(x)
    }
}

/// The pretrained encoder: PTv3, or CenterPoint's sparse CNN read at the loss cells (`ssl::cnn`).
pub enum SslEncoder {
    Ptv3(Ptv3),
    Cnn(SpUnet),
}

impl SslEncoder {
    pub fn device(&self) -> tch::Device {
        match self {
            SslEncoder::Ptv3(e) => e.device,
            SslEncoder::Cnn(c) => c.conv_input.conv.weight.device(),
        }
    }

    /// Write the encoder's weights: Pointcept names (PTv3) or OpenPCDet names (the CNN, found in
    /// the net's store `vs` under `encoder.`): what `probe` / `finetune --encoder` read.
    pub fn save(&self, vs: &nn::VarStore, path: &std::path::Path) -> Result<()> {
        match self {
            SslEncoder::Ptv3(e) => e.save_pointcept(path),
            SslEncoder::Cnn(_) => crate::nn::spunet::save_openpcdet_at(vs, "encoder.", path),
        }
    }

    /// Read such a file; every tensor the encoder has must be in it.
    pub fn load(&self, vs: &nn::VarStore, path: &std::path::Path) -> Result<()> {
        let rep = match self {
            SslEncoder::Ptv3(e) => e.load_pointcept(path)?,
            SslEncoder::Cnn(_) => crate::nn::spunet::load_openpcdet_at(vs, "encoder.", path)?,
        };
        rep.complete(path).map(|_| ())
    }
}

/// Encoder + heads (+ predictor for GhostPoint).
pub struct SslNet {
    pub encoder: SslEncoder,
    pub sem: SoftmapHead,
    pub off: OffsetHead,
    pub predictor: Option<Predictor>,
    /// "+Box regression" head (`ssl.box_regression`).
    pub boxes: Option<BoxHead>,
    /// Up-cast feature width C.
    pub channels: i64,
    /// The input grid and the loss level of the up-cast output.
    pub grid: crate::ssl::objective::LossGrid,
    /// A frozen teacher (distillation): its encoder runs in eval mode (running statistics, no drop
    /// path). False for pretraining's EMA teacher, which uses batch statistics like the student.
    pub frozen: bool,
}

impl SslNet {
    /// Build under `p`: `encoder.*` (Pointcept names), `sem.*`, `off.*`, `predictor.*`, `box.*`.
    pub fn new(p: &nn::Path, model: &Ptv3Config, ssl: &SslConfig, drop_path: f64) -> Result<SslNet> {
        Self::build(p, model, None, ssl, drop_path)
    }

    /// [`SslNet::new`], or with `cnn` the sparse CNN as the encoder (`encoder.*` with OpenPCDet
    /// names; its hypercolumns at the loss cells are the features, so `model` only sets the input
    /// grid, the loss level and the predictor's serialization orders).
    pub fn build(
        p: &nn::Path,
        model: &Ptv3Config,
        cnn: Option<&SpUnetConfig>,
        ssl: &SslConfig,
        drop_path: f64,
    ) -> Result<SslNet> {
        let mut mcfg = model.clone();
        mcfg.drop_path = drop_path;
        let up = mcfg.upcast_channels().ok_or_else(|| {
            crate::Error::config("model.mode", "pretraining needs the encoder-only mode with up-cast (type: encoder-only)")
        })?;
        let (encoder, channels) = match cnn {
            None => (SslEncoder::Ptv3(Ptv3::new(&(p / "encoder"), &mcfg)?), up),
            Some(c) => (SslEncoder::Cnn(SpUnet::new(&(p / "encoder"), c)?), crate::ssl::cnn::hypercolumn_channels(c)),
        };
        let sem = SoftmapHead::new(&(p / "sem"), channels, ssl.head_hidden as i64, ssl.head_embed as i64, ssl.prototypes as i64);
        let off = OffsetHead::new(&(p / "off"), channels, ssl.offset_hidden as i64);
        let predictor = match (ssl.method, ssl.variant) {
            (Method::Ghostpoint, Variant::KnnOnly) | (Method::Dos, _) | (Method::Pointins, _) => None,
            (Method::Ghostpoint, _) => Some(Predictor::new(&(p / "predictor"), channels, ssl, &mcfg.orders)?),
        };
        let boxes = ssl.box_regression.as_ref().map(|b| BoxHead::new(&(p / "box"), channels, b.hidden as i64));
        let grid = crate::ssl::objective::LossGrid::from_model(&mcfg)?;
        Ok(SslNet { encoder, sem, off, predictor, boxes, channels, grid, frozen: false })
    }

    /// G's output `[L, C]` from rows of its blocks' output `g` ([`Predictor::forward_blocks`]); rows
    /// already in C without a predictor (k-NN only).
    pub fn predicted_features(&self, g: &Tensor) -> Tensor {
        match &self.predictor {
            Some(p) => p.proj_out.forward(g),
            None => g.shallow_clone(),
        }
    }

    /// The Softmap and offset heads on G's output at rows `g` of its blocks' output: `sem(proj_out(g))`
    /// and `off(proj_out(g))` with `proj_out` folded into the heads' first layers (`ssl::heads`), so
    /// the rows are never C wide. Without a predictor, the heads on `g` itself.
    pub fn heads_on_predicted(&self, g: &Tensor) -> (Tensor, Tensor) {
        match &self.predictor {
            Some(p) => (self.sem.forward_after(g, &p.proj_out), self.off.forward_after(g, &p.proj_out)),
            None => (self.sem.forward(g), self.off.forward(g)),
        }
    }
}

/// Σ_j w_j · F[idx_j] for k-NN interpolation: `idx`/`w` are `[M, k]`.
pub fn interpolate(feat: &Tensor, idx: &[u32], w: &[f32], k: usize) -> Tensor {
    let m = (idx.len() / k.max(1)) as i64;
    let dev = feat.device();
    let idx_t = Tensor::from_slice(&idx.iter().map(|&i| i as i64).collect::<Vec<_>>()).to_device(dev);
    let w_t = Tensor::from_slice(w).to_device(dev).view([m, k as i64, 1]);
    let g = feat.index_select(0, &idx_t).view([m, k as i64, -1]); // [M, k, C]
    (g * w_t).sum_dim_intlist([1].as_slice(), false, Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::knn::knn_idw;

    /// The step interpolates tokens after the predictor's input projection; that equals projecting
    /// interpolated features because the projection is affine and the IDW weights sum to 1.
    #[test]
    fn interpolating_projections_equals_projecting_interpolations() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let ssl = SslConfig {
            predictor: crate::ssl::config::PredictorConfig { depth: 1, channels: 8, heads: 2, patch: 16 },
            ..Default::default()
        };
        let p = Predictor::new(&vs.root(), 12, &ssl, &[Curve::Z]).unwrap();
        let mut rng = Rng::new(1);
        let src: Vec<[f32; 3]> = (0..40).map(|_| [rng.range(0.0, 5.0) as f32, rng.range(0.0, 5.0) as f32, 0.0]).collect();
        let q: Vec<[f32; 3]> = (0..25).map(|_| [rng.range(0.0, 5.0) as f32, rng.range(0.0, 5.0) as f32, 0.3]).collect();
        let (idx, w) = knn_idw(&src, &q, 3);
        let feat = Tensor::randn([40, 12], (Kind::Float, tch::Device::Cpu));
        let a = p.proj_in.forward(&interpolate(&feat, &idx, &w, 3));
        let b = interpolate(&p.proj_in.forward(&feat), &idx, &w, 3);
        let err = (&a - &b).abs().max().double_value(&[]);
        assert!(err < 1e-5, "{err}");
    }
}
