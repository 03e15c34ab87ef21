//! Learning by interaction: the loop that SAC, SQIL and RAQ share — act, store, update every
//! step, track the success of recent episodes, stop early at a success rate.
//!
//! The policy crate never touches the simulator: environments come through [`Environment`]
//! (the evaluation crate binds it to the simulator; tests bind toy tasks). Actions are in the
//! agent's (−1, 1) units; the binding scales them to the task's bounds.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::Path;

use tch::{Device, Kind, TchError, Tensor};

use crate::buffer::{ReplayBuffer, SqilReplay};
use crate::sac::{Batch, ObservationSpec, Sac, UpdateStats};

/// What the loop needs from a task.
pub trait Environment {
    /// One frame's observation (before frame stacking).
    fn frame_spec(&self) -> ObservationSpec;
    fn action_dim(&self) -> i64;
    fn reset(&mut self, seed: u64) -> Tensor;
    /// `action` in (−1, 1) per component.
    fn step(&mut self, action: &[f64]) -> EnvStep;
}

#[derive(Debug)]
pub struct EnvStep {
    pub obs: Tensor,
    pub reward: f64,
    /// The episode is over (success or time limit).
    pub done: bool,
    pub success: bool,
}

/// The last `k` frames concatenated along channels (pixels) — SAC-AE's frame stacking, so
/// that a single observation shows motion. States are not stacked.
#[derive(Debug)]
pub struct FrameStack {
    k: usize,
    frames: Vec<Tensor>,
}

impl FrameStack {
    pub fn new(k: usize) -> Self {
        Self {
            k: k.max(1),
            frames: Vec::new(),
        }
    }

    /// The spec of a stacked observation.
    pub fn spec(k: usize, frame: ObservationSpec) -> ObservationSpec {
        match frame {
            ObservationSpec::State { dim } => ObservationSpec::State { dim },
            ObservationSpec::Pixels { channels, size } => ObservationSpec::Pixels {
                channels: channels * k.max(1) as i64,
                size,
            },
        }
    }

    /// Starts an episode: the first frame fills every slot.
    pub fn reset(&mut self, frame: &Tensor) -> Tensor {
        self.frames = (0..self.k).map(|_| frame.shallow_clone()).collect();
        self.current()
    }

    pub fn push(&mut self, frame: &Tensor) -> Tensor {
        let _ = self.frames.remove(0);
        self.frames.push(frame.shallow_clone());
        self.current()
    }

    pub fn current(&self) -> Tensor {
        if self.frames[0].dim() == 1 {
            return self.frames.last().expect("frames").shallow_clone();
        }
        Tensor::cat(&self.frames, 0)
    }

    /// Stacked observations of a recorded sequence of frames (the first repeated before the
    /// start), as the loop would have seen them.
    pub fn stack_sequence(k: usize, frames: &[Tensor]) -> Vec<Tensor> {
        let mut stack = Self::new(k);
        frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                if i == 0 {
                    stack.reset(f)
                } else {
                    stack.push(f)
                }
            })
            .collect()
    }
}

/// Where rewards come from and what is stored and sampled.
pub trait RewardScheme {
    /// Stores one interaction (`env_reward` and `success` as the environment reported them).
    fn push(
        &mut self,
        obs: &Tensor,
        action: &[f64],
        env_reward: f64,
        next_obs: &Tensor,
        success: bool,
    );
    fn interactions(&self) -> usize;
    fn sample(&mut self, n: usize, rng: &mut StdRng, device: Device) -> Batch;
    /// Called after every environment step (RAQ queries and retrains here).
    fn after_step(&mut self, _step: u64) {}
    /// Writes what a resumed run needs (stored interactions, learnt rewards) into `dir`.
    fn save(&self, dir: &Path) -> Result<(), TchError>;
    /// Restores what [`RewardScheme::save`] wrote.
    fn load(&mut self, dir: &Path) -> Result<(), TchError>;
    /// Queries answered so far (RAQ; none for the others).
    fn queries(&self) -> &[crate::raq::Query] {
        &[]
    }
    /// Demonstration transitions held (SQIL; none for the others).
    fn demonstrations(&self) -> usize {
        0
    }
}

/// Plain SAC: the environment's own reward.
#[derive(Debug)]
pub struct EnvironmentReward(pub ReplayBuffer);

impl RewardScheme for EnvironmentReward {
    fn push(&mut self, obs: &Tensor, action: &[f64], r: f64, next: &Tensor, success: bool) {
        self.0.push(obs, action, r, next, false, success);
    }

    fn interactions(&self) -> usize {
        self.0.len()
    }

    fn sample(&mut self, n: usize, rng: &mut StdRng, device: Device) -> Batch {
        self.0.sample(n, rng, device)
    }

    fn save(&self, dir: &Path) -> Result<(), TchError> {
        self.0.save(&dir.join(INTERACTIONS))
    }

    fn load(&mut self, dir: &Path) -> Result<(), TchError> {
        self.0.load(&dir.join(INTERACTIONS))
    }
}

/// File of the agent's stored interactions in a checkpoint.
pub const INTERACTIONS: &str = "interactions.safetensors";

impl RewardScheme for SqilReplay {
    fn push(&mut self, obs: &Tensor, action: &[f64], _r: f64, next: &Tensor, success: bool) {
        self.push_agent(obs, action, next, false, success);
    }

    fn interactions(&self) -> usize {
        self.agent.len()
    }

    fn demonstrations(&self) -> usize {
        self.demos.len()
    }

    fn sample(&mut self, n: usize, rng: &mut StdRng, device: Device) -> Batch {
        SqilReplay::sample(self, n, rng, device)
    }

    /// Only the interactions: the demonstrations are the run's input, loaded again.
    fn save(&self, dir: &Path) -> Result<(), TchError> {
        self.agent.save(&dir.join(INTERACTIONS))
    }

    fn load(&mut self, dir: &Path) -> Result<(), TchError> {
        self.agent.load(&dir.join(INTERACTIONS))
    }
}

/// The `[online]` config: the interaction budget and when to stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineConfig {
    /// Environment steps in all.
    pub steps: u64,
    /// Steps with uniformly random actions before the policy acts (SAC-AE: 1000).
    pub random_steps: u64,
    /// Updates start once this many interactions are stored.
    pub updates_after: u64,
    /// Updates from the demonstrations alone before the first interaction (a scheme without
    /// demonstrations skips them). With `[sac] bc_weight` this starts the actor from
    /// behaviour cloning; 0 = SQIL as published.
    pub pretrain_updates: u64,
    /// One learning rate for the networks during pretraining (unset: the `[sac]` ones), so
    /// that a fast start can precede gentle online updates.
    pub pretrain_lr: Option<f64>,
    pub frame_stack: usize,
    pub replay_capacity: usize,
    /// Stop when the success rate of the last `success_window` episodes exceeds
    /// `stop_success_rate` (the paper: 75 % of the last 10).
    pub success_window: usize,
    pub stop_success_rate: Option<f64>,
    /// Evaluation episodes (mean action, no learning, apart from training) every this many
    /// steps, once before the first interaction and once at the stop; 0 = none, and the agent
    /// kept is the one with the best training window (the paper's rule). The binding runs
    /// them and keeps the agent that scores best there instead: the training window measures
    /// the noisy policy and lags its changes.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// The start perturbation of evaluation episodes, cm (the binding applies it; with a fixed
    /// start every episode of a deterministic policy would be the same one).
    pub eval_offset_cm: f64,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        Self {
            steps: 50_000,
            random_steps: 1000,
            updates_after: 1000,
            pretrain_updates: 0,
            pretrain_lr: None,
            frame_stack: 3,
            replay_capacity: 100_000,
            success_window: 10,
            stop_success_rate: Some(0.75),
            eval_every: 0,
            eval_episodes: 10,
            eval_offset_cm: 5.0,
        }
    }
}

/// One finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode: usize,
    /// Environment steps so far, this episode's included.
    pub steps: u64,
    pub length: usize,
    pub success: bool,
    pub env_return: f64,
    /// Success rate of the last `success_window` episodes (fewer at the start).
    pub recent_success_rate: f64,
    pub critic_loss: Option<f64>,
    pub alpha: Option<f64>,
}

/// Where a run stands: enough to resume it at an episode boundary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct OnlineProgress {
    /// Environment steps taken.
    pub steps: u64,
    /// Episodes finished.
    pub episodes: usize,
    /// Successes of the last `success_window` episodes, oldest first.
    pub recent: Vec<bool>,
    /// Steps and episodes when the success window first exceeded the stop rate.
    pub reached_stop_rate_at: Option<(u64, usize)>,
    /// Steps at the last evaluation (`eval_every`); none before the first.
    #[serde(default)]
    pub evaluated_at: Option<u64>,
}

impl OnlineProgress {
    pub fn recent_success_rate(&self) -> f64 {
        if self.recent.is_empty() {
            return 0.0;
        }
        self.recent.iter().filter(|&&s| s).count() as f64 / self.recent.len() as f64
    }
}

/// Where the loop hands control back after each episode.
pub struct EpisodeEnd<'a> {
    pub record: &'a EpisodeRecord,
    pub progress: &'a OnlineProgress,
    pub agent: &'a Sac,
    pub scheme: &'a dyn RewardScheme,
}

impl std::fmt::Debug for EpisodeEnd<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeEnd")
            .field("record", self.record)
            .field("progress", self.progress)
            .finish_non_exhaustive()
    }
}

/// Runs the loop on from `progress` (default for a new run; a checkpoint's to resume) until
/// `config.steps` or the stop rate, with episode `e` seeded `seed + e` and the sampling
/// generator seeded from `seed` and the step count. With `config.eval_every` > 0,
/// `evaluate(agent, progress)` runs before the first interaction (after any pretraining),
/// then at the first episode end `eval_every` steps after the last and at the episode end
/// that passes the stop rate; `on_episode` runs after every episode (checkpoints, logs). An
/// error in either stops the run. Returns the final progress.
// Two hooks rather than a trait object: each caller's closures borrow only what they need.
#[allow(clippy::too_many_arguments)]
pub fn train_online<E>(
    agent: &mut Sac,
    env: &mut dyn Environment,
    scheme: &mut dyn RewardScheme,
    config: &OnlineConfig,
    seed: u64,
    mut progress: OnlineProgress,
    mut evaluate: impl FnMut(&Sac, &OnlineProgress) -> Result<(), E>,
    mut on_episode: impl FnMut(EpisodeEnd) -> Result<(), E>,
) -> Result<OnlineProgress, E> {
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5ac0_0000 ^ progress.steps.rotate_left(32));
    let device = agent.device();
    let dim = env.action_dim() as usize;
    let mut stack = FrameStack::new(config.frame_stack);
    let mut obs = stack.reset(&env.reset(seed + progress.episodes as u64));
    let (mut length, mut env_return) = (0usize, 0.0);
    let mut last_stats: Option<UpdateStats> = None;
    if progress.steps == 0 && scheme.demonstrations() > 0 {
        // Before any interaction the scheme's batches are all demonstrations.
        agent.override_learning_rates(config.pretrain_lr);
        for _ in 0..config.pretrain_updates {
            let batch = scheme.sample(agent.config.batch_size as usize, &mut rng, device);
            last_stats = Some(agent.update(&batch));
        }
        agent.override_learning_rates(None);
    }
    if config.eval_every > 0 && progress.evaluated_at.is_none() {
        evaluate(agent, &progress)?;
        progress.evaluated_at = Some(progress.steps);
    }
    while progress.steps < config.steps {
        progress.steps += 1;
        let step = progress.steps;
        let action: Vec<f64> = if step <= config.random_steps {
            (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect()
        } else {
            let a = agent.act(&obs.unsqueeze(0), false).to_device(Device::Cpu);
            Vec::<f64>::try_from(a.to_kind(Kind::Double).flatten(0, -1)).expect("f64 action")
        };
        let result = env.step(&action);
        let next = stack.push(&result.obs);
        scheme.push(&obs, &action, result.reward, &next, result.success);
        scheme.after_step(step);
        length += 1;
        env_return += result.reward;
        if step > config.updates_after && scheme.interactions() > 0 {
            let batch = scheme.sample(agent.config.batch_size as usize, &mut rng, device);
            last_stats = Some(agent.update(&batch));
        }
        obs = next;
        if !result.done {
            continue;
        }
        progress.recent.push(result.success);
        if progress.recent.len() > config.success_window {
            progress.recent.remove(0);
        }
        let record = EpisodeRecord {
            episode: progress.episodes,
            steps: step,
            length,
            success: result.success,
            env_return,
            recent_success_rate: progress.recent_success_rate(),
            critic_loss: last_stats.map(|s| s.critic_loss),
            alpha: last_stats.map(|s| s.alpha),
        };
        progress.episodes += 1;
        let stop = config.stop_success_rate.is_some_and(|rate| {
            progress.recent.len() == config.success_window && record.recent_success_rate > rate
        });
        if stop && progress.reached_stop_rate_at.is_none() {
            progress.reached_stop_rate_at = Some((step, progress.episodes));
        }
        // The agent that passes the stop rate is evaluated too, whenever the last evaluation was.
        if config.eval_every > 0
            && (stop
                || progress
                    .evaluated_at
                    .is_none_or(|at| step >= at + config.eval_every))
        {
            evaluate(agent, &progress)?;
            progress.evaluated_at = Some(step);
        }
        on_episode(EpisodeEnd {
            record: &record,
            progress: &progress,
            agent,
            scheme,
        })?;
        if stop {
            break;
        }
        obs = stack.reset(&env.reset(seed + progress.episodes as u64));
        length = 0;
        env_return = 0.0;
    }
    Ok(progress)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_stacks_repeat_the_first_frame_and_slide() {
        let f = |v: u8| Tensor::full([1, 2, 2], v as i64, (Kind::Uint8, Device::Cpu));
        let frames: Vec<Tensor> = (0..4).map(f).collect();
        let stacked = FrameStack::stack_sequence(3, &frames);
        let first_pixels =
            |t: &Tensor| -> Vec<u8> { Vec::try_from(t.select(1, 0).select(1, 0)).unwrap() };
        assert_eq!(first_pixels(&stacked[0]), vec![0, 0, 0]);
        assert_eq!(first_pixels(&stacked[1]), vec![0, 0, 1]);
        assert_eq!(first_pixels(&stacked[3]), vec![1, 2, 3]);
        assert_eq!(
            FrameStack::spec(
                3,
                ObservationSpec::Pixels {
                    channels: 6,
                    size: 8
                }
            ),
            ObservationSpec::Pixels {
                channels: 18,
                size: 8
            }
        );
    }
}
