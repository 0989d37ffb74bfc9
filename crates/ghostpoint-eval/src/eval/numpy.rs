//! The few NumPy primitives the nuScenes devkit's metric depends on, reproduced with NumPy's exact
//! semantics so that our numbers match the devkit's to the last bit where that is cheap:
//!
//! * [`linspace`]: `np.linspace(start, stop, num)` computes `i * step + start` and then sets the last
//!   element to `stop` (so `linspace(0, 1, 101)[35]` is `35 * 0.01`, not `0.35`).
//! * [`interp`]: `np.interp(x, xp, fp, left, right)`: `xp` non-decreasing; below `xp[0]` gives `left`
//!   (default `fp[0]`), above `xp[-1]` gives `right` (default `fp[-1]`); otherwise the segment starts
//!   at the *last* `xp[j] <= x`, an exact hit returns `fp[j]`, and a NaN from the slope formula is
//!   retried from the other end of the segment.
//! * [`sum`] / [`mean`]: NumPy's pairwise summation (8 running partial sums for blocks up to 128
//!   elements, halving above), which `np.mean` and `np.sum` use on contiguous float arrays.
//! * [`nanmean`]: NaNs replaced by 0 for the sum, divided by the count of non-NaN values.
//! * [`py_mod`]: Python's float `%` (the result takes the sign of the divisor).

/// `np.linspace(start, stop, num)` with `endpoint=True`.
pub fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 0 {
        return Vec::new();
    }
    if num == 1 {
        return vec![start];
    }
    let step = (stop - start) / (num - 1) as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    v[num - 1] = stop;
    v
}

/// `np.interp(x, xp, fp, left, right)`. `xp` must be non-decreasing and as long as `fp`; an empty `xp`
/// gives NaN everywhere (NumPy raises instead).
pub fn interp(x: &[f64], xp: &[f64], fp: &[f64], left: Option<f64>, right: Option<f64>) -> Vec<f64> {
    let n = xp.len().min(fp.len());
    if n == 0 {
        return vec![f64::NAN; x.len()];
    }
    let lval = left.unwrap_or(fp[0]);
    let rval = right.unwrap_or(fp[n - 1]);
    x.iter()
        .map(|&xv| {
            if n == 1 {
                return if xv < xp[0] {
                    lval
                } else if xv > xp[0] {
                    rval
                } else {
                    fp[0]
                };
            }
            if xv > xp[n - 1] {
                return rval;
            }
            if xv < xp[0] {
                return lval;
            }
            // Last index with xp[j] <= x.
            let j = xp[..n].partition_point(|&v| v <= xv);
            if j == 0 {
                // Only reachable for a NaN x: NumPy then interpolates from the first segment.
                let slope = (fp[1] - fp[0]) / (xp[1] - xp[0]);
                return slope * (xv - xp[0]) + fp[0];
            }
            let j = j - 1;
            if j == n - 1 || xp[j] == xv {
                return fp[j];
            }
            let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
            let mut r = slope * (xv - xp[j]) + fp[j];
            if r.is_nan() {
                r = slope * (xv - xp[j + 1]) + fp[j + 1];
                if r.is_nan() && fp[j] == fp[j + 1] {
                    r = fp[j];
                }
            }
            r
        })
        .collect()
}

/// NumPy's `pairwise_sum` for doubles.
fn pairwise(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        let mut res = 0.0;
        for v in a {
            res += v;
        }
        res
    } else if n <= 128 {
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&a[..8]);
        let mut i = 8;
        while i < n - (n % 8) {
            for k in 0..8 {
                r[k] += a[i + k];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        while i < n {
            res += a[i];
            i += 1;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise(&a[..n2]) + pairwise(&a[n2..])
    }
}

/// `np.sum` of a contiguous float64 array (the reduction starts from the identity 0.0).
pub fn sum(a: &[f64]) -> f64 {
    0.0 + pairwise(a)
}

/// `np.mean`; NaN for an empty slice (NumPy warns and returns NaN).
pub fn mean(a: &[f64]) -> f64 {
    if a.is_empty() {
        return f64::NAN;
    }
    sum(a) / a.len() as f64
}

/// `np.nanmean`; NaN when every value is NaN.
pub fn nanmean(a: &[f64]) -> f64 {
    let cleaned: Vec<f64> = a.iter().map(|v| if v.is_nan() { 0.0 } else { *v }).collect();
    let count = a.iter().filter(|v| !v.is_nan()).count();
    if count == 0 {
        return f64::NAN;
    }
    sum(&cleaned) / count as f64
}

/// Python's `a % b` for floats.
pub fn py_mod(a: f64, b: f64) -> f64 {
    let m = a % b;
    if m != 0.0 {
        if (b < 0.0) != (m < 0.0) {
            m + b
        } else {
            m
        }
    } else {
        0.0f64.copysign(b)
    }
}

/// Python's `round(x)` for floats (ties to even), as used for `round(100 * min_recall)`.
pub fn py_round(x: f64) -> f64 {
    x.round_ties_even()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linspace_matches_numpy_construction() {
        let r = linspace(0.0, 1.0, 101);
        assert_eq!(r.len(), 101);
        assert_eq!(r[0], 0.0);
        assert_eq!(r[100], 1.0);
        // NumPy computes 35 * 0.01 = 0.35000000000000003, not the literal 0.35 (= 35 / 100).
        assert_eq!(r[35], 35.0 * 0.01);
        assert_ne!(r[35], 0.35);
        assert_eq!(r[50], 0.5);
    }

    #[test]
    fn interp_edges_like_numpy() {
        let xp = [0.1, 0.2, 0.2, 0.4];
        let fp = [1.0, 0.8, 0.6, 0.5];
        // Below the range: left default fp[0]; above: right.
        assert_eq!(interp(&[0.0], &xp, &fp, None, Some(0.0)), vec![1.0]);
        assert_eq!(interp(&[0.5], &xp, &fp, None, Some(0.0)), vec![0.0]);
        assert_eq!(interp(&[0.5], &xp, &fp, None, None), vec![0.5]);
        // Exactly on the last point: fp[-1], not `right`.
        assert_eq!(interp(&[0.4], &xp, &fp, None, Some(0.0)), vec![0.5]);
        // On a duplicated xp: the last of the run wins.
        assert_eq!(interp(&[0.2], &xp, &fp, None, None), vec![0.6]);
        // Inside a segment: linear.
        let v = interp(&[0.3], &xp, &fp, None, None)[0];
        assert!((v - 0.55).abs() < 1e-15);
        let v = interp(&[0.15], &xp, &fp, None, None)[0];
        assert!((v - 0.9).abs() < 1e-15);
        // A single sample point.
        assert_eq!(interp(&[0.0, 1.0, 2.0], &[1.0], &[7.0], Some(-1.0), Some(9.0)), vec![-1.0, 7.0, 9.0]);
        // Infinite slope part retried from the other end (NumPy's NaN fallback).
        let v = interp(&[0.5], &[0.0, 1.0], &[f64::INFINITY, f64::INFINITY], None, None)[0];
        assert_eq!(v, f64::INFINITY);
    }

    #[test]
    fn pairwise_sum_differs_from_naive_as_numpy_does() {
        // Ten values where the summation order matters in the last bit.
        let a = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1e-17];
        let naive: f64 = a.iter().fold(0.0, |s, v| s + v);
        let pw = sum(&a);
        // NumPy: ((0.1+0.2)+(0.3+0.4))+((0.5+0.6)+(0.7+0.8)) + 0.9 + 1e-17.
        let expect = ((0.1 + 0.2) + (0.3 + 0.4)) + ((0.5 + 0.6) + (0.7 + 0.8)) + 0.9 + 1e-17;
        assert_eq!(pw, expect);
        assert!((pw - naive).abs() < 1e-12);
        // Long arrays split recursively; the result stays accurate.
        let long: Vec<f64> = (0..1000).map(|i| i as f64 * 0.001).collect();
        assert!((sum(&long) - 499.5).abs() < 1e-9);
        assert!(mean(&[]).is_nan());
        assert_eq!(nanmean(&[1.0, f64::NAN, 3.0]), 2.0);
        assert!(nanmean(&[f64::NAN]).is_nan());
    }

    #[test]
    fn python_mod_and_round() {
        assert_eq!(py_mod(-1.0, 3.0), 2.0);
        assert_eq!(py_mod(4.0, 3.0), 1.0);
        assert_eq!(py_mod(-3.0, 3.0), 0.0);
        assert_eq!(py_round(100.0 * 0.1), 10.0);
        assert_eq!(py_round(2.5), 2.0);
    }
}
