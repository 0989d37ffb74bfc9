//! AdamW (Loshchilov & Hutter) written over tensors so that its state (step, first and second
//! moments) is saved to and restored from safetensors, which makes resumed runs continue exactly.
//! Weight decay is decoupled and applied to parameters with ≥ 2 dimensions only (no decay on biases
//! and norm gains), the common practice for transformers.
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;
use tch::{nn::VarStore, Kind, Tensor};

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct AdamWConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Decoupled weight decay (paper: 0.04).
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig { beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.04 }
    }
}

pub struct AdamW {
    pub cfg: AdamWConfig,
    pub step: u64,
    /// Parameter name → (m, v).
    state: BTreeMap<String, (Tensor, Tensor)>,
}

impl AdamW {
    pub fn new(cfg: AdamWConfig) -> AdamW {
        AdamW { cfg, step: 0, state: BTreeMap::new() }
    }

    /// One update of every trainable variable of `vs` that has a gradient, at learning rate `lr`
    /// (`lr_scale` multiplies it for variables whose name starts with a prefix, e.g. a lower encoder lr).
    pub fn step(&mut self, vs: &VarStore, lr: f64, lr_scale: &[(&str, f64)]) {
        self.step += 1;
        let t = self.step as f64;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let bc1 = 1.0 - b1.powf(t);
        let bc2 = 1.0 - b2.powf(t);
        tch::no_grad(|| {
            let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
            vars.sort_by(|a, b| a.0.cmp(&b.0));
            for (name, mut p) in vars {
                if !p.requires_grad() {
                    continue;
                }
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let scale = lr_scale.iter().find(|(pre, _)| name.starts_with(pre)).map(|(_, s)| *s).unwrap_or(1.0);
                let lr = lr * scale;
                let (m, v) = self.state.entry(name.clone()).or_insert_with(|| (p.zeros_like(), p.zeros_like()));
                let _ = m.g_mul_scalar_(b1).g_add_(&(&g * (1.0 - b1)));
                let _ = v.g_mul_scalar_(b2).g_add_(&(&g * &g * (1.0 - b2)));
                if self.cfg.weight_decay > 0.0 && p.dim() >= 2 {
                    let _ = p.g_mul_scalar_(1.0 - lr * self.cfg.weight_decay);
                }
                let denom = (&*v / bc2).sqrt() + self.cfg.eps;
                let upd = (&*m / bc1) / denom * lr;
                let _ = p.g_sub_(&upd);
            }
        });
    }

    /// Save `step` and the moments to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::with_capacity(2 * self.state.len() + 1);
        named.push(("__step__".into(), Tensor::from_slice(&[self.step as i64])));
        for (k, (m, v)) in &self.state {
            named.push((format!("m/{k}"), m.shallow_clone()));
            named.push((format!("v/{k}"), v.shallow_clone()));
        }
        let refs: Vec<(&str, &Tensor)> = named.iter().map(|(k, t)| (k.as_str(), t)).collect();
        Tensor::write_safetensors(&refs, path).map_err(Error::from)
    }

    /// Restore from `path`, placing the moments on `device`.
    pub fn load(&mut self, path: &Path, device: tch::Device) -> Result<()> {
        let named = Tensor::read_safetensors(path).map_err(|e| Error::data(path, format!("cannot read optimizer state: {e}")))?;
        let mut m = BTreeMap::new();
        let mut v = BTreeMap::new();
        let mut step = None;
        for (k, t) in named {
            if k == "__step__" {
                step = Some(t.int64_value(&[0]) as u64);
            } else if let Some(n) = k.strip_prefix("m/") {
                m.insert(n.to_string(), t.to_device(device));
            } else if let Some(n) = k.strip_prefix("v/") {
                v.insert(n.to_string(), t.to_device(device));
            } else {
                return Err(Error::data(path, format!("unexpected entry {k} in optimizer state")));
            }
        }
        self.step = step.ok_or_else(|| Error::data(path, "optimizer state has no __step__"))?;
        self.state.clear();
        for (k, mt) in m {
            let vt = v.remove(&k).ok_or_else(|| Error::data(path, format!("optimizer state has m/{k} but no v/{k}")))?;
            self.state.insert(k, (mt, vt));
        }
        Ok(())
    }
}

/// Clip the global gradient norm of `vs`'s trainable variables to `max_norm`; returns the norm before.
pub fn clip_grad_norm(vs: &VarStore, max_norm: f64) -> f64 {
    tch::no_grad(|| {
        let grads: Vec<Tensor> = vs.trainable_variables().iter().map(|p| p.grad()).filter(|g| g.defined()).collect();
        if grads.is_empty() {
            return 0.0;
        }
        let total: f64 = grads.iter().map(|g| g.pow_tensor_scalar(2).sum(Kind::Double).double_value(&[])).sum::<f64>().sqrt();
        if max_norm > 0.0 && total > max_norm {
            let c = max_norm / (total + 1e-6);
            for mut g in grads {
                let _ = g.g_mul_scalar_(c);
            }
        }
        total
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module};

    #[test]
    fn converges_and_resumes_bit_identically() {
        let run = |steps: u64, resume_at: Option<u64>| -> Vec<f32> {
            // Fixed initial weights (the global libtorch RNG is shared with tests running in parallel).
            let vs = VarStore::new(tch::Device::Cpu);
            let mut lin = nn::linear(vs.root() / "lin", 3, 1, Default::default());
            tch::no_grad(|| {
                lin.ws.copy_(&Tensor::from_slice(&[0.3f32, -0.2, 0.1]).view([1, 3]));
                if let Some(b) = lin.bs.as_mut() {
                    let _ = b.zero_();
                }
            });
            let x = Tensor::from_slice(&[1.0f32, 2.0, 3.0, -1.0, 0.5, 2.0]).view([2, 3]);
            let y = Tensor::from_slice(&[1.0f32, -1.0]).view([2, 1]);
            let mut opt = AdamW::new(AdamWConfig { weight_decay: 0.01, ..Default::default() });
            let dir = std::env::temp_dir().join(format!("gp-adamw-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let mut losses = Vec::new();
            for s in 0..steps {
                if Some(s) == resume_at {
                    vs.save(dir.join("w.safetensors")).unwrap();
                    opt.save(&dir.join("o.safetensors")).unwrap();
                    let mut vs2 = VarStore::new(tch::Device::Cpu);
                    let _ = nn::linear(vs2.root() / "lin", 3, 1, Default::default());
                    vs2.load(dir.join("w.safetensors")).unwrap();
                    let mut opt2 = AdamW::new(opt.cfg);
                    opt2.load(&dir.join("o.safetensors"), tch::Device::Cpu).unwrap();
                    // Continue with the restored optimizer state on the original variables.
                    opt = opt2;
                    let mut vs_mut = vs.variables();
                    for (k, v) in vs2.variables() {
                        tch::no_grad(|| vs_mut.get_mut(&k).unwrap().copy_(&v));
                    }
                }
                let loss = (lin.forward(&x) - &y).pow_tensor_scalar(2).mean(Kind::Float);
                losses.push(loss.double_value(&[]) as f32);
                vs.trainable_variables().iter().for_each(|p| {
                    let mut g = p.grad();
                    if g.defined() {
                        let _ = g.zero_();
                    }
                });
                loss.backward();
                clip_grad_norm(&vs, 10.0);
                opt.step(&vs, 0.05, &[]);
            }
            losses
        };
        let a = run(60, None);
        assert!(a[59] < 0.05 * a[0], "{} → {}", a[0], a[59]);
        let b = run(60, Some(30));
        assert_eq!(a, b);
    }
}
