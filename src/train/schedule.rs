//! Schedules as pure functions of the step, shared by pretraining and detection.

/// Learning rate: linear warm-up from `start` to `base` over `warmup` steps, then a half cosine to
/// `final_` at `total` (Sonata's `CosineScheduler` shape; the paper's "cosine, 5 % warm-up").
pub fn warmup_cosine(step: u64, total: u64, warmup: u64, start: f64, base: f64, final_: f64) -> f64 {
    if total == 0 {
        return base;
    }
    if step < warmup {
        return start + (base - start) * step as f64 / warmup.max(1) as f64;
    }
    let span = (total - warmup.min(total)).max(1) as f64;
    let t = ((step - warmup) as f64 / span).min(1.0);
    final_ + 0.5 * (base - final_) * (1.0 + (std::f64::consts::PI * t).cos())
}

/// EMA momentum: cosine from `base` (0.994) to 1 over all steps: m(t) = 1 − (1 − base)(1 + cos(π t/T))/2.
pub fn ema_momentum(step: u64, total: u64, base: f64) -> f64 {
    if total == 0 {
        return base;
    }
    let t = (step as f64 / total as f64).min(1.0);
    1.0 - (1.0 - base) * (1.0 + (std::f64::consts::PI * t).cos()) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn end_points() {
        assert_eq!(warmup_cosine(0, 100, 5, 1e-5, 1e-4, 1e-8), 1e-5);
        assert!((warmup_cosine(5, 100, 5, 1e-5, 1e-4, 1e-8) - 1e-4).abs() < 1e-15);
        assert!((warmup_cosine(100, 100, 5, 1e-5, 1e-4, 1e-8) - 1e-8).abs() < 1e-15);
        assert!(warmup_cosine(50, 100, 5, 1e-5, 1e-4, 1e-8) < 1e-4);
        // Half way through the cosine: the mean of base and final.
        assert!((warmup_cosine(52, 100, 4, 0.0, 1.0, 0.0) - 0.5).abs() < 1e-12);
        assert!((ema_momentum(0, 100, 0.994) - 0.994).abs() < 1e-15);
        assert!((ema_momentum(50, 100, 0.994) - 0.997).abs() < 1e-12);
        assert!((ema_momentum(100, 100, 0.994) - 1.0).abs() < 1e-15);
    }
}
