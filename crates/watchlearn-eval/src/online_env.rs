//! The simulator behind the policy crate's `Environment` trait (for SQIL and RAQ), and the
//! controller that drives a SAC-AE agent during evaluation.

use std::borrow::Borrow;

use tch::{Device, Kind, Tensor};
use watchlearn_policy::{EnvStep, Environment, FrameStack, ObservationSpec, Sac};
use watchlearn_sim::env::{Env, EnvConfig, EnvError, Obs};

use crate::controllers::{Controller, view_rgb};

/// The views at `views` (indices into `Obs::views`) as one uint8 tensor 3·V×S×S, views in
/// that order, RGB within each.
pub fn observation_frame(obs: &Obs, views: &[usize]) -> Tensor {
    let images: Vec<Tensor> = views.iter().map(|&i| view_rgb(&obs.views[i])).collect();
    Tensor::cat(&images, 0)
}

/// One simulated episode at a time; actions in (−1, 1) scaled to the task's bounds.
#[derive(Debug)]
pub struct SimEnvironment {
    env: Env,
    views: Vec<usize>,
    bounds: Vec<f64>,
    /// Environment steps taken (all episodes).
    pub steps: u64,
}

impl SimEnvironment {
    pub fn new(config: EnvConfig, views: Vec<usize>) -> Result<Self, EnvError> {
        let env = Env::new(config)?;
        let bounds = env.task().action_bounds();
        Ok(Self {
            env,
            views,
            bounds,
            steps: 0,
        })
    }

    pub fn env(&self) -> &Env {
        &self.env
    }
}

/// Agent units (−1, 1) to task units.
fn scale(action: &[f64], bounds: &[f64]) -> Vec<f64> {
    action
        .iter()
        .zip(bounds)
        .map(|(a, b)| a.clamp(-1.0, 1.0) * b)
        .collect()
}

impl Environment for SimEnvironment {
    fn frame_spec(&self) -> ObservationSpec {
        ObservationSpec::Pixels {
            channels: 3 * self.views.len() as i64,
            size: i64::from(self.env.config().cameras.size),
        }
    }

    fn action_dim(&self) -> i64 {
        self.bounds.len() as i64
    }

    fn reset(&mut self, seed: u64) -> Tensor {
        observation_frame(&self.env.reset(seed), &self.views)
    }

    fn step(&mut self, action: &[f64]) -> EnvStep {
        self.steps += 1;
        let step = self
            .env
            .step(&scale(action, &self.bounds))
            .expect("the agent's action has the task's dimension");
        EnvStep {
            obs: observation_frame(&step.obs, &self.views),
            reward: step.reward,
            done: step.done,
            success: step.success,
        }
    }
}

/// A SAC-AE agent (SQIL or RAQ), one frame stack per environment, batched over
/// environments: the mean action, or (`sampled`) actions drawn from the policy as in training.
/// It owns its agent (`eval`) or borrows one (`&Sac`: evaluation episodes during training).
#[derive(Debug)]
pub struct SacController<A = Sac> {
    pub agent: A,
    pub views: Vec<usize>,
    pub frame_stack: usize,
    pub label: String,
    /// Seed of the action noise: libtorch's generator is seeded with it plus the batch's
    /// number at each batch's first step, so a table is reproducible run to run.
    pub sampled: Option<u64>,
    batches: u64,
    stacks: Vec<FrameStack>,
}

impl<A: Borrow<Sac>> SacController<A> {
    pub fn new(agent: A, views: Vec<usize>, frame_stack: usize, label: String) -> Self {
        Self {
            agent,
            views,
            frame_stack,
            label,
            sampled: None,
            batches: 0,
            stacks: Vec::new(),
        }
    }
}

impl<A: Borrow<Sac>> Controller for SacController<A> {
    fn name(&self) -> String {
        self.label.clone()
    }

    fn act(&mut self, envs: &[Env], obs: &[Obs], step: usize) -> Vec<Vec<f64>> {
        let frames: Vec<Tensor> = obs
            .iter()
            .map(|o| observation_frame(o, &self.views))
            .collect();
        if step == 0 || self.stacks.len() != obs.len() {
            if let Some(seed) = self.sampled {
                tch::manual_seed(seed.wrapping_add(self.batches) as i64);
            }
            self.batches += 1;
            self.stacks = (0..obs.len())
                .map(|_| FrameStack::new(self.frame_stack))
                .collect();
            for (s, f) in self.stacks.iter_mut().zip(&frames) {
                let _ = s.reset(f);
            }
        } else {
            for (s, f) in self.stacks.iter_mut().zip(&frames) {
                let _ = s.push(f);
            }
        }
        let batch = Tensor::stack(
            &self
                .stacks
                .iter()
                .map(FrameStack::current)
                .collect::<Vec<_>>(),
            0,
        );
        let actions = self
            .agent
            .borrow()
            .act(&batch, self.sampled.is_none())
            .to_device(Device::Cpu)
            .to_kind(Kind::Double);
        let dim = actions.size()[1] as usize;
        let flat = Vec::<f64>::try_from(actions.flatten(0, -1)).expect("f64 actions");
        flat.chunks(dim)
            .zip(envs)
            .map(|(a, env)| scale(a, &env.task().action_bounds()))
            .collect()
    }
}
