//! Actions scaled to (−1, 1) per dimension with the demonstration set's min and max (the
//! policy's tanh output range), and back when acting.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionNormaliser {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// Below this range a dimension is taken as constant (it would divide by ~0).
const MIN_RANGE: f64 = 1e-9;

impl ActionNormaliser {
    /// From demonstration actions `rows` (each of the same length).
    pub fn fit(rows: &[Vec<f64>]) -> Self {
        let dim = rows.first().map_or(0, Vec::len);
        let mut min = vec![f64::INFINITY; dim];
        let mut max = vec![f64::NEG_INFINITY; dim];
        for r in rows {
            for (j, &v) in r.iter().enumerate() {
                min[j] = min[j].min(v);
                max[j] = max[j].max(v);
            }
        }
        Self { min, max }
    }

    /// [`Self::fit`] with the demonstrations' range filling only `fraction` (0, 1] of (−1, 1),
    /// about its centre: their extreme actions then map to ±`fraction`, inside the span a
    /// tanh output reaches with a finite input, instead of onto its asymptotes.
    pub fn fit_within(rows: &[Vec<f64>], fraction: f64) -> Self {
        let fitted = Self::fit(rows);
        if fraction == 1.0 {
            return fitted; // exactly `fit`'s range, as runs made before this option had
        }
        let widen = 1.0 / fraction;
        let (min, max) = fitted
            .min
            .iter()
            .zip(&fitted.max)
            .map(|(a, b)| {
                let (centre, half) = (0.5 * (a + b), 0.5 * (b - a) * widen);
                (centre - half, centre + half)
            })
            .unzip();
        Self { min, max }
    }

    pub fn dim(&self) -> usize {
        self.min.len()
    }

    fn centre_and_half_range(&self, kind: Kind) -> (Tensor, Tensor) {
        let centre: Vec<f64> = self
            .min
            .iter()
            .zip(&self.max)
            .map(|(a, b)| 0.5 * (a + b))
            .collect();
        let half: Vec<f64> = self
            .min
            .iter()
            .zip(&self.max)
            .map(|(a, b)| (0.5 * (b - a)).max(MIN_RANGE))
            .collect();
        (
            Tensor::from_slice(&centre).to_kind(kind),
            Tensor::from_slice(&half).to_kind(kind),
        )
    }

    /// N×A actions to (−1, 1).
    pub fn normalise(&self, actions: &Tensor) -> Tensor {
        let (c, h) = self.centre_and_half_range(actions.kind());
        (actions - c.to_device(actions.device())) / h.to_device(actions.device())
    }

    /// N×A values in (−1, 1) back to actions.
    pub fn denormalise(&self, values: &Tensor) -> Tensor {
        let (c, h) = self.centre_and_half_range(values.kind());
        values * h.to_device(values.device()) + c.to_device(values.device())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_the_demo_range_to_minus_one_one_and_back() {
        let rows = vec![
            vec![-0.02, 0.0, 0.5],
            vec![0.01, 0.0, 1.5],
            vec![0.0, 0.0, 1.0],
        ];
        let n = ActionNormaliser::fit(&rows);
        assert_eq!(n.min, vec![-0.02, 0.0, 0.5]);
        let t = Tensor::from_slice(&[-0.02f64, 0.0, 0.5, 0.01, 0.0, 1.5]).view([2, 3]);
        let z = n.normalise(&t);
        let v = Vec::<f64>::try_from(z.flatten(0, -1)).unwrap();
        // A constant dimension maps to 0, not NaN.
        assert_eq!(v, vec![-1.0, 0.0, -1.0, 1.0, 0.0, 1.0]);
        let back = Vec::<f64>::try_from(n.denormalise(&z).flatten(0, -1)).unwrap();
        for (a, b) in back.iter().zip([-0.02, 0.0, 0.5, 0.01, 0.0, 1.5]) {
            assert!((a - b).abs() < 1e-12);
        }
    }

    #[test]
    fn a_fraction_of_the_range_keeps_the_extremes_off_the_asymptotes() {
        let rows = vec![vec![-0.02, 0.5], vec![0.01, 1.5], vec![0.0, 1.0]];
        let n = ActionNormaliser::fit_within(&rows, 0.5);
        let t = Tensor::from_slice(&[-0.02f64, 0.5, 0.01, 1.5]).view([2, 2]);
        let v = Vec::<f64>::try_from(n.normalise(&t).flatten(0, -1)).unwrap();
        for (got, want) in v.iter().zip([-0.5, -0.5, 0.5, 0.5]) {
            assert!((got - want).abs() < 1e-12, "{v:?}");
        }
        let back = Vec::<f64>::try_from(n.denormalise(&n.normalise(&t)).flatten(0, -1)).unwrap();
        for (got, want) in back.iter().zip([-0.02, 0.5, 0.01, 1.5]) {
            assert!((got - want).abs() < 1e-12, "{back:?}");
        }
        assert_eq!(
            ActionNormaliser::fit_within(&rows, 1.0),
            ActionNormaliser::fit(&rows)
        );
    }
}
