//! Schedules as pure functions of the step, owned by the training loop.
use serde::{Deserialize, Serialize};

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

/// Warm-up policy for the offset / predictor branches (paper Tab. ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Warmup {
    /// Everything from step 0.
    None,
    /// First stage: Softmap only; then everything end to end.
    OneStage,
    /// Softmap only; then offset + predictor with gradients detached from the encoder; then end to end.
    TwoStage,
}

/// Training phase of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Phase 0: only the encoder Softmap loss.
    SoftmapOnly,
    /// Phase 1: offset and predictor branches on, detached from the student encoder.
    Detached,
    /// Phase 2: everything end to end.
    Joint,
}

/// The phase of `step` given the warm-up policy and its stage fractions of `total`.
pub fn phase(step: u64, total: u64, warmup: Warmup, first: f64, second: f64) -> Phase {
    let s1 = (first * total as f64).round() as u64;
    let s2 = ((first + second) * total as f64).round() as u64;
    match warmup {
        Warmup::None => Phase::Joint,
        Warmup::OneStage => {
            if step < s1 {
                Phase::SoftmapOnly
            } else {
                Phase::Joint
            }
        }
        Warmup::TwoStage => {
            if step < s1 {
                Phase::SoftmapOnly
            } else if step < s2 {
                Phase::Detached
            } else {
                Phase::Joint
            }
        }
    }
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
        assert!((ema_momentum(0, 100, 0.994) - 0.994).abs() < 1e-15);
        assert!((ema_momentum(100, 100, 0.994) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn phases_switch_at_the_configured_steps() {
        let p: Vec<Phase> = (0..100).map(|s| phase(s, 100, Warmup::TwoStage, 0.1, 0.1)).collect();
        assert!(p[..10].iter().all(|&x| x == Phase::SoftmapOnly));
        assert!(p[10..20].iter().all(|&x| x == Phase::Detached));
        assert!(p[20..].iter().all(|&x| x == Phase::Joint));
        assert_eq!(phase(9, 100, Warmup::OneStage, 0.1, 0.1), Phase::SoftmapOnly);
        assert_eq!(phase(10, 100, Warmup::OneStage, 0.1, 0.1), Phase::Joint);
        assert_eq!(phase(0, 100, Warmup::None, 0.1, 0.1), Phase::Joint);
        assert_eq!(phase(25, 100, Warmup::TwoStage, 0.2, 0.1), Phase::Detached);
    }
}
