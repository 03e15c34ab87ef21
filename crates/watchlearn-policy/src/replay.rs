//! The floor every visual policy must beat: replay the mean demonstration's actions step by
//! step, blind to the images. With a fixed start it may already succeed; with start offsets it
//! cannot correct, which is where a policy shows that it sees.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlindReplay {
    /// The mean action at each step, averaged over the demonstrations still running then.
    pub actions: Vec<Vec<f64>>,
    /// Action components (kept for standing still after the end, or with no demos).
    pub dim: usize,
}

impl BlindReplay {
    /// From demonstrations' action sequences (of possibly different lengths).
    pub fn from_demonstrations(demos: &[Vec<Vec<f64>>]) -> Self {
        let longest = demos.iter().map(Vec::len).max().unwrap_or(0);
        let dim = demos
            .iter()
            .flat_map(|d| d.first())
            .map(Vec::len)
            .next()
            .unwrap_or(0);
        let actions = (0..longest)
            .map(|t| {
                let running: Vec<&Vec<f64>> = demos.iter().filter_map(|d| d.get(t)).collect();
                (0..dim)
                    .map(|j| running.iter().map(|a| a[j]).sum::<f64>() / running.len() as f64)
                    .collect()
            })
            .collect();
        Self { actions, dim }
    }

    /// The action at `step`; after the replay ends, standing still.
    pub fn action(&self, step: usize) -> Vec<f64> {
        match self.actions.get(step) {
            Some(a) => a.clone(),
            None => vec![0.0; self.dim],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_the_demos_running_at_each_step_then_stands_still() {
        let demos = vec![
            vec![vec![1.0, 0.0], vec![1.0, 2.0]],
            vec![vec![3.0, 0.0], vec![3.0, 4.0], vec![5.0, 6.0]],
        ];
        let r = BlindReplay::from_demonstrations(&demos);
        assert_eq!(r.action(0), vec![2.0, 0.0]);
        assert_eq!(r.action(1), vec![2.0, 3.0]);
        assert_eq!(r.action(2), vec![5.0, 6.0]);
        assert_eq!(r.action(3), vec![0.0, 0.0]);
    }
}
