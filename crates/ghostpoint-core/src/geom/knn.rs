//! k-nearest-neighbour queries with kiddo: inverse-distance-weighted k-NN interpolation weights
//! (GhostPoint's token initialisation, Eq. 1) and the capped k-NN radius graph with BFS connected
//! components (PointINS' spatial clustering).
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::num::NonZero;

/// For each query, the indices of its `k` nearest sources and weights w_v = (1/d_v) / Σ 1/d.
/// A query that coincides with a source gets weight 1 on it. Fewer than k sources → all of them.
/// Returns (indices, weights), each `queries.len() × k` row-major; unused slots have weight 0.
pub fn knn_idw(sources: &[[f32; 3]], queries: &[[f32; 3]], k: usize) -> (Vec<u32>, Vec<f32>) {
    let mut idx = vec![0u32; queries.len() * k];
    let mut w = vec![0f32; queries.len() * k];
    if sources.is_empty() || k == 0 {
        return (idx, w);
    }
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(sources).expect("non-empty source set");
    let kk = NonZero::new(k.min(sources.len())).expect("k ≥ 1");
    idx.par_chunks_mut(k).zip(w.par_chunks_mut(k)).zip(queries.par_iter()).for_each(|((ir, wr), q)| {
        let nn = tree.query(q).nearest_n::<SquaredEuclidean<f32>>(kk).execute();
        if let Some(hit) = nn.iter().find(|r| r.distance <= 1e-12) {
            ir[0] = hit.item as u32;
            wr[0] = 1.0;
            return;
        }
        let inv: Vec<f32> = nn.iter().map(|r| 1.0 / r.distance.sqrt()).collect();
        let s: f32 = inv.iter().sum();
        for (j, r) in nn.iter().enumerate() {
            ir[j] = r.item as u32;
            wr[j] = inv[j] / s;
        }
    });
    (idx, w)
}

/// For each query, its nearest source if that lies within `radius` (metres), else None.
pub fn nearest_within(sources: &[[f32; 3]], queries: &[[f32; 3]], radius: f32) -> Vec<Option<u32>> {
    if sources.is_empty() {
        return vec![None; queries.len()];
    }
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(sources).expect("non-empty source set");
    let r2 = radius * radius;
    queries
        .par_iter()
        .map(|q| {
            let nn = tree.query(q).nearest_n::<SquaredEuclidean<f32>>(NonZero::<usize>::MIN).execute();
            nn.first().filter(|h| h.distance <= r2).map(|h| h.item as u32)
        })
        .collect()
}

/// Connected components of the undirected graph linking each point to its `k` nearest neighbours
/// within `radius` (metres), found by BFS; components smaller than `min_size` are dropped.
/// Components are returned in order of their smallest member.
pub fn radius_knn_components(points: &[[f32; 3]], k: usize, radius: f32, min_size: usize) -> Vec<Vec<usize>> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(points).expect("non-empty point set");
    let kk = NonZero::new((k + 1).min(n)).expect("k+1 ≥ 1");
    let r2 = radius * radius;
    let nbrs: Vec<Vec<u32>> = points
        .par_iter()
        .map(|p| {
            tree.query(p).nearest_n::<SquaredEuclidean<f32>>(kk).within(r2).execute().iter().map(|r| r.item as u32).collect()
        })
        .collect();
    // Symmetrise.
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (i, ns) in nbrs.iter().enumerate() {
        for &j in ns {
            if j as usize != i {
                adj[i].push(j);
                adj[j as usize].push(i as u32);
            }
        }
    }
    let mut seen = vec![false; n];
    let mut out = Vec::new();
    let mut queue = std::collections::VecDeque::new();
    for s in 0..n {
        if seen[s] {
            continue;
        }
        seen[s] = true;
        queue.push_back(s);
        let mut comp = Vec::new();
        while let Some(u) = queue.pop_front() {
            comp.push(u);
            for &v in &adj[u] {
                if !seen[v as usize] {
                    seen[v as usize] = true;
                    queue.push_back(v as usize);
                }
            }
        }
        if comp.len() >= min_size {
            comp.sort_unstable();
            out.push(comp);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    #[test]
    fn idw_weights_sum_to_one_and_reproduce_linear_fields() {
        let mut rng = Rng::new(2);
        let src: Vec<[f32; 3]> =
            (0..500).map(|_| [rng.range(0.0, 10.0) as f32, rng.range(0.0, 10.0) as f32, rng.range(0.0, 2.0) as f32]).collect();
        let q: Vec<[f32; 3]> =
            (0..100).map(|_| [rng.range(1.0, 9.0) as f32, rng.range(1.0, 9.0) as f32, rng.range(0.5, 1.5) as f32]).collect();
        let (idx, w) = knn_idw(&src, &q, 3);
        for i in 0..q.len() {
            let s: f32 = w[3 * i..3 * i + 3].iter().sum();
            assert!((s - 1.0).abs() < 1e-5);
        }
        // A constant field is reproduced exactly; an exact hit returns the source value.
        let f = |p: &[f32; 3]| 2.0 * p[0] - p[1] + 0.5 * p[2] + 3.0;
        let (idx2, w2) = knn_idw(&src, &src[..10], 3);
        for i in 0..10 {
            let v: f32 = (0..3).map(|j| w2[3 * i + j] * f(&src[idx2[3 * i + j] as usize])).sum();
            assert!((v - f(&src[i])).abs() < 1e-4);
        }
        // A linear field is reproduced exactly when the neighbours are symmetric about the query.
        let sym = vec![[0.0f32, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 5.0, 0.0]];
        let (i3, w3) = knn_idw(&sym, &[[1.0, 0.0, 0.0]], 2);
        let v: f32 = (0..2).map(|j| w3[j] * f(&sym[i3[j] as usize])).sum();
        assert!((v - f(&[1.0, 0.0, 0.0])).abs() < 1e-5);
        let _ = idx;
    }

    #[test]
    fn components_recover_planted_clusters() {
        let mut rng = Rng::new(9);
        let centers = [[0.0, 0.0, 0.0], [30.0, 0.0, 0.0], [0.0, 40.0, 1.0]];
        let mut pts = Vec::new();
        for c in &centers {
            for _ in 0..60 {
                pts.push([
                    (c[0] + rng.normal() * 0.5) as f32,
                    (c[1] + rng.normal() * 0.5) as f32,
                    (c[2] + rng.normal() * 0.2) as f32,
                ]);
            }
        }
        // Isolated noise points: dropped by min_size.
        pts.push([100.0, 100.0, 0.0]);
        pts.push([-100.0, 50.0, 0.0]);
        let comps = radius_knn_components(&pts, 20, 5.0, 10);
        assert_eq!(comps.len(), 3);
        for (c, comp) in comps.iter().enumerate() {
            assert_eq!(comp.len(), 60);
            assert!(comp.iter().all(|&i| i / 60 == c));
        }
    }
}
