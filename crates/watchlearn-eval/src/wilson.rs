//! The Wilson score interval for a binomial proportion: unlike the normal approximation it
//! stays inside [0, 1] and is sensible at 0 and 100 % successes, which robust policies reach.

/// The interval for `successes` out of `trials` at normal quantile `z` (1.96 for 95 %).
pub fn wilson_interval(successes: usize, trials: usize, z: f64) -> (f64, f64) {
    if trials == 0 {
        return (0.0, 1.0);
    }
    let n = trials as f64;
    let p = successes as f64 / n;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_published_values() {
        // Wilson (1927) / Newcombe (1998), 95 %: 81 of 263 → [0.2553, 0.3662]; 0 of 10 →
        // [0, 0.2775]; 10 of 10 → [0.7225, 1].
        let close =
            |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 5e-4 && (a.1 - b.1).abs() < 5e-4;
        assert!(close(wilson_interval(81, 263, 1.96), (0.2553, 0.3662)));
        assert!(close(wilson_interval(0, 10, 1.96), (0.0, 0.2775)));
        assert!(close(wilson_interval(10, 10, 1.96), (0.7225, 1.0)));
        let (lo, hi) = wilson_interval(99, 100, 1.96);
        assert!(lo < 0.99 && hi > 0.99 && hi <= 1.0);
    }
}
