//! Rollouts: `trials` episodes per start offset in a vectorised environment (seeds
//! `seed + i`, the same for every controller, so policies are compared on the same starts),
//! each run until the task reports done (success or time limit). Every trial's episode is
//! fingerprinted (its first observation and every action), so a cell says how many of its
//! trials were distinct episodes: where all were one (a deterministic controller from one
//! start), its rate is that episode's outcome, n = 1, however many trials ran. Batched network
//! inference can round differently in different batch slots, and from the same start such
//! trials do diverge (one BC policy succeeded in 29 of 30 identical starts): those count as
//! distinct, because their outcomes are.

use serde::{Deserialize, Serialize};
use watchlearn_sim::env::{EnvConfig, EnvError, Obs, VecEnv};
use watchlearn_sim::task::ActionError;

use crate::controllers::Controller;
use crate::wilson::wilson_interval;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("controller {controller}: {cause}")]
    Action {
        controller: String,
        cause: ActionError,
    },
}

/// One cell of a robustness table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub controller: String,
    pub offset_cm: f64,
    pub trials: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// 95 % Wilson interval of the success rate.
    pub wilson_95: [f64; 2],
    /// Mean steps to success over the successful trials.
    pub mean_steps_to_success: Option<f64>,
    /// How many of the trials were distinct episodes (by their first observation and every
    /// action); 0 in tables written before this was counted.
    #[serde(default)]
    pub distinct_episodes: usize,
}

impl CellResult {
    /// Whether the trials could not differ: every one was the same episode.
    pub fn single_episode(&self) -> bool {
        self.distinct_episodes == 1 && self.trials > 1
    }
}

/// A running fingerprint of one episode, from its first observation.
fn fingerprint_start(obs: &Obs) -> std::hash::DefaultHasher {
    use std::hash::Hash;
    // `DefaultHasher::new()` is the same function in every process: fingerprints compare.
    let mut h = std::hash::DefaultHasher::new();
    for v in &obs.views {
        v.rgb.hash(&mut h);
    }
    for x in obs.proprio {
        x.to_bits().hash(&mut h);
    }
    h
}

fn fingerprint_action(h: &mut std::hash::DefaultHasher, action: &[f64]) {
    use std::hash::Hash;
    for x in action {
        x.to_bits().hash(h);
    }
}

/// Evaluates `controller` at each offset; `batch` environments run at a time on `threads`
/// threads, and `on_episode` is called as each episode ends.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    base: &EnvConfig,
    controller: &mut dyn Controller,
    offsets_cm: &[f64],
    trials: usize,
    seed: u64,
    batch: usize,
    threads: usize,
    on_episode: impl FnMut(),
) -> Result<Vec<CellResult>, EvalError> {
    evaluate_observed(
        base,
        controller,
        offsets_cm,
        trials,
        seed,
        batch,
        threads,
        on_episode,
        |_, _, _| {},
    )
}

/// [`evaluate`], also showing `on_frame(offset_cm, trial, observation)` every observation of
/// every running trial (its first included), e.g. to make rollout GIFs.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_observed(
    base: &EnvConfig,
    controller: &mut dyn Controller,
    offsets_cm: &[f64],
    trials: usize,
    seed: u64,
    batch: usize,
    threads: usize,
    mut on_episode: impl FnMut(),
    mut on_frame: impl FnMut(f64, usize, &Obs),
) -> Result<Vec<CellResult>, EvalError> {
    let mut cells = Vec::new();
    for &offset_cm in offsets_cm {
        let config = EnvConfig {
            tasks: base.tasks.with_offset_cm(offset_cm),
            ..base.clone()
        };
        let (mut successes, mut steps_sum) = (0, 0usize);
        let mut episodes = std::collections::BTreeSet::new();
        let mut start = 0;
        while start < trials {
            let n = batch.max(1).min(trials - start);
            let mut vec = VecEnv::new(&config, n, threads)?;
            let seeds: Vec<u64> = (0..n as u64).map(|i| seed + (start as u64) + i).collect();
            let mut obs = vec.reset(&seeds);
            controller.begin(&mut vec.envs);
            for (i, o) in obs.iter().enumerate() {
                on_frame(offset_cm, start + i, o);
            }
            let mut hashes: Vec<_> = obs.iter().map(fingerprint_start).collect();
            let mut finished: Vec<Option<(bool, usize)>> = vec![None; n];
            let mut step = 0;
            while finished.iter().any(Option::is_none) {
                let actions = controller.act(&vec.envs, &obs, step);
                for ((h, a), f) in hashes.iter_mut().zip(&actions).zip(&finished) {
                    if f.is_none() {
                        fingerprint_action(h, a);
                    }
                }
                let results = vec.step(&actions).map_err(|cause| EvalError::Action {
                    controller: controller.name(),
                    cause,
                })?;
                step += 1;
                obs = Vec::with_capacity(n);
                for (i, r) in results.into_iter().enumerate() {
                    if finished[i].is_none() {
                        on_frame(offset_cm, start + i, &r.obs);
                        if r.done {
                            finished[i] = Some((r.success, step));
                            on_episode();
                        }
                    }
                    obs.push(r.obs);
                }
            }
            episodes.extend(hashes.iter().map(std::hash::Hasher::finish));
            for (success, steps) in finished.into_iter().flatten() {
                if success {
                    successes += 1;
                    steps_sum += steps;
                }
            }
            start += n;
        }
        let (lo, hi) = wilson_interval(successes, trials, 1.96);
        cells.push(CellResult {
            controller: controller.name(),
            offset_cm,
            trials,
            successes,
            success_rate: successes as f64 / trials.max(1) as f64,
            wilson_95: [lo, hi],
            mean_steps_to_success: (successes > 0).then(|| steps_sum as f64 / successes as f64),
            distinct_episodes: episodes.len(),
        });
    }
    Ok(cells)
}

/// The paper's Tables 3–4 layout: one row per controller, one column per offset, each cell
/// "success % [95 % Wilson interval]" — or "success % (n = 1)" where every trial was the same
/// episode, since an interval over copies of one outcome would claim what was not measured.
pub fn markdown_table(cells: &[CellResult]) -> String {
    let mut offsets: Vec<f64> = Vec::new();
    let mut rows: Vec<String> = Vec::new();
    for c in cells {
        if !offsets.contains(&c.offset_cm) {
            offsets.push(c.offset_cm);
        }
        if !rows.contains(&c.controller) {
            rows.push(c.controller.clone());
        }
    }
    let mut text = String::from("| policy |");
    for o in &offsets {
        text += &format!(" ±{o} cm |");
    }
    text += "\n|---|";
    text += &"---|".repeat(offsets.len());
    text += "\n";
    for r in &rows {
        text += &format!("| {r} |");
        for o in &offsets {
            match cells
                .iter()
                .find(|c| &c.controller == r && c.offset_cm == *o)
            {
                Some(c) if c.single_episode() => {
                    text += &format!(" {:.0} % (n = 1) |", 100.0 * c.success_rate)
                }
                Some(c) => {
                    text += &format!(
                        " {:.0} % [{:.0}, {:.0}] |",
                        100.0 * c.success_rate,
                        100.0 * c.wilson_95[0],
                        100.0 * c.wilson_95[1]
                    )
                }
                None => text += " – |",
            }
        }
        text += "\n";
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controllers::{BlindController, OracleController};
    use watchlearn_policy::BlindReplay;
    use watchlearn_sim::task::TaskKind;

    fn tiny(task: TaskKind) -> EnvConfig {
        let mut c = EnvConfig {
            task,
            ..Default::default()
        };
        c.cameras.size = 16;
        c
    }

    #[test]
    fn the_oracle_succeeds_and_standing_still_fails() {
        let config = tiny(TaskKind::Place);
        let cells = evaluate(
            &config,
            &mut OracleController,
            &[0.0, 5.0],
            4,
            7,
            4,
            2,
            || {},
        )
        .unwrap();
        assert_eq!(cells.len(), 2);
        for c in &cells {
            assert_eq!(c.successes, 4, "{c:?}");
            assert!(c.mean_steps_to_success.unwrap() > 10.0);
        }
        let mut still = BlindController(BlindReplay {
            actions: vec![],
            dim: 3,
        });
        assert_eq!(
            cells[1].distinct_episodes, 4,
            "starts spread over 5 cm differ"
        );
        let cells = evaluate(&config, &mut still, &[0.0, 5.0], 2, 7, 2, 2, || {}).unwrap();
        assert_eq!(cells[0].successes, 0);
        assert!(cells[0].wilson_95[1] < 0.85);
        // From the nominal start with no jitter the two trials are one episode: n = 1.
        assert_eq!(cells[0].distinct_episodes, 1);
        assert_eq!(cells[1].distinct_episodes, 2);
        let table = markdown_table(&cells);
        assert!(
            table.contains("| blind replay | 0 % (n = 1) | 0 % [0, 66] |"),
            "{table}"
        );
        // A controller with the wrong action length is an error, not a panic.
        let mut wrong = BlindController(BlindReplay {
            actions: vec![],
            dim: 2,
        });
        let err = evaluate(&config, &mut wrong, &[0.0], 1, 7, 1, 1, || {}).unwrap_err();
        assert!(err.to_string().contains("blind replay"), "{err}");
    }
}
