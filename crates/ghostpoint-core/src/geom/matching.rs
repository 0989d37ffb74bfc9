//! Maximum-weight bipartite matching for detection evaluation (Waymo's `TYPE_HUNGARIAN` matcher).
//!
//! Waymo fills a square matrix with integer weights `round(IoU · 10⁶)` where a pair can match
//! (IoU ≥ the class threshold) and 0 elsewhere, runs the Hungarian algorithm to maximise the total
//! weight, and then discards assigned pairs that cannot match. Zero-weight pairs never change the
//! total, so the kept pairs form a maximum-weight matching of the graph whose edges are the
//! matchable pairs. That graph splits into connected components that can be solved independently;
//! in detection almost every component is a single prediction–ground-truth pair. [`sparse_max_weight_matching`]
//! does exactly that, with an exact O(n³) Hungarian solver ([`max_weight_assignment`]) on each
//! larger component. When several matchings reach the same maximum total, the one returned may
//! differ from Waymo's (its tie order is an implementation detail of its solver).

/// Edge of the bipartite graph: (row, column, positive weight).
pub type Edge = (usize, usize, i64);

/// Exact maximum-weight assignment on a dense `rows × cols` matrix (row-major, weights ≥ 0).
/// Returns for every row the column it is assigned to, or `None` (rows beyond `cols`, or rows whose
/// only options have weight 0). Pairs of weight 0 are never reported.
///
/// # Panics
/// If `weights.len() != rows * cols` (a caller bug, not a data error).
pub fn max_weight_assignment(weights: &[i64], rows: usize, cols: usize) -> Vec<Option<usize>> {
    assert_eq!(weights.len(), rows * cols, "weight matrix has the wrong size");
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    // Shortest-augmenting-path Hungarian method with potentials, minimising cost = -weight on a
    // problem with n ≤ m (transpose otherwise). Indices are 1-based inside, 0 is the virtual root.
    let transpose = rows > cols;
    let (n, m) = if transpose { (cols, rows) } else { (rows, cols) };
    let cost = |i: usize, j: usize| -> i64 {
        if transpose {
            -weights[j * cols + i]
        } else {
            -weights[i * cols + j]
        }
    };
    const INF: i64 = i64::MAX / 4;
    let mut u = vec![0i64; n + 1];
    let mut v = vec![0i64; m + 1];
    let mut owner = vec![0usize; m + 1]; // owner[j] = row (1-based) assigned to column j
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        owner[0] = i;
        let mut j0 = 0usize;
        let mut minv = vec![INF; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = owner[j0];
            let mut delta = INF;
            let mut j1 = 0usize;
            for j in 1..=m {
                if used[j] {
                    continue;
                }
                let cur = cost(i0 - 1, j - 1) - u[i0] - v[j];
                if cur < minv[j] {
                    minv[j] = cur;
                    way[j] = j0;
                }
                if minv[j] < delta {
                    delta = minv[j];
                    j1 = j;
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[owner[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if owner[j0] == 0 {
                break;
            }
        }
        // Flip the augmenting path.
        loop {
            let j1 = way[j0];
            owner[j0] = owner[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; rows];
    for (j, &o) in owner.iter().enumerate().skip(1) {
        if o == 0 {
            continue;
        }
        let (r, c) = if transpose { (j - 1, o - 1) } else { (o - 1, j - 1) };
        if weights[r * cols + c] > 0 {
            out[r] = Some(c);
        }
    }
    out
}

/// Connected components of a bipartite graph: each component as (rows, columns), both sorted.
/// Isolated vertices are not reported.
pub fn components(rows: usize, cols: usize, edges: &[Edge]) -> Vec<(Vec<usize>, Vec<usize>)> {
    // Union-find over rows (0..rows) and columns (rows..rows+cols).
    let mut parent: Vec<usize> = (0..rows + cols).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for &(r, c, _) in edges {
        let a = find(&mut parent, r);
        let b = find(&mut parent, rows + c);
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    let mut index_of_root: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    let mut comps: Vec<(Vec<usize>, Vec<usize>)> = Vec::new();
    let mut touched = vec![false; rows + cols];
    for &(r, c, _) in edges {
        touched[r] = true;
        touched[rows + c] = true;
    }
    for (x, &t) in touched.iter().enumerate() {
        if !t {
            continue;
        }
        let root = find(&mut parent, x);
        let k = *index_of_root.entry(root).or_insert_with(|| {
            comps.push((Vec::new(), Vec::new()));
            comps.len() - 1
        });
        if x < rows {
            comps[k].0.push(x);
        } else {
            comps[k].1.push(x - rows);
        }
    }
    comps
}

/// Maximum-weight matching on a sparse bipartite graph with positive edge weights, solved exactly
/// per connected component. Returns the column matched to each row.
pub fn sparse_max_weight_matching(rows: usize, cols: usize, edges: &[Edge]) -> Vec<Option<usize>> {
    let mut out = vec![None; rows];
    for (rs, cs) in components(rows, cols, edges) {
        if rs.len() == 1 && cs.len() == 1 {
            out[rs[0]] = Some(cs[0]);
            continue;
        }
        let mut w = vec![0i64; rs.len() * cs.len()];
        for &(r, c, wt) in edges {
            if let (Ok(i), Ok(j)) = (rs.binary_search(&r), cs.binary_search(&c)) {
                w[i * cs.len() + j] = w[i * cs.len() + j].max(wt);
            }
        }
        for (i, m) in max_weight_assignment(&w, rs.len(), cs.len()).into_iter().enumerate() {
            out[rs[i]] = m.map(|j| cs[j]);
        }
    }
    out
}

/// Total weight of a matching (for tests and diagnostics).
pub fn matching_weight(weights: &[i64], cols: usize, matching: &[Option<usize>]) -> i64 {
    matching.iter().enumerate().filter_map(|(r, c)| c.map(|c| weights[r * cols + c])).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    /// Best total weight by exhaustive search over all partial injections rows → columns.
    fn brute_force(w: &[i64], rows: usize, cols: usize) -> i64 {
        fn rec(w: &[i64], rows: usize, cols: usize, r: usize, used: &mut Vec<bool>) -> i64 {
            if r == rows {
                return 0;
            }
            let mut best = rec(w, rows, cols, r + 1, used); // row r unmatched
            for c in 0..cols {
                if !used[c] && w[r * cols + c] > 0 {
                    used[c] = true;
                    best = best.max(w[r * cols + c] + rec(w, rows, cols, r + 1, used));
                    used[c] = false;
                }
            }
            best
        }
        rec(w, rows, cols, 0, &mut vec![false; cols])
    }

    fn is_valid(m: &[Option<usize>], w: &[i64], cols: usize) -> bool {
        let mut seen = std::collections::HashSet::new();
        m.iter().enumerate().all(|(r, c)| match c {
            None => true,
            Some(c) => *c < cols && w[r * cols + c] > 0 && seen.insert(*c),
        })
    }

    #[test]
    fn dense_and_sparse_agree_with_brute_force() {
        let mut rng = Rng::new(7);
        for trial in 0..400 {
            let rows = 1 + rng.below(6) as usize;
            let cols = 1 + rng.below(6) as usize;
            let density = rng.range(0.1, 0.9);
            let mut w = vec![0i64; rows * cols];
            let mut edges = Vec::new();
            for r in 0..rows {
                for c in 0..cols {
                    if rng.bernoulli(density) {
                        // Quantised IoU weights in [0.5, 1] · 1e6, with frequent exact ties.
                        let wt = if trial % 3 == 0 {
                            500_000 + 100_000 * rng.below(6) as i64
                        } else {
                            500_000 + rng.below(500_001) as i64
                        };
                        w[r * cols + c] = wt;
                        edges.push((r, c, wt));
                    }
                }
            }
            let best = brute_force(&w, rows, cols);
            let dense = max_weight_assignment(&w, rows, cols);
            assert!(is_valid(&dense, &w, cols));
            assert_eq!(matching_weight(&w, cols, &dense), best, "dense, trial {trial}: {w:?}");
            let sparse = sparse_max_weight_matching(rows, cols, &edges);
            assert!(is_valid(&sparse, &w, cols));
            assert_eq!(matching_weight(&w, cols, &sparse), best, "sparse, trial {trial}: {w:?}");
        }
    }

    #[test]
    fn hungarian_prefers_total_weight_over_greedy() {
        // Greedy would take (0,0) = 9 and then (1,1) = 1 (total 10); optimum is 8 + 7 = 15.
        let w = [9, 8, 7, 1];
        assert_eq!(max_weight_assignment(&w, 2, 2), vec![Some(1), Some(0)]);
        // Rectangular both ways, and no edges at all.
        assert_eq!(max_weight_assignment(&[0, 5, 0], 1, 3), vec![Some(1)]);
        assert_eq!(max_weight_assignment(&[0, 5, 0], 3, 1), vec![None, Some(0), None]);
        assert_eq!(max_weight_assignment(&[0, 0, 0, 0], 2, 2), vec![None, None]);
        assert_eq!(max_weight_assignment(&[], 0, 3), Vec::<Option<usize>>::new());
        assert_eq!(max_weight_assignment(&[], 2, 0), vec![None, None]);
    }

    #[test]
    fn components_split_the_graph() {
        let edges = [(0, 0, 1), (1, 0, 1), (2, 3, 1), (3, 2, 1), (3, 3, 1)];
        let mut comps = components(5, 5, &edges);
        comps.sort();
        assert_eq!(comps, vec![(vec![0, 1], vec![0]), (vec![2, 3], vec![2, 3])]);
    }
}
