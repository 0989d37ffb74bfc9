//! Pseudo-instance discovery on the teacher side (PointINS' ODR → SCR, spec §4.2–4.3, per scene):
//! PIT-normalise the teacher offsets of the non-ground voxels, form predicted centroids
//! ĉ = x + Õ, split the voxels into K-means segments of the teacher features (cosine, k-means++),
//! link centroids within each segment by a k-NN graph capped at τ_d, take BFS components of at least
//! τ_min voxels as pseudo-instances, and derive offset targets: c̄_j − x for instance voxels, Õ for
//! other non-ground voxels, none for ground.
use crate::geom::knn::radius_knn_components;
use crate::ssl::config::ClusterConfig;
use crate::ssl::pit::pit_offsets;
use crate::util::rng::Rng;
use tch::{Kind, Tensor};

#[derive(Debug, Clone, Default)]
pub struct Discovery {
    /// Pseudo-instances: lists of voxel indices (into the scene's voxel list).
    pub instances: Vec<Vec<usize>>,
    /// Offset target δ̃ per voxel (zero where `has_target` is false).
    pub target: Vec<[f32; 3]>,
    /// Voxel has an offset target (non-ground).
    pub has_target: Vec<bool>,
    /// Instance id per voxel (u32::MAX = none).
    pub instance_of: Vec<u32>,
    /// Mean PIT magnitude (m), for logging the ‖O*‖ scale.
    pub mean_pit_magnitude: f32,
}

/// Spherical k-means on L2-normalised rows of `feats` [n, C]; returns a segment per row.
pub fn kmeans_cosine(feats: &Tensor, k: usize, iters: usize, rng: &mut Rng) -> Vec<usize> {
    tch::no_grad(|| {
        let n = feats.size()[0] as usize;
        if n == 0 {
            return Vec::new();
        }
        let k = k.min(n).max(1);
        let f = feats.to_kind(Kind::Float);
        let f = &f / f.norm_scalaropt_dim(2.0, [1].as_slice(), true).clamp_min(1e-8);
        // k-means++ seeding on cosine distance 1 − cos.
        let mut chosen = vec![rng.below(n as u64) as usize];
        let mut d: Tensor = (f.matmul(&f.get(chosen[0] as i64).unsqueeze(1)).squeeze_dim(1).neg() + 1.0).clamp_min(0.0);
        while chosen.len() < k {
            let w: Vec<f64> = Vec::<f32>::try_from(&d).unwrap_or_default().iter().map(|&x| x.max(0.0) as f64).collect();
            let next = if w.iter().sum::<f64>() > 0.0 { rng.weighted(&w) } else { rng.below(n as u64) as usize };
            chosen.push(next);
            let dn: Tensor = (f.matmul(&f.get(next as i64).unsqueeze(1)).squeeze_dim(1).neg() + 1.0).clamp_min(0.0);
            d = d.minimum(&dn);
        }
        let idx = Tensor::from_slice(&chosen.iter().map(|&i| i as i64).collect::<Vec<_>>()).to_device(f.device());
        let mut c = f.index_select(0, &idx);
        let mut assign = f.matmul(&c.tr()).argmax(1, false);
        for _ in 0..iters {
            let sums = Tensor::zeros([k as i64, f.size()[1]], (Kind::Float, f.device())).index_add(0, &assign, &f);
            let norms = sums.norm_scalaropt_dim(2.0, [1].as_slice(), true);
            // Empty segments keep their previous centre.
            let empty = norms.le(1e-8);
            c = (&sums / norms.clamp_min(1e-8)).where_self(&empty.logical_not(), &c);
            assign = f.matmul(&c.tr()).argmax(1, false);
        }
        Vec::<i64>::try_from(&assign).unwrap_or_default().into_iter().map(|a| a as usize).collect()
    })
}

/// Discover pseudo-instances in one scene. `xyz`: voxel centres (m); `feats`: teacher features
/// [n, C]; `offsets`: raw teacher offsets; `ground`: ground flag per voxel.
pub fn discover(
    xyz: &[[f32; 3]],
    feats: &Tensor,
    offsets: &[[f32; 3]],
    ground: &[bool],
    cfg: &ClusterConfig,
    mu: f64,
    sigma: f64,
    rng: &mut Rng,
) -> Discovery {
    let n = xyz.len();
    let mut out =
        Discovery { target: vec![[0.0; 3]; n], has_target: vec![false; n], instance_of: vec![u32::MAX; n], ..Default::default() };
    let u: Vec<usize> = (0..n).filter(|&i| !ground[i]).collect();
    if u.is_empty() {
        return out;
    }
    let o_u: Vec<[f32; 3]> = u.iter().map(|&i| offsets[i]).collect();
    let pit = pit_offsets(&o_u, mu, sigma);
    out.mean_pit_magnitude = pit.iter().map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()).sum::<f32>() / pit.len() as f32;
    for (j, &i) in u.iter().enumerate() {
        out.target[i] = pit[j];
        out.has_target[i] = true;
    }
    let centroid: Vec<[f32; 3]> =
        u.iter().zip(&pit).map(|(&i, o)| [xyz[i][0] + o[0], xyz[i][1] + o[1], xyz[i][2] + o[2]]).collect();
    let segments: Vec<usize> = if cfg.kmeans {
        let idx = Tensor::from_slice(&u.iter().map(|&i| i as i64).collect::<Vec<_>>()).to_device(feats.device());
        kmeans_cosine(&feats.index_select(0, &idx), cfg.kmeans_k, cfg.kmeans_iters, rng)
    } else {
        vec![0; u.len()]
    };
    let nseg = segments.iter().copied().max().map(|m| m + 1).unwrap_or(0);
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); nseg];
    for (j, &s) in segments.iter().enumerate() {
        members[s].push(j);
    }
    for seg in &members {
        if seg.len() < cfg.min_size {
            continue;
        }
        let pts: Vec<[f32; 3]> = seg.iter().map(|&j| centroid[j]).collect();
        for comp in radius_knn_components(&pts, cfg.knn, cfg.radius, cfg.min_size) {
            let voxels: Vec<usize> = comp.iter().map(|&c| u[seg[c]]).collect();
            let mut mean = [0f64; 3];
            for &v in &voxels {
                for a in 0..3 {
                    mean[a] += xyz[v][a] as f64;
                }
            }
            let m = voxels.len() as f64;
            let id = out.instances.len() as u32;
            for &v in &voxels {
                out.target[v] =
                    [(mean[0] / m) as f32 - xyz[v][0], (mean[1] / m) as f32 - xyz[v][1], (mean[2] / m) as f32 - xyz[v][2]];
                out.instance_of[v] = id;
            }
            out.instances.push(voxels);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discovers_planted_objects_and_points_offsets_to_their_centres() {
        let mut rng = Rng::new(4);
        let centers = [[5.0f32, 0.0, 0.5], [-8.0, 6.0, 0.8], [0.0, -15.0, 0.7]];
        let (mut xyz, mut feats, mut offs) = (Vec::new(), Vec::new(), Vec::new());
        for (c, ctr) in centers.iter().enumerate() {
            for _ in 0..80 {
                let p =
                    [ctr[0] + rng.normal() as f32 * 0.6, ctr[1] + rng.normal() as f32 * 0.6, ctr[2] + rng.normal() as f32 * 0.2];
                xyz.push(p);
                // A good teacher: offsets pointing at the centre, features by object.
                offs.push([ctr[0] - p[0], ctr[1] - p[1], ctr[2] - p[2]]);
                let mut f = vec![0f32; 8];
                f[c] = 1.0;
                f[7] = rng.normal() as f32 * 0.05;
                feats.extend(f);
            }
        }
        let n = xyz.len();
        let feats = Tensor::from_slice(&feats).view([n as i64, 8]);
        let mut ground = vec![false; n];
        ground[0] = true;
        let d = discover(&xyz, &feats, &offs, &ground, &ClusterConfig { kmeans_k: 3, ..Default::default() }, 1.4, 0.8, &mut rng);
        assert!(!d.has_target[0]);
        assert_eq!(d.instances.len(), 3, "{:?}", d.instances.iter().map(|i| i.len()).collect::<Vec<_>>());
        for inst in &d.instances {
            let obj = inst[0] / 80;
            assert!(inst.iter().all(|&v| v / 80 == obj));
            // PIT moves magnitudes onto LogNormal(1.4, 0.8) m (median 4 m), so a few centroids land farther
            // than τ_d from the rest and drop out; most of each object stays together.
            assert!(inst.len() >= 65, "instance of {} voxels", inst.len());
        }
        // Targets on instance voxels point to the instance mean.
        let v = d.instances[0][3];
        let t = d.target[v];
        let c = [xyz[v][0] + t[0], xyz[v][1] + t[1]];
        let obj = v / 80;
        assert!((c[0] - centers[obj][0]).abs() < 0.3 && (c[1] - centers[obj][1]).abs() < 0.3);
    }

    #[test]
    fn kmeans_separates_directions() {
        let mut rows = Vec::new();
        for i in 0..60 {
            rows.extend(if i % 2 == 0 { [1.0f32, 0.05 * (i as f32 % 3.0), 0.0] } else { [0.0, 1.0, 0.02 * (i as f32 % 5.0)] });
        }
        let f = Tensor::from_slice(&rows).view([60, 3]);
        let a = kmeans_cosine(&f, 2, 10, &mut Rng::new(0));
        assert!((0..60).all(|i| a[i] == a[i % 2]));
        assert_ne!(a[0], a[1]);
    }
}
