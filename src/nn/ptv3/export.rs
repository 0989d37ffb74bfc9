//! Checkpoint names and layouts: the mapping between our variables and Pointcept's `state_dict` of
//! `PT-v3m1` (PointSequential child names: `cpe.0/1/2`, `norm1.0`, `mlp.0.fc1`, `down.norm.0`,
//! `up.proj.0/1`, …). Internal names equal Pointcept's except the sparse-conv kernels, stored as
//! `…kernel [k³, C_in, C_out]` here and exported as `…weight [C_out, kx, ky, kz, C_in]` (spconv 2.x).
//! BatchNorm's `num_batches_tracked` is not tracked here: it is written as 0 (Pointcept's momentum is
//! fixed, so PyTorch never reads it) and ignored on load.
use crate::error::{Error, IoContext, Result};
use crate::nn::layers::{BatchNorm1d, LayerNorm, Linear};
use crate::nn::ptv3::block::Block;
use crate::nn::ptv3::model::Ptv3;
use crate::nn::spconv::{kernel_from_spconv, kernel_to_spconv, SparseConv3d};
use std::path::Path;
use tch::{Device, Kind, Tensor};

/// How a variable is laid out in the checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    Same,
    /// Internal `[k³, C_in, C_out]` ↔ spconv `[C_out, k, k, k, C_in]`.
    SpconvKernel {
        k: usize,
    },
    /// BatchNorm `num_batches_tracked` (int64 scalar, no variable).
    BnCounter,
}

/// One checkpoint entry (Pointcept name) and the variable behind it.
#[derive(Debug)]
pub struct Entry {
    pub name: String,
    pub var: Option<Tensor>,
    pub layout: Layout,
    /// Counted as a parameter (not a running statistic or counter).
    pub trainable: bool,
}

impl Entry {
    /// Shape in the checkpoint.
    pub fn shape(&self) -> Vec<i64> {
        match (&self.var, self.layout) {
            (Some(v), Layout::SpconvKernel { .. }) => {
                let s = v.size();
                let k = (s[0] as f64).cbrt().round() as i64;
                vec![s[2], k, k, k, s[1]]
            }
            (Some(v), _) => v.size(),
            (None, _) => vec![],
        }
    }
    pub fn numel(&self) -> i64 {
        self.var.as_ref().map_or(0, |v| v.numel() as i64)
    }
}

struct Sink(Vec<Entry>);

impl Sink {
    fn var(&mut self, name: String, t: &Tensor, layout: Layout, trainable: bool) {
        self.0.push(Entry { name, var: Some(t.shallow_clone()), layout, trainable });
    }
    fn linear(&mut self, p: &str, l: &Linear) {
        self.var(format!("{p}.weight"), &l.weight, Layout::Same, true);
        if let Some(b) = &l.bias {
            self.var(format!("{p}.bias"), b, Layout::Same, true);
        }
    }
    fn ln(&mut self, p: &str, l: &LayerNorm) {
        self.var(format!("{p}.weight"), &l.weight, Layout::Same, true);
        self.var(format!("{p}.bias"), &l.bias, Layout::Same, true);
    }
    fn bn(&mut self, p: &str, b: &BatchNorm1d) {
        self.var(format!("{p}.weight"), &b.weight, Layout::Same, true);
        self.var(format!("{p}.bias"), &b.bias, Layout::Same, true);
        self.var(format!("{p}.running_mean"), &b.running_mean, Layout::Same, false);
        self.var(format!("{p}.running_var"), &b.running_var, Layout::Same, false);
        self.0.push(Entry { name: format!("{p}.num_batches_tracked"), var: None, layout: Layout::BnCounter, trainable: false });
    }
    fn conv(&mut self, p: &str, c: &SparseConv3d) {
        self.var(format!("{p}.weight"), &c.kernel, Layout::SpconvKernel { k: c.k }, true);
        if let Some(b) = &c.bias {
            self.var(format!("{p}.bias"), b, Layout::Same, true);
        }
    }
    fn block(&mut self, p: &str, b: &Block) {
        self.conv(&format!("{p}.cpe.0"), &b.cpe.conv);
        self.linear(&format!("{p}.cpe.1"), &b.cpe.linear);
        self.ln(&format!("{p}.cpe.2"), &b.cpe.norm);
        self.ln(&format!("{p}.norm1.0"), &b.norm1);
        self.linear(&format!("{p}.attn.qkv"), &b.attn.qkv);
        self.linear(&format!("{p}.attn.proj"), &b.attn.proj);
        self.ln(&format!("{p}.norm2.0"), &b.norm2);
        self.linear(&format!("{p}.mlp.0.fc1"), &b.mlp.fc1);
        self.linear(&format!("{p}.mlp.0.fc2"), &b.mlp.fc2);
    }
}

impl Ptv3 {
    /// Every checkpoint entry in Pointcept's `state_dict` order (module registration order).
    pub fn pointcept_entries(&self) -> Vec<Entry> {
        let mut s = Sink(Vec::new());
        s.conv("embedding.stem.conv", &self.embedding.conv);
        s.bn("embedding.stem.norm", &self.embedding.norm);
        for (i, st) in self.enc.iter().enumerate() {
            if let Some(d) = &st.down {
                s.linear(&format!("enc.enc{i}.down.proj"), &d.proj);
                s.bn(&format!("enc.enc{i}.down.norm.0"), &d.norm);
            }
            for (j, b) in st.blocks.iter().enumerate() {
                s.block(&format!("enc.enc{i}.block{j}"), b);
            }
        }
        for st in &self.dec {
            let p = format!("dec.dec{}", st.level);
            s.linear(&format!("{p}.up.proj.0"), &st.up.proj);
            s.bn(&format!("{p}.up.proj.1"), &st.up.proj_norm);
            s.linear(&format!("{p}.up.proj_skip.0"), &st.up.proj_skip);
            s.bn(&format!("{p}.up.proj_skip.1"), &st.up.proj_skip_norm);
            for (j, b) in st.blocks.iter().enumerate() {
                s.block(&format!("{p}.block{j}"), b);
            }
        }
        s.0
    }

    /// Tensors with Pointcept names and layouts (CPU, contiguous), in `state_dict` order.
    pub fn pointcept_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        tch::no_grad(|| {
            self.pointcept_entries()
                .into_iter()
                .map(|e| {
                    let t = match (&e.var, e.layout) {
                        (Some(v), Layout::SpconvKernel { k }) => kernel_to_spconv(v, k)?,
                        (Some(v), _) => v.f_contiguous()?,
                        (None, _) => Tensor::f_zeros([], (Kind::Int64, Device::Cpu))?,
                    };
                    Ok((e.name, t.f_to_device(Device::Cpu)?.f_contiguous()?))
                })
                .collect()
        })
    }

    /// Write a Pointcept-named safetensors file (temporary file + rename).
    pub fn save_pointcept(&self, path: &Path) -> Result<()> {
        let tensors = self.pointcept_tensors()?;
        let tmp = path.with_extension("safetensors.tmp");
        Tensor::write_safetensors(&tensors, &tmp)?;
        std::fs::rename(&tmp, path).at(path)
    }

    /// Load a Pointcept-named safetensors file (layouts converted). Returns the names of our entries
    /// missing from the file (`num_batches_tracked` excluded) and the file's names we do not use.
    /// A shape mismatch is an error naming the entry.
    pub fn load_pointcept(&self, path: &Path) -> Result<LoadReport> {
        let file = Tensor::read_safetensors(path).map_err(|e| Error::data(path, e.to_string()))?;
        let mut by_name: std::collections::HashMap<String, Tensor> = file.into_iter().collect();
        let mut missing = Vec::new();
        tch::no_grad(|| -> Result<()> {
            for e in self.pointcept_entries() {
                let Some(var) = &e.var else {
                    by_name.remove(&e.name);
                    continue;
                };
                let Some(src) = by_name.remove(&e.name) else {
                    missing.push(e.name);
                    continue;
                };
                let src = match e.layout {
                    Layout::SpconvKernel { .. } => kernel_from_spconv(&src)?,
                    _ => src,
                };
                if src.size() != var.size() {
                    return Err(Error::data(
                        path,
                        format!("{}: shape {:?} in the file, model has {:?}", e.name, src.size(), e.shape()),
                    ));
                }
                let mut v = var.shallow_clone();
                v.f_copy_(&src.f_to_kind(v.kind())?.f_to_device(v.device())?)?;
            }
            Ok(())
        })?;
        let mut unexpected: Vec<String> = by_name.into_keys().collect();
        unexpected.sort();
        Ok(LoadReport { missing, unexpected })
    }
}

#[derive(Debug, Default)]
pub struct LoadReport {
    pub missing: Vec<String>,
    pub unexpected: Vec<String>,
}

impl LoadReport {
    /// The report of an encoder file that must fill every tensor of the encoder, or an error naming
    /// `path` and the first missing entry (a different model config is the usual cause).
    pub fn complete(self, path: &Path) -> Result<LoadReport> {
        match self.missing.first() {
            Some(first) => Err(crate::Error::data(
                path,
                format!(
                    "{} encoder weights missing (first: {first}); is model.encoder the config the encoder was pretrained with?",
                    self.missing.len()
                ),
            )),
            None => Ok(self),
        }
    }
}

/// Save a VarStore (internal names) as safetensors, atomically.
pub fn save_varstore(vs: &tch::nn::VarStore, path: &Path) -> Result<()> {
    let tmp = path.with_extension("tmp.safetensors");
    vs.save(&tmp)?;
    std::fs::rename(&tmp, path).at(path)
}

/// Load a VarStore saved by [`save_varstore`] (every variable must be present).
pub fn load_varstore(vs: &mut tch::nn::VarStore, path: &Path) -> Result<()> {
    vs.load(path).map_err(|e| Error::data(path, e.to_string()))
}
