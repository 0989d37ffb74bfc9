//! The two heads every level shares (encoder features and predictor outputs alike):
//! the Softmap (prototype) head of Sonata/DOS — Linear(C → hidden) → GELU → Linear(hidden → D) →
//! L2-normalise → cosine similarity to K unit-norm prototypes (a bias-free linear layer with
//! weight normalisation and the gain fixed to 1) — and PointINS' 2-layer offset head C → 256 → 3;
//! plus the optional "+Box regression" head (encoder level only).
//!
//! The predictor's output reaches the heads through its affine projection back to C (`proj_out`):
//! `forward_after` folds that projection into the head's first layer (W₁(W_p x + b_p) + b₁ =
//! (W₁W_p) x + (W₁b_p + b₁), exact up to rounding, before the GELU), so the loss rows are read
//! C_G wide instead of C (C_G 64 against C 448 for the tiny encoder's up-cast).
use crate::nn::layers::Linear;
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// `fc(pre(x))` as one affine map of x, the weight `[out, in_pre]` and the bias `[out]`.
fn folded(fc: &nn::Linear, pre: &Linear) -> (Tensor, Tensor) {
    let w = fc.ws.matmul(&pre.weight);
    let b_pre = match &pre.bias {
        Some(b) => fc.ws.mv(b),
        None => Tensor::zeros([fc.ws.size()[0]], (fc.ws.kind(), fc.ws.device())),
    };
    let b = match &fc.bs {
        Some(b) => b_pre + b,
        None => b_pre,
    };
    (w, b)
}

/// `fc(x)`, or with `pre` `fc(pre(x))` through the folded map.
fn first_layer(fc: &nn::Linear, x: &Tensor, pre: Option<&Linear>) -> Tensor {
    match pre {
        None => fc.forward(x),
        Some(pre) => {
            let (w, b) = folded(fc, pre);
            x.linear(&w, Some(&b))
        }
    }
}

pub struct SoftmapHead {
    fc1: nn::Linear,
    fc2: nn::Linear,
    /// Prototypes [K, D], normalised at use.
    prototypes: Tensor,
}

impl SoftmapHead {
    pub fn new(p: &nn::Path, c_in: i64, hidden: i64, embed: i64, k: i64) -> SoftmapHead {
        let init = nn::LinearConfig {
            ws_init: nn::Init::Randn { mean: 0.0, stdev: 0.02 },
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        };
        SoftmapHead {
            fc1: nn::linear(p / "mlp" / "fc1", c_in, hidden, init),
            fc2: nn::linear(p / "mlp" / "fc2", hidden, embed, init),
            prototypes: p.var("prototypes", &[k, embed], nn::Init::Randn { mean: 0.0, stdev: 1.0 }),
        }
    }

    /// Cosine similarities [N, K] of features [N, C].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.similarities(&first_layer(&self.fc1, x, None))
    }

    /// `forward(pre(x))` for `x [N, C_in of pre]`, with `pre` folded into the first layer.
    pub fn forward_after(&self, x: &Tensor, pre: &Linear) -> Tensor {
        self.similarities(&first_layer(&self.fc1, x, Some(pre)))
    }

    /// The rest of the head from the first layer's output `[N, hidden]` (before its GELU).
    fn similarities(&self, h1: &Tensor) -> Tensor {
        let z = self.fc2.forward(&h1.gelu("none"));
        let z = &z / z.norm_scalaropt_dim(2.0, [1].as_slice(), true).clamp_min(1e-6);
        let q = &self.prototypes / self.prototypes.norm_scalaropt_dim(2.0, [1].as_slice(), true).clamp_min(1e-6);
        z.matmul(&q.tr()).to_kind(Kind::Float)
    }
}

pub struct OffsetHead {
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl OffsetHead {
    pub fn new(p: &nn::Path, c_in: i64, hidden: i64) -> OffsetHead {
        OffsetHead {
            fc1: nn::linear(p / "fc1", c_in, hidden, Default::default()),
            fc2: nn::linear(p / "fc2", hidden, 3, Default::default()),
        }
    }

    /// Offsets [N, 3] (metres, view frame) of features [N, C].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.fc2.forward(&first_layer(&self.fc1, x, None).gelu("none")).to_kind(Kind::Float)
    }

    /// `forward(pre(x))`, with `pre` folded into the first layer.
    pub fn forward_after(&self, x: &Tensor, pre: &Linear) -> Tensor {
        self.fc2.forward(&first_layer(&self.fc1, x, Some(pre)).gelu("none")).to_kind(Kind::Float)
    }
}

/// The "+Box regression" head: C → hidden → 8 per voxel (Δcentre 3, log size 3, sin 2ψ, cos 2ψ).
pub struct BoxHead {
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl BoxHead {
    pub fn new(p: &nn::Path, c_in: i64, hidden: i64) -> BoxHead {
        BoxHead {
            fc1: nn::linear(p / "fc1", c_in, hidden, Default::default()),
            fc2: nn::linear(p / "fc2", hidden, 8, Default::default()),
        }
    }

    /// Box parameters [N, 8] of features [N, C].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.fc2.forward(&self.fc1.forward(x).gelu("none")).to_kind(Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_range_and_shapes() {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let h = SoftmapHead::new(&(vs.root() / "sem"), 16, 32, 8, 10);
        let o = OffsetHead::new(&(vs.root() / "off"), 16, 8);
        let x = Tensor::randn([5, 16], (Kind::Float, tch::Device::Cpu));
        let s = h.forward(&x);
        assert_eq!(s.size(), vec![5, 10]);
        assert!(s.abs().max().double_value(&[]) <= 1.0 + 1e-5);
        assert_eq!(o.forward(&x).size(), vec![5, 3]);
        assert_eq!(BoxHead::new(&(vs.root() / "box"), 16, 8).forward(&x).size(), vec![5, 8]);
    }

    /// Folding the projection into the first layer gives the two-step outputs (float rounding
    /// only) and the same gradients on the projection's and the head's parameters, and on x.
    #[test]
    fn folded_projection_equals_projecting_first() {
        tch::manual_seed(5);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let root = vs.root();
        let pre = Linear::new(&(&root / "pre"), 6, 16, true, crate::nn::layers::WeightInit::TorchDefault).unwrap();
        let h = SoftmapHead::new(&(&root / "sem"), 16, 32, 8, 10);
        let o = OffsetHead::new(&(&root / "off"), 16, 8);
        let x = Tensor::randn([7, 6], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let grads = |loss: Tensor| -> Vec<Tensor> {
            for v in vs.trainable_variables().iter().chain(std::iter::once(&x)) {
                let mut g = v.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
            loss.backward();
            let mut out: Vec<Tensor> = vs.trainable_variables().iter().map(|v| v.grad().copy()).collect();
            out.push(x.grad().copy());
            out
        };
        let two = |a: &Tensor, b: &Tensor| a.square().sum(Kind::Float) + (b * 3.0).sin().sum(Kind::Float);
        let (s2, o2) = (h.forward(&pre.forward(&x)), o.forward(&pre.forward(&x)));
        let (s1, o1) = (h.forward_after(&x, &pre), o.forward_after(&x, &pre));
        let max_rel = |a: &Tensor, b: &Tensor| ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).double_value(&[]);
        assert!(max_rel(&s1, &s2) < 1e-6 && max_rel(&o1, &o2) < 1e-6, "{} {}", max_rel(&s1, &s2), max_rel(&o1, &o2));
        let g2 = grads(two(&s2, &o2));
        let g1 = grads(two(&s1, &o1));
        for (a, b) in g1.iter().zip(&g2) {
            assert!(max_rel(a, b) < 1e-5, "{}", max_rel(a, b));
        }
    }
}
