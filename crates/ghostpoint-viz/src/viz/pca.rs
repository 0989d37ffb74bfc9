//! Principal components of encoder features on the host (plain Rust, f32 data, f64 accumulation):
//! block power (subspace) iteration on the covariance, applied as Xᵀ(X V) so the C × C matrix is never
//! formed. The basis is fitted on at most `FIT_ROWS` evenly strided rows; every row is projected.
use crate::error::{Error, Result};
use crate::viz::color::{rgb_f, Rgb};

const FIT_ROWS: usize = 8192;
const ITERS: usize = 40;

/// The top `k` components.
#[derive(Debug, Clone)]
pub struct Pca {
    pub mean: Vec<f64>,
    /// `k` unit vectors of length C, by decreasing variance.
    pub components: Vec<Vec<f64>>,
    /// Variance along each component.
    pub variance: Vec<f64>,
    /// Total variance (trace of the covariance).
    pub total_variance: f64,
}

fn orthonormalise(v: &mut [Vec<f64>]) {
    for i in 0..v.len() {
        for j in 0..i {
            let d: f64 = v[i].iter().zip(&v[j]).map(|(a, b)| a * b).sum();
            let vj = v[j].clone();
            for (a, b) in v[i].iter_mut().zip(&vj) {
                *a -= d * b;
            }
        }
        let n = v[i].iter().map(|a| a * a).sum::<f64>().sqrt();
        if n > 1e-30 {
            v[i].iter_mut().for_each(|a| *a /= n);
        } else {
            // Degenerate direction: restart it on a unit axis.
            v[i].iter_mut().for_each(|a| *a = 0.0);
            let c = v[i].len();
            v[i][i % c] = 1.0;
        }
    }
}

impl Pca {
    /// Fit on `x` (`n` rows of `c` values, row-major).
    pub fn fit(x: &[f32], c: usize, k: usize) -> Result<Pca> {
        if c == 0 || x.len() % c != 0 || x.len() < c {
            return Err(Error::runtime(format!("PCA needs at least one row of {c} features, got {} values", x.len())));
        }
        let n = x.len() / c;
        let stride = n.div_ceil(FIT_ROWS).max(1);
        let rows: Vec<&[f32]> = x.chunks_exact(c).step_by(stride).collect();
        let m = rows.len() as f64;
        let mut mean = vec![0f64; c];
        for r in &rows {
            for (a, &v) in mean.iter_mut().zip(r.iter()) {
                *a += v as f64;
            }
        }
        mean.iter_mut().for_each(|a| *a /= m);
        let centred: Vec<Vec<f64>> = rows.iter().map(|r| r.iter().zip(&mean).map(|(&v, mu)| v as f64 - mu).collect()).collect();
        let total_variance = centred.iter().map(|r| r.iter().map(|v| v * v).sum::<f64>()).sum::<f64>() / m;
        let k = k.min(c);
        // Deterministic start: a fixed pseudo-random basis.
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut v: Vec<Vec<f64>> = (0..k)
            .map(|_| {
                (0..c)
                    .map(|_| {
                        s ^= s << 13;
                        s ^= s >> 7;
                        s ^= s << 17;
                        (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
                    })
                    .collect()
            })
            .collect();
        orthonormalise(&mut v);
        let cov_apply = |v: &[Vec<f64>]| -> Vec<Vec<f64>> {
            let mut out = vec![vec![0f64; c]; v.len()];
            for r in &centred {
                for (j, vj) in v.iter().enumerate() {
                    let d: f64 = r.iter().zip(vj).map(|(a, b)| a * b).sum();
                    for (o, a) in out[j].iter_mut().zip(r) {
                        *o += d * a;
                    }
                }
            }
            out.iter_mut().for_each(|o| o.iter_mut().for_each(|a| *a /= m));
            out
        };
        for _ in 0..ITERS {
            v = cov_apply(&v);
            orthonormalise(&mut v);
        }
        let cv = cov_apply(&v);
        let mut pairs: Vec<(f64, Vec<f64>)> =
            v.into_iter().zip(&cv).map(|(vi, ci)| (vi.iter().zip(ci).map(|(a, b)| a * b).sum::<f64>(), vi)).collect();
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (variance, components) = pairs.into_iter().unzip();
        Ok(Pca { mean, components, variance, total_variance })
    }

    /// Project every row of `x` on the components: `n × k` values.
    pub fn project(&self, x: &[f32], c: usize) -> Vec<Vec<f64>> {
        x.chunks_exact(c)
            .map(|r| {
                self.components
                    .iter()
                    .map(|comp| r.iter().zip(&self.mean).zip(comp).map(|((&v, mu), w)| (v as f64 - mu) * w).sum())
                    .collect()
            })
            .collect()
    }
}

/// The first three components mapped to RGB: each channel spans its 2nd–98th percentile on the rows
/// the map was fitted on; other rows (e.g. hallucinated features) are coloured on the same scale.
#[derive(Debug, Clone)]
pub struct RgbMap {
    pub pca: Pca,
    lo: [f64; 3],
    hi: [f64; 3],
}

impl RgbMap {
    pub fn fit(x: &[f32], c: usize) -> Result<RgbMap> {
        let pca = Pca::fit(x, c, 3)?;
        let proj = pca.project(x, c);
        let (mut lo, mut hi) = ([0f64; 3], [1f64; 3]);
        for j in 0..pca.components.len() {
            let mut col: Vec<f64> = proj.iter().map(|p| p[j]).filter(|v| v.is_finite()).collect();
            col.sort_by(|a, b| a.total_cmp(b));
            if !col.is_empty() {
                lo[j] = col[(col.len() as f64 * 0.02) as usize];
                hi[j] = col[((col.len() as f64 * 0.98) as usize).min(col.len() - 1)];
            }
        }
        Ok(RgbMap { pca, lo, hi })
    }

    /// Colours of the rows of `x` (`c` values each).
    pub fn colors(&self, x: &[f32], c: usize) -> Vec<Rgb> {
        let k = self.pca.components.len();
        let ch = |p: &[f64], j: usize| -> f32 {
            if j >= k || self.hi[j] - self.lo[j] <= 1e-12 {
                0.5
            } else {
                ((p[j] - self.lo[j]) / (self.hi[j] - self.lo[j])) as f32
            }
        };
        self.pca.project(x, c).iter().map(|p| rgb_f(ch(p, 0), ch(p, 1), ch(p, 2))).collect()
    }
}

/// The first three components of `x` as colours (see [`RgbMap`]).
pub fn pca_colors(x: &[f32], c: usize) -> Result<(Vec<Rgb>, Pca)> {
    let m = RgbMap::fit(x, c)?;
    Ok((m.colors(x, c), m.pca))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_dominant_directions() {
        // Rows spread 10 along (1, 1, 0, 0)/√2 and 3 along e3, tiny noise elsewhere.
        let mut x = Vec::new();
        for i in 0..500 {
            let a = ((i * 37 % 101) as f32 / 50.0 - 1.0) * 10.0;
            let b = ((i * 53 % 97) as f32 / 48.0 - 1.0) * 3.0;
            let e = ((i * 17 % 13) as f32 - 6.0) * 1e-3;
            x.extend_from_slice(&[a / 2f32.sqrt() + 5.0, a / 2f32.sqrt(), b, e]);
        }
        let p = Pca::fit(&x, 4, 3).unwrap();
        let c0 = &p.components[0];
        assert!((c0[0].abs() - 0.7071).abs() < 1e-3 && (c0[1].abs() - 0.7071).abs() < 1e-3, "{c0:?}");
        assert!(p.components[1][2].abs() > 0.999, "{:?}", p.components[1]);
        assert!(p.variance[0] > p.variance[1] && p.variance[1] > p.variance[2]);
        assert!((p.mean[0] - 5.0).abs() < 0.5);
        let (cols, _) = pca_colors(&x, 4).unwrap();
        assert_eq!(cols.len(), 500);
        assert!(cols.iter().any(|c| *c != cols[0]));
        assert!(Pca::fit(&[1.0, 2.0], 3, 3).is_err());
    }
}
