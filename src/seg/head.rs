//! The segmentation head on per-point encoder features.
//!
//! * `linear` (Sonata's and PointINS' linear probe): `Linear(C_up, 16)` on the up-cast features of
//!   each grid-sampled point (its level-L cell's `[C_L | C_{L+1} | …]` hypercolumn, gathered through
//!   the encoder's recorded `point_to_voxel`).
//! * `decoder` (the "lightweight decoder" probe): the same features concatenated with the encoder's
//!   stem embedding of the point (level 0, `C_0` channels: the fine detail the up-cast level lacks),
//!   then `Linear(C_up + C_0, hidden) → LayerNorm → GELU → Linear(hidden, 16)`.
//! * For panoptic segmentation a second branch of the same kind predicts each point's offset to its
//!   instance's centre (3 outputs). Sonata's and
//!   PointINS' papers name the probe without its layers; these are our assumption
//!   (docs/ARCHITECTURE.md, "Segmentation transfer").
use crate::error::Result;
use crate::nn::ptv3::Ptv3Output;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// The 16 trainable lidarseg classes (challenge classes 1–16; ignore is not predicted).
pub const SEG_CLASSES: i64 = 16;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum SegHeadConfig {
    Linear,
    Decoder { hidden: i64 },
}

impl Default for SegHeadConfig {
    fn default() -> Self {
        SegHeadConfig::Linear
    }
}

/// One output branch: linear or the lightweight decoder, `out` channels.
#[derive(Debug)]
enum Branch {
    Linear(nn::Linear),
    Decoder { fc1: nn::Linear, norm: nn::LayerNorm, fc2: nn::Linear },
}

impl Branch {
    fn new(p: &nn::Path, cfg: SegHeadConfig, c_up: i64, c_emb: i64, out: i64) -> Branch {
        match cfg {
            SegHeadConfig::Linear => Branch::Linear(nn::linear(p / "fc", c_up, out, Default::default())),
            SegHeadConfig::Decoder { hidden } => Branch::Decoder {
                fc1: nn::linear(p / "fc1", c_up + c_emb, hidden, Default::default()),
                norm: nn::layer_norm(p / "norm", vec![hidden], Default::default()),
                fc2: nn::linear(p / "fc2", hidden, out, Default::default()),
            },
        }
    }

    fn forward(&self, feat: &Tensor, emb: &Tensor) -> Result<Tensor> {
        Ok(match self {
            Branch::Linear(fc) => fc.forward(feat),
            Branch::Decoder { fc1, norm, fc2 } => {
                let x = Tensor::f_cat(&[feat.shallow_clone(), emb.shallow_clone()], 1)?; // [N_0, C_up + C_0]
                fc2.forward(&norm.forward(&fc1.forward(&x)).gelu("none"))
            }
        })
    }
}

/// The semantic branch (16 logits) and, for panoptic, the offset branch (3: the vector from a point
/// to its instance's centre, as PointINS' and the panoptic references' offset heads).
#[derive(Debug)]
pub struct SegHead {
    sem: Branch,
    offset: Option<Branch>,
}

/// What the head predicts for the grid-sampled points.
pub struct SegOutput {
    /// `[N_0, 16]`.
    pub logits: Tensor,
    /// `[N_0, 3]` (panoptic only).
    pub offset: Option<Tensor>,
}

impl SegHead {
    /// `c_up`: up-cast channels; `c_emb`: the stem's channels (used by the decoder); `panoptic` adds
    /// the offset branch (under `offset.*`; the semantic one is under `sem.*`).
    pub fn new(p: &nn::Path, cfg: SegHeadConfig, c_up: i64, c_emb: i64, panoptic: bool) -> SegHead {
        SegHead {
            sem: Branch::new(&(p / "sem"), cfg, c_up, c_emb, SEG_CLASSES),
            offset: panoptic.then(|| Branch::new(&(p / "offset"), cfg, c_up, c_emb, 3)),
        }
    }

    pub fn has_offset(&self) -> bool {
        self.offset.is_some()
    }

    pub fn forward(&self, out: &Ptv3Output) -> Result<SegOutput> {
        let feat = point_features(out)?; // [N_0, C_up]
        let emb = out.embedding.to_kind(Kind::Float);
        let offset = match &self.offset {
            Some(b) => Some(b.forward(&feat, &emb)?),
            None => None,
        };
        Ok(SegOutput { logits: self.sem.forward(&feat, &emb)?, offset })
    }
}

/// `[N_0, C_up]`: each grid-sampled point's up-cast features.
pub fn point_features(out: &Ptv3Output) -> Result<Tensor> {
    let up = out
        .upcast
        .as_ref()
        .ok_or_else(|| crate::error::Error::config("model.mode", "segmentation needs the encoder-only mode with up-casting"))?;
    Ok(up.feat.to_kind(Kind::Float).f_index_select(0, &up.point_to_voxel)?)
}
