//! PTv3 configuration: Pointcept `PT-v3m1` defaults (nuScenes / Waymo base, spec §A8) with the m2
//! fixes behind switches, and the `tiny` preset for tests and CPU demos.
use crate::config::{check_range, Validate};
use crate::error::{Error, Result};
use crate::nn::kmap::KmapBackend;
use crate::nn::layers::WeightInit;
use crate::nn::serialize::Curve;
use crate::nn::spconv::ExecPolicy;
use serde::{Deserialize, Serialize};

/// Encoder–decoder (segmentation-style, full resolution output) or encoder-only with up-casting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Ptv3Mode {
    /// Pointcept `enc_mode=False`: U-Net decoder back to level 0.
    EncoderDecoder,
    /// Pointcept `enc_mode=True` + Sonata up-cast: the deepest features are unpooled and concatenated
    /// onto their parents (`[parent, child]` channel order) `up_cast_level` times, as Sonata counts
    /// it: the output level is `num_stages − 1 − up_cast_level` (5 stages, 2 steps → level 2, stride 4).
    EncoderOnly { up_cast_level: usize },
}

/// What the first decoder block's xCPE convolves after an unpooling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UnpoolCpeInput {
    /// PT-v3m2 (recommended, §A6): the summed `skip + up` features.
    Summed,
    /// PT-v3m1 as released: only the projected skip features (the sparse tensor is not refreshed).
    SkipOnly,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ptv3Config {
    /// Input grid size (m): GridSample's cell, and the level-0 cell of the encoder (Pointcept: 0.05).
    /// Level `l` cells are `grid_size · 2^l` wide, so the up-cast output (the pretraining loss level
    /// and the detector's point level) sits at `grid_size · 2^(stages − 1 − up_cast_level)`.
    pub grid_size: f64,
    /// Input feature channels: ours `[x, y, z, intensity/255, Δt]` = 5; Pointcept's nuScenes 4.
    pub in_channels: i64,
    /// Serialization curves (§A2); block `i` of a stage uses row `i mod len`.
    pub orders: Vec<Curve>,
    /// Shuffle the order rows at every forward (Pointcept does, also in eval) and, unless
    /// `shuffle_pooled_orders` says otherwise, after every pooling.
    pub shuffle_orders: bool,
    /// Shuffle after every pooling; unset = as `shuffle_orders`. Pointcept PT-v3m1 shuffles there
    /// even with `shuffle_orders: false` (its `SerializedPooling` keeps its own default of `True`),
    /// so the `pointcept-m1` preset sets `true`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shuffle_pooled_orders: Option<bool>,
    /// Stem SubMConv3d kernel (§A3: 5).
    pub stem_kernel: usize,
    /// xCPE SubMConv3d kernel (§A4: 3).
    pub cpe_kernel: usize,
    /// Blocks per encoder stage; its length is the number of stages (pooling stride 2 between stages).
    pub enc_depths: Vec<usize>,
    pub enc_channels: Vec<i64>,
    pub enc_num_head: Vec<i64>,
    /// Patch size K per stage (§A5).
    pub enc_patch_size: Vec<i64>,
    /// Decoder stages 0..S−2 (used in encoder–decoder mode only).
    pub dec_depths: Vec<usize>,
    pub dec_channels: Vec<i64>,
    pub dec_num_head: Vec<i64>,
    pub dec_patch_size: Vec<i64>,
    pub mlp_ratio: f64,
    pub qkv_bias: bool,
    /// Stochastic depth, linspace(0, drop_path) over encoder blocks and over decoder blocks (§A4).
    pub drop_path: f64,
    pub mode: Ptv3Mode,
    pub unpool_cpe_input: UnpoolCpeInput,
    /// `torch-default` (m1) or `trunc-normal` (std 0.02, m2).
    pub init: WeightInit,
    /// Kernel-map builder (auto: hash on CPU, sorted keys on CUDA).
    pub kmap: KmapBackend,
    /// Sparse-conv execution (auto: pairs on CPU; on CUDA im2col for small column matrices, pairs
    /// for large ones; see `ExecPolicy`).
    pub spconv_exec: ExecPolicy,
    /// Run SDPA in bf16 on CUDA (as Pointcept's flash path); ignored on CPU.
    pub attn_bf16: bool,
    /// Wrap the forward in bf16 autocast on CUDA; ignored on CPU.
    pub autocast_bf16: bool,
}

impl Default for Ptv3Config {
    /// GhostPoint's backbone: nuScenes-base sizes, 5 input channels, encoder-only with up-cast level 2.
    fn default() -> Self {
        Ptv3Config { mode: Ptv3Mode::EncoderOnly { up_cast_level: 2 }, ..Self::nuscenes_base() }
    }
}

impl Ptv3Config {
    /// Pointcept `semseg-pt-v3m1-0-base` for nuScenes/Waymo (§A8), with our 5 input channels and the
    /// decoder (encoder–decoder mode).
    pub fn nuscenes_base() -> Self {
        Ptv3Config {
            grid_size: 0.05,
            in_channels: 5,
            orders: Curve::ALL.to_vec(),
            shuffle_orders: true,
            shuffle_pooled_orders: None,
            stem_kernel: 5,
            cpe_kernel: 3,
            enc_depths: vec![2, 2, 2, 6, 2],
            enc_channels: vec![32, 64, 128, 256, 512],
            enc_num_head: vec![2, 4, 8, 16, 32],
            enc_patch_size: vec![1024; 5],
            dec_depths: vec![2, 2, 2, 2],
            dec_channels: vec![64, 64, 128, 256],
            dec_num_head: vec![4, 4, 8, 16],
            dec_patch_size: vec![1024; 4],
            mlp_ratio: 4.0,
            qkv_bias: true,
            drop_path: 0.3,
            mode: Ptv3Mode::EncoderDecoder,
            unpool_cpe_input: UnpoolCpeInput::Summed,
            init: WeightInit::TorchDefault,
            kmap: KmapBackend::Auto,
            spconv_exec: ExecPolicy::Auto,
            attn_bf16: true,
            autocast_bf16: false,
        }
    }

    /// Small model for tests and CPU demos (head dim 16 as in base, one block a stage, K = 64).
    pub fn tiny() -> Self {
        Ptv3Config {
            enc_depths: vec![1; 5],
            enc_channels: vec![16, 32, 64, 128, 256],
            enc_num_head: vec![1, 2, 4, 8, 16],
            enc_patch_size: vec![64; 5],
            dec_depths: vec![1; 4],
            dec_channels: vec![32, 32, 64, 128],
            dec_num_head: vec![2, 2, 4, 8],
            dec_patch_size: vec![64; 4],
            drop_path: 0.1,
            ..Self::nuscenes_base()
        }
    }

    /// Pointcept's released PT-v3m1 (`semseg-pt-v3m1-0-base`, nuScenes), quirks included, for
    /// loading Pointcept / Sonata checkpoints and reproducing their outputs (each switch is listed in
    /// docs/ARCHITECTURE.md, "Pointcept PT-v3m1 compatibility"):
    /// * 4 input channels `[x, y, z, intensity / 255]` (ours add Δt);
    /// * the first decoder block's xCPE convolves the projected skip features only
    ///   (`unpool_cpe_input: skip-only`: m1 does not refresh its sparse tensor after the sum);
    /// * the curve rows are shuffled after every pooling, whatever `shuffle_orders` says
    ///   (`shuffle_pooled_orders: true`).
    pub fn pointcept_m1() -> Self {
        Ptv3Config {
            in_channels: 4,
            unpool_cpe_input: UnpoolCpeInput::SkipOnly,
            shuffle_pooled_orders: Some(true),
            ..Self::nuscenes_base()
        }
    }

    /// Preset by name (`tiny`, `nuscenes-base`, `pointcept-m1`).
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "tiny" => Ok(Self::tiny()),
            "nuscenes-base" | "base" => Ok(Self::nuscenes_base()),
            "pointcept-m1" => Ok(Self::pointcept_m1()),
            _ => Err(Error::config(
                "model.preset",
                format!("unknown preset {name:?} (expected tiny | nuscenes-base | pointcept-m1)"),
            )),
        }
    }

    /// Where the curve rows are permuted (see `shuffle_orders`, `shuffle_pooled_orders`).
    pub fn shuffle_plan(&self) -> crate::nn::ptv3::level::ShufflePlan {
        crate::nn::ptv3::level::ShufflePlan {
            input: self.shuffle_orders,
            pooled: self.shuffle_pooled_orders.unwrap_or(self.shuffle_orders),
        }
    }

    pub fn num_stages(&self) -> usize {
        self.enc_depths.len()
    }

    /// Level of the up-cast output in encoder-only mode (`num_stages − 1 − up_cast_level`).
    pub fn upcast_target_level(&self) -> Option<usize> {
        match self.mode {
            Ptv3Mode::EncoderOnly { up_cast_level } => self.num_stages().checked_sub(1 + up_cast_level),
            Ptv3Mode::EncoderDecoder => None,
        }
    }

    pub fn with_mode(mut self, mode: Ptv3Mode) -> Self {
        self.mode = mode;
        self
    }

    /// Cell edge (m) of the up-cast output (encoder-only mode): `grid_size · 2^level`.
    pub fn upcast_cell(&self) -> Option<f64> {
        self.upcast_target_level().map(|l| self.grid_size * (1u64 << l) as f64)
    }

    /// Channels of the up-cast features (encoder-only mode): `Σ_{s ≥ L} enc_channels[s]`.
    pub fn upcast_channels(&self) -> Option<i64> {
        match self.mode {
            Ptv3Mode::EncoderOnly { up_cast_level } => {
                Some(self.enc_channels[self.num_stages().saturating_sub(1 + up_cast_level)..].iter().sum())
            }
            Ptv3Mode::EncoderDecoder => None,
        }
    }

    /// Drop-path rate of every encoder block (per stage) and decoder block (per stage), §A4.
    pub fn drop_path_schedule(&self) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let lin = |n: usize| -> Vec<f64> {
            match n {
                0 => vec![],
                1 => vec![0.0],
                _ => (0..n).map(|i| self.drop_path * i as f64 / (n - 1) as f64).collect(),
            }
        };
        let split = |rates: Vec<f64>, depths: &[usize]| -> Vec<Vec<f64>> {
            let mut out = Vec::new();
            let mut start = 0;
            for &d in depths {
                out.push(rates[start..start + d].to_vec());
                start += d;
            }
            out
        };
        let enc = split(lin(self.enc_depths.iter().sum()), &self.enc_depths);
        let mut dec = split(lin(self.dec_depths.iter().sum()), &self.dec_depths);
        for d in dec.iter_mut() {
            d.reverse();
        }
        (enc, dec)
    }
}

fn check_len<T>(key: &str, v: &[T], n: usize) -> Result<()> {
    if v.len() == n {
        Ok(())
    } else {
        Err(Error::config(key, format!("has {} entries, expected {n} (one per stage)", v.len())))
    }
}

/// A config file holding only the network (`ghostpoint model --config …`): keys at the top level.
impl Validate for Ptv3Config {
    fn validate(&self) -> ghostpoint_core::Result<()> {
        self.validate_at("").map_err(Into::into)
    }
}

impl Ptv3Config {
    /// Range and shape checks; errors name each key under `at`, the caller's path to this config
    /// (`model` in pretraining, `model.encoder` in detection, `` for a file of its own).
    pub fn validate_at(&self, at: &str) -> Result<()> {
        let key = |name: &str| if at.is_empty() { name.to_string() } else { format!("{at}.{name}") };
        let s = self.num_stages();
        if s == 0 || s > 8 {
            return Err(Error::config(key("enc_depths"), format!("{s} stages; expected 1 to 8")));
        }
        check_range(&key("grid_size"), self.grid_size, 0.0, 10.0, false, true)?;
        if self.in_channels < 1 {
            return Err(Error::config(key("in_channels"), format!("{} must be ≥ 1", self.in_channels)));
        }
        if self.orders.is_empty() {
            return Err(Error::config(key("orders"), "at least one serialization order is needed"));
        }
        for (name, k) in [("stem_kernel", self.stem_kernel), ("cpe_kernel", self.cpe_kernel)] {
            if k % 2 == 0 || k > 5 {
                return Err(Error::config(key(name), format!("{k} must be 1, 3 or 5 (odd, ≤ 5)")));
            }
        }
        check_len(&key("enc_channels"), &self.enc_channels, s)?;
        check_len(&key("enc_num_head"), &self.enc_num_head, s)?;
        check_len(&key("enc_patch_size"), &self.enc_patch_size, s)?;
        check_stages(&key("enc"), &self.enc_channels, &self.enc_num_head, &self.enc_patch_size)?;
        check_range(&key("mlp_ratio"), self.mlp_ratio, 0.0, 64.0, false, true)?;
        check_range(&key("drop_path"), self.drop_path, 0.0, 1.0, true, false)?;
        match self.mode {
            Ptv3Mode::EncoderDecoder => {
                check_len(&key("dec_depths"), &self.dec_depths, s - 1)?;
                check_len(&key("dec_channels"), &self.dec_channels, s - 1)?;
                check_len(&key("dec_num_head"), &self.dec_num_head, s - 1)?;
                check_len(&key("dec_patch_size"), &self.dec_patch_size, s - 1)?;
                check_stages(&key("dec"), &self.dec_channels, &self.dec_num_head, &self.dec_patch_size)?;
            }
            Ptv3Mode::EncoderOnly { up_cast_level } => {
                if up_cast_level >= s {
                    return Err(Error::config(
                        key("mode.up_cast_level"),
                        format!("{up_cast_level} up-cast steps need more than {up_cast_level} stages (have {s})"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Per-stage checks of the `{prefix}_channels` / `_num_head` / `_patch_size` lists (`prefix` with
/// its key path, e.g. `model.enc`).
fn check_stages(prefix: &str, channels: &[i64], heads: &[i64], patch: &[i64]) -> Result<()> {
    for i in 0..channels.len() {
        if channels[i] < 1 {
            return Err(Error::config(format!("{prefix}_channels[{i}]"), format!("{} must be ≥ 1", channels[i])));
        }
        if heads[i] < 1 || channels[i] % heads[i] != 0 {
            return Err(Error::config(
                format!("{prefix}_channels[{i}]"),
                format!("{} is not divisible by {prefix}_num_head[{i}] = {}", channels[i], heads[i]),
            ));
        }
        if patch[i] < 1 {
            return Err(Error::config(format!("{prefix}_patch_size[{i}]"), format!("{} must be ≥ 1", patch[i])));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_errors_name_keys() {
        Ptv3Config::default().validate().unwrap();
        Ptv3Config::tiny().validate().unwrap();
        Ptv3Config::nuscenes_base().validate().unwrap();
        let mut c = Ptv3Config::nuscenes_base();
        c.enc_channels[3] = 250;
        // Keys carry the caller's path: pretraining's `model`, detection's `model.encoder`, none for
        // a file of its own (`ghostpoint model`).
        let e = c.validate_at("model").unwrap_err().to_string();
        assert!(e.contains("model.enc_channels[3]") && e.contains("model.enc_num_head[3] = 16"), "{e}");
        let e = c.validate_at("model.encoder").unwrap_err().to_string();
        assert!(e.contains("config error: model.encoder.enc_channels[3]") && e.contains("model.encoder.enc_num_head[3]"), "{e}");
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("config error: enc_channels[3]: ") && !e.contains("model."), "{e}");
        let c = Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 5 });
        assert!(c.validate_at("model").unwrap_err().to_string().contains("model.mode.up_cast_level"));
        let mut c = Ptv3Config::tiny();
        c.dec_depths.pop();
        assert!(c.validate_at("model").unwrap_err().to_string().contains("model.dec_depths"));
        assert_eq!(Ptv3Config::default().upcast_channels(), Some(896));
        let y = "mode: {type: encoder-only, up_cast_level: 1}\nenc_depths: [1, 1]\nenc_channels: [8, 16]\nenc_num_head: [1, 1]\nenc_patch_size: [4, 4]\norders: [z, hilbert-trans]\n";
        let c: Ptv3Config = serde_yaml::from_str(y).unwrap();
        c.validate().unwrap();
        assert_eq!(c.orders, vec![Curve::Z, Curve::HilbertTrans]);
        assert_eq!((c.upcast_target_level(), c.upcast_channels()), (Some(0), Some(24)));
        assert!(serde_yaml::from_str::<Ptv3Config>("orders: [zz]").is_err());
    }

    #[test]
    fn checked_in_yaml_configs_parse_to_the_presets() {
        let parse = |y: &str| -> Ptv3Config {
            let c: Ptv3Config = serde_yaml::from_str(y).unwrap();
            c.validate().unwrap();
            c
        };
        let base = parse(include_str!("../../../configs/model/ptv3-nuscenes-base.yaml"));
        assert_eq!(base, Ptv3Config::default());
        let seg = parse(include_str!("../../../configs/model/ptv3-nuscenes-base-segdec.yaml"));
        assert_eq!(seg, Ptv3Config::nuscenes_base());
        let m1 = parse(include_str!("../../../configs/model/ptv3-pointcept-m1.yaml"));
        assert_eq!(m1, Ptv3Config::pointcept_m1());
        assert_eq!(m1.shuffle_plan(), crate::nn::ptv3::level::ShufflePlan::ALWAYS);
        let no_input_shuffle = Ptv3Config { shuffle_orders: false, ..m1 };
        assert_eq!(no_input_shuffle.shuffle_plan(), crate::nn::ptv3::level::ShufflePlan { input: false, pooled: true });
        let tiny = parse(include_str!("../../../configs/model/ptv3-tiny.yaml"));
        assert_eq!(tiny, Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 2 }));
    }

    #[test]
    fn drop_path_schedule_matches_the_spec() {
        let (enc, dec) = Ptv3Config::nuscenes_base().drop_path_schedule();
        let r = |v: f64| (v * 1e4).round() / 1e4;
        assert_eq!(enc[0].iter().map(|&v| r(v)).collect::<Vec<_>>(), vec![0.0, 0.0231]);
        assert_eq!(enc[3].iter().map(|&v| r(v)).collect::<Vec<_>>(), vec![0.1385, 0.1615, 0.1846, 0.2077, 0.2308, 0.2538]);
        assert_eq!(enc[4].iter().map(|&v| r(v)).collect::<Vec<_>>(), vec![0.2769, 0.3]);
        assert_eq!(dec[3].iter().map(|&v| r(v)).collect::<Vec<_>>(), vec![0.3, 0.2571]);
        assert_eq!(dec[0].iter().map(|&v| r(v)).collect::<Vec<_>>(), vec![0.0429, 0.0]);
    }
}
