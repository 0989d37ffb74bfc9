//! Point Transformer V3 (Wu et al., CVPR 2024), following Pointcept `PT-v3m1`
//! (`point_transformer_v3m1_base.py` @ d74c646) with switches for the PT-v3m2 fixes (xCPE after
//! unpooling on the summed features, trunc-normal init) and Sonata's encoder-only up-cast.
//!
//! Data flow (§A0): serialize (4 shuffled curves) → stem (SubMConv k5 → BN → GELU) → per stage:
//! [serialized pooling] → blocks (xCPE → attention → MLP) → either the decoder (unpool + blocks back
//! to level 0) or the up-cast (concatenate unpooled deeper features onto parents down to level L).
//!
//! Deviations: patch attention reproduces Pointcept's flash semantics (fixed K; a sample with n ≤ K is
//! one short patch) on every device instead of the non-flash "shrink K for the whole batch" rule; the
//! xCPE after unpooling sees the summed features by default (m2; `unpool_cpe_input: skip-only` gives
//! m1); grid coordinates are shifted by a batch-wide origin aligned to the coarsest stride instead of
//! per sample, so pooled cells are `floor(grid / 2^s)` in the caller's frame; drop-path masks come
//! from the caller's [`Rng`].
use crate::config::Validate;
use crate::error::{Error, Result};
use crate::nn::attention::AttnPrecision;
use crate::nn::ptv3::batch::PointBatch;
use crate::nn::ptv3::block::{Block, BlockSpec, Embedding};
use crate::nn::ptv3::config::{Ptv3Config, Ptv3Mode};
use crate::nn::ptv3::level::{GivenPerms, Hierarchy};
use crate::nn::ptv3::pooling::{SerializedPooling, SerializedUnpooling};
use crate::nn::ptv3::timing;
use crate::util::rng::Rng;
use tch::{nn, Device, Tensor};

/// Encoder stage `enc{s}`: optional pooling from the previous level, then blocks.
#[derive(Debug)]
pub struct EncStage {
    pub down: Option<SerializedPooling>,
    pub blocks: Vec<Block>,
}

/// Decoder stage `dec{s}`: unpooling from level `s + 1`, then blocks.
#[derive(Debug)]
pub struct DecStage {
    pub level: usize,
    pub up: SerializedUnpooling,
    pub blocks: Vec<Block>,
}

#[derive(Debug)]
pub struct Ptv3 {
    pub cfg: Ptv3Config,
    pub embedding: Embedding,
    pub enc: Vec<EncStage>,
    /// Decoder stages in execution order (deepest first); empty in encoder-only mode.
    pub dec: Vec<DecStage>,
    pub device: Device,
    autocast: bool,
}

/// Features of one encoder level with its geometry.
#[derive(Debug)]
pub struct LevelOutput {
    /// `[N_s, C_s]` float32 encoder features after the stage's blocks.
    pub feat: Tensor,
    /// `[N_s, 3]` int64 cell coordinates in the caller's frame (`floor(grid / 2^s)`).
    pub grid: Tensor,
    /// `[N_s, 3]` float32 mean coordinate of the input points in each cell (voxel centre).
    pub coord: Tensor,
    /// `[N_s]` int64 sample index.
    pub batch: Tensor,
}

/// Up-cast features (encoder-only mode) at level `level` and the join keys.
#[derive(Debug)]
pub struct Upcast {
    pub level: usize,
    /// `[N_L, Σ_{s≥L} C_s]`, channels `[C_L | C_{L+1} | …]` (parent first, as Pointcept's concat).
    pub feat: Tensor,
    /// `[N_L, 3]` int64 cell coordinates (caller's frame), `[N_L, 3]` float mean coordinates, `[N_L]` batch.
    pub grid: Tensor,
    pub coord: Tensor,
    pub batch: Tensor,
    /// `[N_L]` int64 keys `batch << 48 | (x & 0xFFFF) << 32 | (y & 0xFFFF) << 16 | (z & 0xFFFF)` of the
    /// caller-frame cells ([`crate::geom::voxel::key_b`]); unique within a batch.
    pub key: Tensor,
    /// `[N_0]` int64: level-`L` row of every input point.
    pub point_to_voxel: Tensor,
}

#[derive(Debug)]
pub struct Ptv3Output {
    /// Encoder features per level (0 … S−1).
    pub levels: Vec<LevelOutput>,
    /// `pooling_inverse[s] [N_s]`: row of level `s + 1` containing each level-`s` cell.
    pub pooling_inverse: Vec<Tensor>,
    /// Encoder–decoder mode: `[N_0, dec_channels[0]]` per input point.
    pub decoder: Option<Tensor>,
    /// Encoder–decoder mode: every decoder stage's output in execution order (`dec{S−2}` … `dec0`,
    /// the last one is `decoder`), `[N_s, dec_channels[s]]`.
    pub decoder_stages: Vec<Tensor>,
    /// The stem's output `[N_0, enc_channels[0]]` (before the first stage's blocks).
    pub embedding: Tensor,
    /// Encoder-only mode: the up-cast features (at level `num_stages − 1 − up_cast_level`).
    pub upcast: Option<Upcast>,
}

impl Ptv3 {
    /// Build under `p` (Pointcept module names; see [`crate::nn::ptv3::export`] for the checkpoint
    /// mapping). Validates the config.
    pub fn new(p: &nn::Path, cfg: &Ptv3Config) -> Result<Self> {
        cfg.validate()?;
        let device = p.device();
        let cuda = device.is_cuda();
        let precision = if cfg.attn_bf16 && cuda { AttnPrecision::Bf16 } else { AttnPrecision::Native };
        let (enc_dp, dec_dp) = cfg.drop_path_schedule();
        let n_orders = cfg.orders.len() as i64;
        let spec = |c: i64, h: i64, k: i64, dp: f64, i: usize| BlockSpec {
            channels: c,
            heads: h,
            patch: k,
            mlp_ratio: cfg.mlp_ratio,
            qkv_bias: cfg.qkv_bias,
            drop_path: dp,
            cpe_kernel: cfg.cpe_kernel,
            order_row: i as i64 % n_orders,
            init: cfg.init,
            precision,
            exec: cfg.spconv_exec,
        };
        let embedding =
            Embedding::new(&(p / "embedding"), cfg.in_channels, cfg.enc_channels[0], cfg.stem_kernel, cfg.init, cfg.spconv_exec)?;
        let mut enc = Vec::new();
        #[allow(clippy::needless_range_loop)] // s indexes five per-stage lists
        for s in 0..cfg.num_stages() {
            let ps = p / "enc" / format!("enc{s}");
            let c = cfg.enc_channels[s];
            let down =
                if s > 0 { Some(SerializedPooling::new(&(&ps / "down"), cfg.enc_channels[s - 1], c, cfg.init)?) } else { None };
            let blocks = (0..cfg.enc_depths[s])
                .map(|i| {
                    Block::new(&(&ps / format!("block{i}")), spec(c, cfg.enc_num_head[s], cfg.enc_patch_size[s], enc_dp[s][i], i))
                })
                .collect::<Result<Vec<_>>>()?;
            enc.push(EncStage { down, blocks });
        }
        let mut dec = Vec::new();
        if cfg.mode == Ptv3Mode::EncoderDecoder {
            let s_max = cfg.num_stages() - 1;
            for s in (0..s_max).rev() {
                let ps = p / "dec" / format!("dec{s}");
                let c_in = if s + 1 == s_max { cfg.enc_channels[s_max] } else { cfg.dec_channels[s + 1] };
                let c = cfg.dec_channels[s];
                let up = SerializedUnpooling::new(&(&ps / "up"), c_in, cfg.enc_channels[s], c, cfg.unpool_cpe_input, cfg.init)?;
                let blocks = (0..cfg.dec_depths[s])
                    .map(|i| {
                        Block::new(
                            &(&ps / format!("block{i}")),
                            spec(c, cfg.dec_num_head[s], cfg.dec_patch_size[s], dec_dp[s][i], i),
                        )
                    })
                    .collect::<Result<Vec<_>>>()?;
                dec.push(DecStage { level: s, up, blocks });
            }
        }
        Ok(Ptv3 { cfg: cfg.clone(), embedding, enc, dec, device, autocast: cfg.autocast_bf16 && cuda })
    }

    /// Forward one batch. `rng` drives the curve shuffles and the drop-path masks (same seed, same
    /// input → same output); `train` selects batch statistics in BatchNorm and enables drop-path.
    pub fn forward(&self, batch: &PointBatch, rng: &mut Rng, train: bool) -> Result<Ptv3Output> {
        self.forward_with(batch, rng, train, None)
    }

    /// [`Self::forward`] with the curve-row permutations given instead of drawn (where the config
    /// shuffles), to replay another implementation's forward exactly (see [`GivenPerms`]).
    pub fn forward_with(&self, batch: &PointBatch, rng: &mut Rng, train: bool, given: Option<&GivenPerms>) -> Result<Ptv3Output> {
        let _span = tracing::debug_span!("ptv3", points = batch.len(), train).entered();
        if batch.channels() != self.cfg.in_channels {
            return Err(Error::data(
                "point batch",
                format!("{} feature channels, the model expects {}", batch.channels(), self.cfg.in_channels),
            ));
        }
        if batch.device() != self.device {
            return Err(Error::data("point batch", format!("batch on {:?}, model on {:?}", batch.device(), self.device)));
        }
        if self.autocast {
            tch::autocast(true, || self.forward_inner(batch, rng, train, given))
        } else {
            self.forward_inner(batch, rng, train, given)
        }
    }

    fn forward_inner(&self, batch: &PointBatch, rng: &mut Rng, train: bool, given: Option<&GivenPerms>) -> Result<Ptv3Output> {
        let cfg = &self.cfg;
        let t = timing::start();
        let h = Hierarchy::build(batch, cfg.num_stages(), &cfg.orders, cfg.shuffle_plan(), cfg.kmap, rng, given)?;
        timing::stop(timing::Part::Hierarchy, t);
        if train && h.levels.iter().any(|l| l.len() < 2) {
            return Err(Error::data(
                "point batch",
                "BatchNorm in training needs at least 2 cells at every level (the batch is too small)",
            ));
        }
        // Stem and encoder.
        let embedding = self.embedding.forward(&batch.feat, &h.levels[0], train)?; // [N0, C0]
        let mut x = embedding.shallow_clone();
        let mut enc_feats = Vec::with_capacity(self.enc.len());
        for (s, stage) in self.enc.iter().enumerate() {
            let level = &h.levels[s];
            if let Some(down) = &stage.down {
                x = down.forward(&x, &h.pools[s - 1], train)?; // [N_s, C_s]
            }
            for b in &stage.blocks {
                x = b.forward(&x, &x, level, train, rng)?;
            }
            enc_feats.push(x.shallow_clone());
        }
        // Decoder (encoder–decoder mode).
        let mut decoder_stages = Vec::with_capacity(self.dec.len());
        let decoder = if self.dec.is_empty() {
            None
        } else {
            let mut y = x.shallow_clone();
            for stage in &self.dec {
                let s = stage.level;
                let u = stage.up.forward(&y, &enc_feats[s], &h.pools[s].inverse, train)?; // [N_s, C_dec]
                let (mut feat, mut cpe_in) = (u.feat, u.cpe_in);
                for b in &stage.blocks {
                    feat = b.forward(&feat, &cpe_in, &h.levels[s], train, rng)?;
                    cpe_in = feat.shallow_clone();
                }
                y = feat;
                decoder_stages.push(y.shallow_clone());
            }
            Some(y)
        };
        // Up-cast (encoder-only mode).
        let upcast = match cfg.mode {
            Ptv3Mode::EncoderOnly { up_cast_level: steps } => {
                // Validated: steps < num_stages.
                let up_cast_level = cfg.num_stages() - 1 - steps;
                let mut f = x.shallow_clone();
                for s in (up_cast_level..cfg.num_stages() - 1).rev() {
                    f = Tensor::f_cat(&[enc_feats[s].shallow_clone(), f.f_index_select(0, &h.pools[s].inverse)?], 1)?;
                    // [N_s, C_s + C_up]
                }
                let l = &h.levels[up_cast_level];
                let grid = h.caller_grid(up_cast_level)?;
                Some(Upcast {
                    level: up_cast_level,
                    feat: f,
                    key: caller_keys(&l.batch, &grid)?,
                    grid,
                    coord: l.coord.shallow_clone(),
                    batch: l.batch.shallow_clone(),
                    point_to_voxel: h.inverse_to(up_cast_level)?,
                })
            }
            Ptv3Mode::EncoderDecoder => None,
        };
        let levels = enc_feats
            .into_iter()
            .enumerate()
            .map(|(s, feat)| {
                Ok(LevelOutput {
                    feat,
                    grid: h.caller_grid(s)?,
                    coord: h.levels[s].coord.shallow_clone(),
                    batch: h.levels[s].batch.shallow_clone(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let pooling_inverse = h.pools.iter().map(|p| p.inverse.shallow_clone()).collect();
        Ok(Ptv3Output { levels, pooling_inverse, decoder, decoder_stages, embedding, upcast })
    }

    /// Output channels: decoder level 0, or the up-cast width.
    pub fn out_channels(&self) -> i64 {
        match self.cfg.mode {
            Ptv3Mode::EncoderDecoder => self.cfg.dec_channels[0],
            Ptv3Mode::EncoderOnly { .. } => self.cfg.upcast_channels().unwrap_or(0),
        }
    }
}

/// `batch << 48 | (x & 0xFFFF) << 32 | (y & 0xFFFF) << 16 | (z & 0xFFFF)`, as `geom::voxel::key_b`.
pub fn caller_keys(batch: &Tensor, grid: &Tensor) -> Result<Tensor> {
    let f = |a: i64| -> Result<Tensor> { Ok(grid.f_select(1, a)?.f_bitwise_and(0xFFFFi64)?) };
    Ok(batch
        .f_mul_scalar(1i64 << 48)?
        .f_add(&f(0)?.f_mul_scalar(1i64 << 32)?)?
        .f_add(&f(1)?.f_mul_scalar(1i64 << 16)?)?
        .f_add(&f(2)?)?)
}
