//! RAQ, the baseline the paper compares SQIL with (Singh et al. 2019, "reward learning with
//! active queries"): a success classifier pre-trained on goal images and negatives gives the
//! reward log p(success | image); every `query_every` steps the agent "asks the user" about
//! the highest-scoring image it has seen since the last query, the answer joins the labelled
//! set, and the classifier retrains. In simulation the environment's success flag answers.

use rand::Rng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::nn::{self, Module};

use tch::{Device, Kind, TchError, Tensor};
use watchlearn_nn::Adam;

use crate::buffer::ReplayBuffer;
use crate::online::{INTERACTIONS, RewardScheme};
use crate::sac::{Batch, ObservationSpec};

/// The `[raq]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RaqConfig {
    pub query_every: u64,
    /// Classifier steps before training and after each query.
    pub pretrain_steps: usize,
    pub retrain_steps: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    pub filters: i64,
}

impl Default for RaqConfig {
    fn default() -> Self {
        Self {
            query_every: 500,
            pretrain_steps: 500,
            retrain_steps: 100,
            batch_size: 32,
            learning_rate: 1e-3,
            filters: 32,
        }
    }
}

/// A small conv net on one frame (uint8 C×S×S) giving the logit of success.
#[derive(Debug)]
pub struct SuccessClassifier {
    vs: nn::VarStore,
    net: nn::Sequential,
    optimizer: Adam,
}

impl SuccessClassifier {
    pub fn new(channels: i64, size: i64, config: &RaqConfig, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let p = vs.root();
        let f = config.filters;
        let conv = |name: &str, i: i64, o: i64| {
            nn::conv2d(
                &p / name,
                i,
                o,
                3,
                nn::ConvConfig {
                    stride: 2,
                    padding: 1,
                    ..Default::default()
                },
            )
        };
        let mut side = size;
        for _ in 0..3 {
            side = (side + 1) / 2;
        }
        let net = nn::seq()
            .add(conv("conv0", channels, f))
            .add_fn(Tensor::relu)
            .add(conv("conv1", f, f))
            .add_fn(Tensor::relu)
            .add(conv("conv2", f, f))
            .add_fn(Tensor::relu)
            .add_fn(|x| x.flatten(1, -1))
            .add(nn::linear(
                &p / "fc",
                f * side * side,
                1,
                Default::default(),
            ));
        let optimizer = Adam::new(&vs, config.learning_rate);
        Self { vs, net, optimizer }
    }

    fn logits(&self, frames: &Tensor) -> Tensor {
        let x = frames.to_device(self.vs.device()).to_kind(Kind::Float) / 255.0;
        self.net.forward(&x).squeeze_dim(1)
    }

    /// log p(success) per frame.
    pub fn log_probability(&self, frames: &Tensor) -> Tensor {
        tch::no_grad(|| self.logits(frames).log_sigmoid())
    }

    /// `steps` Adam steps of balanced binary cross-entropy: each batch half positives, half
    /// negatives (the positives are few).
    pub fn train(
        &mut self,
        positives: &[Tensor],
        negatives: &[Tensor],
        steps: usize,
        batch: usize,
        rng: &mut StdRng,
    ) -> f64 {
        if positives.is_empty() || negatives.is_empty() {
            return f64::NAN;
        }
        let mut last = f64::NAN;
        for _ in 0..steps {
            let half = batch.div_ceil(2);
            let mut frames = Vec::with_capacity(2 * half);
            for _ in 0..half {
                frames.push(positives[rng.random_range(0..positives.len())].shallow_clone());
            }
            for _ in 0..half {
                frames.push(negatives[rng.random_range(0..negatives.len())].shallow_clone());
            }
            let labels = Tensor::cat(
                &[
                    Tensor::ones([half as i64], (Kind::Float, self.vs.device())),
                    Tensor::zeros([half as i64], (Kind::Float, self.vs.device())),
                ],
                0,
            );
            let logits = self.logits(&Tensor::stack(&frames, 0));
            let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
                &labels,
                None,
                None,
                tch::Reduction::Mean,
            );
            self.optimizer.backward_step(&loss);
            last = loss.double_value(&[]);
        }
        last
    }

    /// Fraction of `frames` classified as `label` (probability above ½ for positives).
    pub fn accuracy(&self, frames: &[Tensor], label: bool) -> f64 {
        if frames.is_empty() {
            return f64::NAN;
        }
        let lp = self.log_probability(&Tensor::stack(frames, 0));
        let positive = lp.gt(0.5f64.ln());
        let hits = if label {
            positive
        } else {
            positive.logical_not()
        };
        hits.to_kind(Kind::Float)
            .mean(Kind::Float)
            .double_value(&[])
    }
}

/// One answered query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Query {
    pub step: u64,
    /// The classifier's probability of success for the queried image.
    pub probability: f64,
    /// What the "user" (the environment's success oracle) answered.
    pub success: bool,
}

/// RAQ's reward scheme for the online loop.
#[derive(Debug)]
pub struct Raq {
    pub config: RaqConfig,
    pub classifier: SuccessClassifier,
    pub positives: Vec<Tensor>,
    pub negatives: Vec<Tensor>,
    pub buffer: ReplayBuffer,
    pub queries: Vec<Query>,
    /// Channels of the last frame inside a stacked observation (what the classifier sees).
    frame_channels: i64,
    rng: StdRng,
    since_query: Vec<i64>,
}

impl Raq {
    /// `positives`/`negatives`: single frames (uint8 C×S×S) to pre-train the classifier on.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        config: RaqConfig,
        positives: Vec<Tensor>,
        negatives: Vec<Tensor>,
        frame_spec: ObservationSpec,
        stacked_spec: ObservationSpec,
        action_dim: i64,
        capacity: usize,
        mut rng: StdRng,
        device: Device,
    ) -> Self {
        let (channels, size) = match frame_spec {
            ObservationSpec::Pixels { channels, size } => (channels, size),
            ObservationSpec::State { dim } => (dim, 1),
        };
        let mut classifier = SuccessClassifier::new(channels, size, &config, device);
        classifier.train(
            &positives,
            &negatives,
            config.pretrain_steps,
            config.batch_size,
            &mut rng,
        );
        Self {
            buffer: ReplayBuffer::new(capacity, stacked_spec, action_dim),
            config,
            classifier,
            positives,
            negatives,
            queries: Vec::new(),
            frame_channels: channels,
            rng,
            since_query: Vec::new(),
        }
    }

    /// The newest frame of stacked observations N×C·k×S×S.
    fn last_frames(&self, stacked: &Tensor) -> Tensor {
        let c = stacked.size()[1];
        stacked.narrow(1, c - self.frame_channels, self.frame_channels)
    }

    /// Asks about the highest-scoring image since the last query and retrains.
    fn query(&mut self, step: u64) {
        if self.since_query.is_empty() {
            return;
        }
        let frames = self.last_frames(&self.buffer.next_observations(&self.since_query));
        let lp = self.classifier.log_probability(&frames);
        let best = lp.argmax(0, false).int64_value(&[]);
        let index = self.since_query[best as usize];
        let success = self.buffer.success(index as usize);
        let frame = frames.get(best).copy();
        if success {
            self.positives.push(frame);
        } else {
            self.negatives.push(frame);
        }
        self.queries.push(Query {
            step,
            probability: lp.double_value(&[best]).exp(),
            success,
        });
        self.since_query.clear();
        self.classifier.train(
            &self.positives,
            &self.negatives,
            self.config.retrain_steps,
            self.config.batch_size,
            &mut self.rng,
        );
    }
}

impl RewardScheme for Raq {
    fn push(&mut self, obs: &Tensor, action: &[f64], _r: f64, next: &Tensor, success: bool) {
        let index = self.buffer.next_index() as i64;
        // The reward is recomputed at sampling time, from the classifier of that moment.
        self.buffer.push(obs, action, 0.0, next, false, success);
        self.since_query.retain(|&i| i != index);
        self.since_query.push(index);
    }

    fn interactions(&self) -> usize {
        self.buffer.len()
    }

    fn sample(&mut self, n: usize, rng: &mut StdRng, device: Device) -> Batch {
        let mut batch = self.buffer.sample(n, rng, device);
        let frames = self.last_frames(&batch.next_obs);
        batch.reward = self
            .classifier
            .log_probability(&frames)
            .unsqueeze(1)
            .to_device(device);
        batch
    }

    fn queries(&self) -> &[Query] {
        &self.queries
    }

    fn after_step(&mut self, step: u64) {
        if step.is_multiple_of(self.config.query_every) {
            self.query(step);
        }
    }

    /// Interactions, the classifier (weights and Adam), the labelled frames and which stored
    /// transitions came since the last query; the query log is the CLI's (`queries.csv`).
    fn save(&self, dir: &Path) -> Result<(), TchError> {
        self.buffer.save(&dir.join(INTERACTIONS))?;
        self.classifier.vs.save(dir.join(CLASSIFIER))?;
        self.classifier
            .optimizer
            .save(&dir.join("classifier_adam.safetensors"))?;
        Tensor::write_safetensors(
            &[
                ("positives", Tensor::stack(&self.positives, 0)),
                ("negatives", Tensor::stack(&self.negatives, 0)),
                ("since_query", Tensor::from_slice(&self.since_query)),
            ],
            dir.join("labelled.safetensors"),
        )
    }

    fn load(&mut self, dir: &Path) -> Result<(), TchError> {
        self.buffer.load(&dir.join(INTERACTIONS))?;
        self.classifier.vs.load(dir.join(CLASSIFIER))?;
        self.classifier
            .optimizer
            .load(&dir.join("classifier_adam.safetensors"))?;
        let path = dir.join("labelled.safetensors");
        let stored: std::collections::HashMap<String, Tensor> =
            Tensor::read_safetensors(&path)?.into_iter().collect();
        let get = |key: &str| {
            stored
                .get(key)
                .ok_or_else(|| TchError::FileFormat(format!("{}: no {key}", path.display())))
        };
        let split = |t: &Tensor| (0..t.size()[0]).map(|i| t.get(i)).collect::<Vec<_>>();
        self.positives = split(get("positives")?);
        self.negatives = split(get("negatives")?);
        self.since_query = Vec::<i64>::try_from(get("since_query")?)?;
        Ok(())
    }
}

const CLASSIFIER: &str = "classifier.safetensors";

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A 1-channel 8² frame, bright (goal) or dark.
    fn frame(bright: bool) -> Tensor {
        Tensor::full(
            [1, 8, 8],
            if bright { 220 } else { 30 },
            (Kind::Uint8, Device::Cpu),
        )
    }

    #[test]
    fn queries_on_schedule_about_the_best_image_and_learns_the_answer() {
        tch::manual_seed(5);
        let spec = ObservationSpec::Pixels {
            channels: 1,
            size: 8,
        };
        let stacked = ObservationSpec::Pixels {
            channels: 2,
            size: 8,
        };
        let config = RaqConfig {
            query_every: 50,
            pretrain_steps: 50,
            retrain_steps: 20,
            batch_size: 8,
            filters: 8,
            ..Default::default()
        };
        let mut raq = Raq::new(
            config,
            vec![frame(true)],
            vec![frame(false)],
            spec,
            stacked,
            2,
            1000,
            StdRng::seed_from_u64(1),
            Device::Cpu,
        );
        let dark = frame(false);
        for step in 1..=120u64 {
            // One bright image (a true success) at step 30, and a bright-ish non-success at
            // step 80: the classifier prefers bright, the oracle says which one succeeded.
            let newest = match step {
                30 => frame(true),
                80 => Tensor::full([1, 8, 8], 200, (Kind::Uint8, Device::Cpu)),
                _ => dark.copy(),
            };
            let next = Tensor::cat(&[&dark, &newest], 0);
            raq.push(&next, &[0.0, 0.0], 0.0, &next, step == 30);
            raq.after_step(step);
        }
        let steps: Vec<u64> = raq.queries.iter().map(|q| q.step).collect();
        assert_eq!(steps, vec![50, 100], "queries every 50 steps");
        assert!(raq.queries[0].success, "first query: the bright success");
        assert!(!raq.queries[1].success, "second query: the bright failure");
        assert_eq!((raq.positives.len(), raq.negatives.len()), (2, 2));
        // Rewards are the classifier's log-probabilities of the newest frame.
        let mut rng = StdRng::seed_from_u64(2);
        let batch = raq.sample(16, &mut rng, Device::Cpu);
        assert_eq!(batch.reward.size(), vec![16, 1]);
        assert!(batch.reward.max().double_value(&[]) <= 0.0);
        assert!(raq.classifier.accuracy(&[frame(true)], true) == 1.0);
        assert!(raq.classifier.accuracy(&[frame(false)], false) == 1.0);
    }
}
