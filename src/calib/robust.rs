//! The Huber loss every robust fit of the calibration uses (per-frame pose fit, detector
//! and holder bundle adjustments): quadratic for residuals up to the threshold `k`, linear
//! beyond, so that a mismatched sphere pulls with a bounded force.

/// The IRLS weight of a residual of norm `r` (≥ 0) at threshold `k`: 1 inside `k`,
/// `k / r` outside (the Huber loss's ρ'(r) / r).
pub fn huber_weight(r: f64, k: f64) -> f64 {
    if r <= k {
        1.0
    } else {
        k / r
    }
}

/// √[`huber_weight`], the factor a weighted least-squares row is scaled by.
pub fn huber_sqrt_weight(r: f64, k: f64) -> f64 {
    huber_weight(r, k).sqrt()
}

/// The Huber cost of residual norms at threshold `k`: Σ ½ r² inside `k`, k r − ½ k²
/// outside (continuous with a continuous slope at `k`).
pub fn huber_cost(norms: &[f64], k: f64) -> f64 {
    norms
        .iter()
        .map(|&r| {
            if r <= k {
                0.5 * r * r
            } else {
                k * r - 0.5 * k * k
            }
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_weight_is_one_inside_k_and_k_over_r_outside() {
        let k = 0.4;
        for r in [0.0, 0.1, 0.399, 0.4] {
            assert_eq!(huber_weight(r, k), 1.0, "r = {r}");
            assert_eq!(huber_sqrt_weight(r, k), 1.0, "r = {r}");
        }
        for r in [0.41, 1.0, 7.5] {
            assert!((huber_weight(r, k) - k / r).abs() < 1e-15, "r = {r}");
            assert!(
                (huber_sqrt_weight(r, k).powi(2) - k / r).abs() < 1e-15,
                "r = {r}"
            );
        }
    }

    #[test]
    fn the_cost_is_continuous_at_k_and_its_slope_is_the_weight_times_r() {
        let k = 0.4;
        let eps = 1e-9;
        let below = huber_cost(&[k - eps], k);
        let above = huber_cost(&[k + eps], k);
        assert!((below - 0.5 * k * k).abs() < 1e-9 && (above - below).abs() < 1e-8);
        // ρ'(r) = w(r) r on both sides, by central differences.
        for r in [0.2, 0.9, 3.0] {
            let h = 1e-6;
            let slope = (huber_cost(&[r + h], k) - huber_cost(&[r - h], k)) / (2.0 * h);
            assert!(
                (slope - huber_weight(r, k) * r).abs() < 1e-6,
                "r = {r}: {slope}"
            );
        }
        // The cost of several residuals is the sum of theirs.
        let total = huber_cost(&[0.2, 0.9, 3.0], k);
        let parts: f64 = [0.2, 0.9, 3.0].iter().map(|&r| huber_cost(&[r], k)).sum();
        assert!((total - parts).abs() < 1e-15);
    }
}
