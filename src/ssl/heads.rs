//! The two heads every level shares (encoder features and predictor outputs alike):
//! the Softmap (prototype) head of Sonata/DOS — Linear(C → hidden) → GELU → Linear(hidden → D) →
//! L2-normalise → cosine similarity to K unit-norm prototypes (a bias-free linear layer with
//! weight normalisation and the gain fixed to 1) — and PointINS' 2-layer offset head C → 256 → 3;
//! plus the optional "+Box regression" head (encoder level only).
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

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
        let z = self.fc2.forward(&self.fc1.forward(x).gelu("none"));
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
        self.fc2.forward(&self.fc1.forward(x).gelu("none")).to_kind(Kind::Float)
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
}
