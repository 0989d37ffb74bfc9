//! AdamW (Loshchilov & Hutter) written over tensors so that its state (per-parameter step counts,
//! first and second moments) is saved to and restored from safetensors, which makes resumed runs
//! continue exactly. Weight decay is decoupled and applied to parameters with ≥ 2 dimensions only (no
//! decay on biases and norm gains), the common practice for transformers.
//!
//! Semantics, as `torch.optim.AdamW` with `zero_grad(set_to_none=False)` (tested against it to 1e-9
//! on a fixture made by `testdata/make_adamw_fixture.py`): a parameter without a defined gradient is
//! skipped and gets no state; its moments and its own step count `t_p` start at its first gradient,
//! and the bias corrections use `t_p`, not the number of optimizer steps. Once a parameter has had a
//! gradient, the training loops zero it in place, so it is updated every later step (moments decay,
//! decay applies) even when the loss does not reach it. This matters under the two-stage warm-up:
//! the offset head, the predictor and the mask token first receive gradients at the first boundary,
//! and with one global count their first updates would be (1−β1^k)/√(1−β2^k) times too large.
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

/// One parameter's state: its moments and how many updates it has had (torch's `state["step"]`).
struct Moments {
    m: Tensor,
    v: Tensor,
    step: u64,
}

/// Version of the saved state: 2 = per-parameter steps (`step/NAME`); 1 (no `__format__`) = one
/// global `__step__`, written before per-parameter counts.
const FORMAT: i64 = 2;

pub struct AdamW {
    pub cfg: AdamWConfig,
    /// Optimizer steps taken (for logging; bias corrections use the per-parameter counts).
    pub steps: u64,
    /// Parameter name → state.
    state: BTreeMap<String, Moments>,
}

impl AdamW {
    pub fn new(cfg: AdamWConfig) -> AdamW {
        AdamW { cfg, steps: 0, state: BTreeMap::new() }
    }

    /// The update count of parameter `name` (0 before its first gradient).
    pub fn param_steps(&self, name: &str) -> u64 {
        self.state.get(name).map(|s| s.step).unwrap_or(0)
    }

    /// One update of every trainable variable of `vs` that has a gradient, at learning rate `lr`
    /// (`lr_scale` multiplies it for variables whose name starts with a prefix, e.g. a lower encoder lr).
    pub fn step(&mut self, vs: &VarStore, lr: f64, lr_scale: &[(&str, f64)]) {
        self.steps += 1;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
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
                let s = self.state.entry(name).or_insert_with(|| Moments { m: p.zeros_like(), v: p.zeros_like(), step: 0 });
                s.step += 1;
                let t = s.step as f64;
                let (bc1, bc2) = (1.0 - b1.powf(t), 1.0 - b2.powf(t));
                let _ = s.m.g_mul_scalar_(b1).g_add_(&(&g * (1.0 - b1)));
                let _ = s.v.g_mul_scalar_(b2).g_add_(&(&g * &g * (1.0 - b2)));
                if self.cfg.weight_decay > 0.0 && p.dim() >= 2 {
                    let _ = p.g_mul_scalar_(1.0 - lr * self.cfg.weight_decay);
                }
                let denom = s.v.sqrt() / bc2.sqrt() + self.cfg.eps;
                let upd = (&s.m / denom) * (lr / bc1);
                let _ = p.g_sub_(&upd);
            }
        });
    }

    /// Save the step counts and the moments to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::with_capacity(3 * self.state.len() + 2);
        named.push(("__format__".into(), Tensor::from_slice(&[FORMAT])));
        named.push(("__steps__".into(), Tensor::from_slice(&[self.steps as i64])));
        for (k, s) in &self.state {
            named.push((format!("m/{k}"), s.m.shallow_clone()));
            named.push((format!("v/{k}"), s.v.shallow_clone()));
            named.push((format!("step/{k}"), Tensor::from_slice(&[s.step as i64])));
        }
        let refs: Vec<(&str, &Tensor)> = named.iter().map(|(k, t)| (k.as_str(), t)).collect();
        Tensor::write_safetensors(&refs, path).map_err(Error::from)
    }

    /// Restore from `path`, placing the moments on `device`. A state written with one global step
    /// (format 1) is migrated: every saved moment gets that count, which is what its bias corrections
    /// used, so the run continues as it would have; parameters without moments start from 0.
    pub fn load(&mut self, path: &Path, device: tch::Device) -> Result<()> {
        let named = Tensor::read_safetensors(path).map_err(|e| Error::data(path, format!("cannot read optimizer state: {e}")))?;
        let (mut m, mut v, mut steps) = (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
        let (mut format, mut global, mut legacy) = (1, None, None);
        let scalar = |k: &str, t: &Tensor| -> Result<u64> {
            if t.numel() != 1 || t.kind() != Kind::Int64 {
                return Err(Error::data(
                    path,
                    format!("optimizer state entry {k}: expected one int64, got {:?} {:?}", t.kind(), t.size()),
                ));
            }
            u64::try_from(t.int64_value(&[0])).map_err(|_| Error::data(path, format!("optimizer state entry {k} is negative")))
        };
        for (k, t) in named {
            if k == "__format__" {
                format = scalar(&k, &t)? as i64;
            } else if k == "__steps__" {
                global = Some(scalar(&k, &t)?);
            } else if k == "__step__" {
                legacy = Some(scalar(&k, &t)?);
            } else if let Some(n) = k.strip_prefix("m/") {
                m.insert(n.to_string(), t.to_device(device));
            } else if let Some(n) = k.strip_prefix("v/") {
                v.insert(n.to_string(), t.to_device(device));
            } else if let Some(n) = k.strip_prefix("step/") {
                steps.insert(n.to_string(), scalar(&k, &t)?);
            } else {
                return Err(Error::data(path, format!("unexpected entry {k} in optimizer state")));
            }
        }
        match format {
            FORMAT => {
                self.steps = global.ok_or_else(|| Error::data(path, "optimizer state has no __steps__"))?;
            }
            1 => {
                let g = legacy.ok_or_else(|| Error::data(path, "optimizer state has neither __format__ nor __step__"))?;
                tracing::warn!(
                    "{}: optimizer state with one global step ({g}); migrating: every saved moment continues from step {g}",
                    path.display()
                );
                self.steps = g;
                steps = m.keys().map(|k| (k.clone(), g)).collect();
            }
            f => return Err(Error::data(path, format!("optimizer state format {f} is newer than this build reads ({FORMAT})"))),
        }
        self.state.clear();
        for (k, mt) in m {
            let vt = v.remove(&k).ok_or_else(|| Error::data(path, format!("optimizer state has m/{k} but no v/{k}")))?;
            let step = steps.remove(&k).ok_or_else(|| Error::data(path, format!("optimizer state has m/{k} but no step/{k}")))?;
            self.state.insert(k, Moments { m: mt, v: vt, step });
        }
        if let Some(k) = v.keys().chain(steps.keys()).next() {
            return Err(Error::data(path, format!("optimizer state has v/ or step/ entries for {k} but no m/{k}")));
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

    /// A parameter that first receives a gradient at step 50 follows torch.optim.AdamW's trajectory
    /// (its own step count for the bias corrections), as do a decayed and a non-decayed parameter
    /// that train from step 0 (one of them with no gradient at step 70). Expected values: the
    /// fixture written by `testdata/make_adamw_fixture.py` with torch 2.13 (float64 throughout).
    #[test]
    fn a_late_parameter_follows_torch_adamw() {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/src/train/testdata/adamw_late_param.json")).unwrap();
        let fx: serde_json::Value = serde_json::from_str(&text).unwrap();
        let f64s = |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
        // Double-precision parameters in the store (the fixture is float64).
        let mut vs = VarStore::new(tch::Device::Cpu);
        vs.set_kind(Kind::Double);
        let mut params: BTreeMap<String, Tensor> = fx["init"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(name, init)| {
                let shape: Vec<i64> = init["shape"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
                let t = Tensor::from_slice(&f64s(&init["values"])).view(shape.as_slice());
                (name.clone(), vs.root().var_copy(name, &t))
            })
            .collect();
        let b = fx["betas"].as_array().unwrap();
        let cfg = AdamWConfig {
            beta1: b[0].as_f64().unwrap(),
            beta2: b[1].as_f64().unwrap(),
            eps: fx["eps"].as_f64().unwrap(),
            weight_decay: fx["weight_decay"].as_f64().unwrap(),
        };
        let mut opt = AdamW::new(cfg);
        let mut worst = 0f64;
        for (t, st) in fx["steps"].as_array().unwrap().iter().enumerate() {
            // The loop's zeroing: defined gradients are zeroed in place, undefined ones stay undefined.
            for p in vs.trainable_variables() {
                let mut g = p.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
            let grads = st["grads"].as_object().unwrap();
            if !grads.is_empty() {
                let loss = grads
                    .iter()
                    .map(|(k, g)| {
                        let p = &params[k];
                        (p * Tensor::from_slice(&f64s(g)).view(p.size().as_slice())).sum(Kind::Double)
                    })
                    .reduce(|a, b| a + b)
                    .unwrap();
                loss.backward();
            }
            opt.step(&vs, st["lr"].as_f64().unwrap(), &[]);
            for (k, want) in st["params"].as_object().unwrap() {
                let have: Vec<f64> = Vec::try_from(&params.get_mut(k).unwrap().detach().view([-1])).unwrap();
                for (h, w) in have.iter().zip(f64s(want)) {
                    worst = worst.max((h - w).abs());
                    assert!((h - w).abs() < 1e-9, "step {t} {k}: {h} vs torch {w}");
                }
            }
        }
        assert_eq!(opt.param_steps("late"), fx["late_state_step"].as_f64().unwrap() as u64);
        assert_eq!(opt.param_steps("w"), fx["w_state_step"].as_f64().unwrap() as u64);
        assert!(worst < 1e-9, "{worst}");
    }

    /// A state written with one global `__step__` (before per-parameter counts) is migrated: its
    /// moments continue with that count; a state of an unknown newer format is refused by name.
    #[test]
    fn old_optimizer_states_migrate_and_newer_ones_are_refused() {
        let dir = std::env::temp_dir().join(format!("gp-adamw-old-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let old = dir.join("old.safetensors");
        let m = Tensor::from_slice(&[0.5f32, -0.25]);
        let v = Tensor::from_slice(&[0.01f32, 0.04]);
        let step = Tensor::from_slice(&[17i64]);
        Tensor::write_safetensors(&[("__step__", &step), ("m/lin.bs", &m), ("v/lin.bs", &v)], &old).unwrap();
        let mut opt = AdamW::new(AdamWConfig::default());
        opt.load(&old, tch::Device::Cpu).unwrap();
        assert_eq!((opt.steps, opt.param_steps("lin.bs"), opt.param_steps("other")), (17, 17, 0));
        let newer = dir.join("newer.safetensors");
        Tensor::write_safetensors(&[("__format__", &Tensor::from_slice(&[9i64])), ("__steps__", &step)], &newer).unwrap();
        let e = AdamW::new(AdamWConfig::default()).load(&newer, tch::Device::Cpu).unwrap_err();
        assert!(e.to_string().contains("format 9") && e.to_string().contains("newer.safetensors"), "{e}");
        // Round trip of the current format keeps every count.
        let cur = dir.join("cur.safetensors");
        opt.save(&cur).unwrap();
        let mut back = AdamW::new(AdamWConfig::default());
        back.load(&cur, tch::Device::Cpu).unwrap();
        assert_eq!((back.steps, back.param_steps("lin.bs")), (17, 17));
        let _ = std::fs::remove_dir_all(&dir);
    }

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
            let _ = std::fs::remove_dir_all(&dir);
            losses
        };
        let a = run(60, None);
        assert!(a[59] < 0.05 * a[0], "{} → {}", a[0], a[59]);
        let b = run(60, Some(30));
        assert_eq!(a, b);
    }
}
