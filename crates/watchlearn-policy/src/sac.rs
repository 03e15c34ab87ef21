//! Soft actor-critic (Haarnoja et al. 2018) with an image autoencoder (SAC-AE, Yarats et al.
//! 2019), as the paper's SQIL and RAQ learners use it.
//!
//! SAC: twin critics with Polyak-averaged targets, a tanh-squashed Gaussian actor, and an
//! automatically tuned entropy temperature α with target entropy −|A|.
//!
//! SAC-AE: a conv encoder (4 × 3×3 convs of 32 filters, the first with stride 2, then FC → 50,
//! LayerNorm, tanh) feeds both networks. Actor and critic share the conv layers, but the
//! actor's gradient stops at them (`detach` before the actor's own FC/LayerNorm): only the
//! critic's TD loss and the decoder's reconstruction loss train the convs, which is what made
//! pixel SAC stable in SAC-AE. The decoder mirrors the encoder (FC, 3 deconvs, a stride-2
//! deconv to the input channels) with an L2 penalty on the latent and a tiny weight decay.
//!
//! With state observations (`ObservationSpec::State`) the features are the state itself and
//! there is no encoder or decoder — plain SAC, which the tests hold to a reach task.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};
use watchlearn_nn::Adam;

/// The `[sac]` config (defaults: SAC-AE's, except the hidden width and batch size, which are
/// smaller for CPU runs: SAC-AE used 1024 and 128).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Width of the actor's and critics' two hidden layers.
    pub hidden: i64,
    pub batch_size: i64,
    pub discount: f64,
    pub init_temperature: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub alpha_lr: f64,
    /// Adam β1 of the temperature's optimizer (SAC-AE: 0.5).
    pub alpha_beta1: f64,
    /// Polyak rate of the target critics.
    pub critic_tau: f64,
    /// Polyak rate of the target encoder.
    pub encoder_tau: f64,
    pub actor_update_every: u64,
    pub target_update_every: u64,
    pub actor_log_std_range: [f64; 2],
    /// Random-shift augmentation of pixel observations in every update (DrQ, Kostrikov et al.
    /// 2020): each image of `obs` and `next_obs` is padded by this many pixels (edge
    /// replication) and cropped back at a random offset. 0 = off (SAC-AE as published).
    pub augment_shift_px: i64,
    /// Colour-jitter strength of pixel observations in every update (brightness, contrast,
    /// saturation factors in 1 ± this, one draw per sample for all its stacked frames and
    /// views): as BC's `colour_jitter`, against the translator's colour and contrast errors
    /// when the demonstrations are CycleGAN translations. 0 = off (SAC-AE as published).
    pub augment_colour_jitter: f64,
    /// Weight of a behaviour-cloning term in the actor's loss: the squared error between the
    /// policy's action and the demonstrated action on a batch's demonstration rows, times the
    /// batch's mean |Q| (TD3+BC, Fujimoto & Gu 2021: 1/λ, 0.4 for their λ = 2.5; DDPGfD and
    /// Nair et al. 2018 use such a term with demonstrations). 0 = off: SQIL as published.
    pub bc_weight: f64,
    pub encoder: EncoderConfig,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: 256,
            batch_size: 64,
            discount: 0.99,
            init_temperature: 0.1,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            alpha_lr: 1e-4,
            alpha_beta1: 0.5,
            critic_tau: 0.01,
            encoder_tau: 0.05,
            actor_update_every: 2,
            target_update_every: 2,
            actor_log_std_range: [-10.0, 2.0],
            augment_shift_px: 0,
            augment_colour_jitter: 0.0,
            bc_weight: 0.0,
            encoder: EncoderConfig::default(),
        }
    }
}

/// SAC-AE's pixel encoder and decoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    pub layers: i64,
    pub filters: i64,
    pub feature_dim: i64,
    pub lr: f64,
    pub decoder_lr: f64,
    /// Weight of the L2 penalty on the latent code in the reconstruction loss.
    pub latent_lambda: f64,
    pub decoder_weight_decay: f64,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self {
            layers: 4,
            filters: 32,
            feature_dim: 50,
            lr: 1e-3,
            decoder_lr: 1e-3,
            latent_lambda: 1e-6,
            decoder_weight_decay: 1e-7,
        }
    }
}

/// What the agent observes: a state vector, or stacked images (uint8, C×S×S).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ObservationSpec {
    State { dim: i64 },
    Pixels { channels: i64, size: i64 },
}

impl ObservationSpec {
    /// Shape of one observation.
    pub fn shape(&self) -> Vec<i64> {
        match *self {
            Self::State { dim } => vec![dim],
            Self::Pixels { channels, size } => vec![channels, size, size],
        }
    }

    /// Storage kind: pixels stay uint8 (4× less replay memory).
    pub fn kind(&self) -> Kind {
        match self {
            Self::State { .. } => Kind::Float,
            Self::Pixels { .. } => Kind::Uint8,
        }
    }
}

/// One batch of transitions (observations in storage kind).
#[derive(Debug)]
pub struct Batch {
    pub obs: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub next_obs: Tensor,
    /// 1 − done, so that the TD target bootstraps only from non-terminal states.
    pub not_done: Tensor,
    /// 1 for a demonstration's transition, else 0 (N×1): the rows `bc_weight` clones.
    pub demonstration: Tensor,
}

/// Losses and temperature of one update, for logs and curves.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: Option<f64>,
    pub alpha: f64,
    pub reconstruction_loss: Option<f64>,
}

fn mlp(path: &nn::Path, input: i64, hidden: i64, output: i64) -> nn::Sequential {
    nn::seq()
        .add(nn::linear(path / "l1", input, hidden, Default::default()))
        .add_fn(Tensor::relu)
        .add(nn::linear(path / "l2", hidden, hidden, Default::default()))
        .add_fn(Tensor::relu)
        .add(nn::linear(path / "l3", hidden, output, Default::default()))
}

/// Spatial side after the conv stack: the stride-2 conv, then −2 per further 3×3 conv.
fn conv_output_side(size: i64, layers: i64) -> i64 {
    (size - 3) / 2 + 1 - 2 * (layers - 1)
}

#[derive(Debug)]
struct ConvStack {
    convs: Vec<nn::Conv2D>,
}

impl ConvStack {
    fn new(path: &nn::Path, channels: i64, c: &EncoderConfig) -> Self {
        let convs = (0..c.layers)
            .map(|i| {
                let input = if i == 0 { channels } else { c.filters };
                let stride = if i == 0 { 2 } else { 1 };
                nn::conv2d(
                    path / format!("conv{i}"),
                    input,
                    c.filters,
                    3,
                    nn::ConvConfig {
                        stride,
                        ..Default::default()
                    },
                )
            })
            .collect();
        Self { convs }
    }

    /// Flattened conv features of uint8 images.
    fn forward(&self, obs: &Tensor) -> Tensor {
        let mut x = obs.to_kind(Kind::Float) / 255.0;
        for conv in &self.convs {
            x = x.apply(conv).relu();
        }
        x.flatten(1, -1)
    }
}

/// FC → LayerNorm → tanh: the encoder's head, one for the critic and one for the actor.
#[derive(Debug)]
struct Projection {
    fc: nn::Linear,
    norm: nn::LayerNorm,
}

impl Projection {
    fn new(path: &nn::Path, input: i64, feature_dim: i64) -> Self {
        Self {
            fc: nn::linear(path / "fc", input, feature_dim, Default::default()),
            norm: nn::layer_norm(path / "ln", vec![feature_dim], Default::default()),
        }
    }

    fn forward(&self, conv: &Tensor) -> Tensor {
        conv.apply(&self.fc).apply(&self.norm).tanh()
    }
}

#[derive(Debug)]
struct Decoder {
    fc: nn::Linear,
    deconvs: Vec<nn::ConvTranspose2D>,
    filters: i64,
    side: i64,
}

impl Decoder {
    fn new(path: &nn::Path, channels: i64, size: i64, c: &EncoderConfig) -> Self {
        let side = conv_output_side(size, c.layers);
        let grown = side + 2 * (c.layers - 1);
        let mut deconvs: Vec<nn::ConvTranspose2D> = (0..c.layers - 1)
            .map(|i| {
                nn::conv_transpose2d(
                    path / format!("deconv{i}"),
                    c.filters,
                    c.filters,
                    3,
                    Default::default(),
                )
            })
            .collect();
        // Odd input sides lose a row to the stride-2 conv; output padding puts it back.
        let output_padding = size - (2 * (grown - 1) + 3);
        deconvs.push(nn::conv_transpose2d(
            path / format!("deconv{}", c.layers - 1),
            c.filters,
            channels,
            3,
            nn::ConvTransposeConfig {
                stride: 2,
                output_padding,
                ..Default::default()
            },
        ));
        Self {
            fc: nn::linear(
                path / "fc",
                c.feature_dim,
                c.filters * side * side,
                Default::default(),
            ),
            deconvs,
            filters: c.filters,
            side,
        }
    }

    fn forward(&self, h: &Tensor) -> Tensor {
        let mut x = h
            .apply(&self.fc)
            .relu()
            .view([-1, self.filters, self.side, self.side]);
        let last = self.deconvs.len() - 1;
        for (i, d) in self.deconvs.iter().enumerate() {
            x = x.apply(d);
            if i < last {
                x = x.relu();
            }
        }
        x
    }
}

/// The networks that have target copies (critic side): built twice with the same names.
#[derive(Debug)]
struct CriticSide {
    conv: Option<ConvStack>,
    projection: Option<Projection>,
    q1: nn::Sequential,
    q2: nn::Sequential,
}

impl CriticSide {
    fn new(root: &nn::Path, spec: ObservationSpec, action_dim: i64, c: &SacConfig) -> Self {
        let (conv, projection, features) = match spec {
            ObservationSpec::State { dim } => (None, None, dim),
            ObservationSpec::Pixels { channels, size } => {
                let side = conv_output_side(size, c.encoder.layers);
                let e = root / "encoder";
                (
                    Some(ConvStack::new(&e, channels, &c.encoder)),
                    Some(Projection::new(
                        &e,
                        c.encoder.filters * side * side,
                        c.encoder.feature_dim,
                    )),
                    c.encoder.feature_dim,
                )
            }
        };
        let critic = root / "critic";
        Self {
            conv,
            projection,
            q1: mlp(&(&critic / "q1"), features + action_dim, c.hidden, 1),
            q2: mlp(&(&critic / "q2"), features + action_dim, c.hidden, 1),
        }
    }

    fn conv_features(&self, obs: &Tensor) -> Tensor {
        match &self.conv {
            Some(conv) => conv.forward(obs),
            None => obs.to_kind(Kind::Float),
        }
    }

    fn features(&self, obs: &Tensor) -> Tensor {
        let conv = self.conv_features(obs);
        match &self.projection {
            Some(p) => p.forward(&conv),
            None => conv,
        }
    }

    fn q(&self, features: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        let x = Tensor::cat(&[features, action], 1);
        (x.apply(&self.q1), x.apply(&self.q2))
    }
}

/// The agent: online networks, target networks, temperature and optimizers.
#[derive(Debug)]
pub struct Sac {
    pub config: SacConfig,
    pub spec: ObservationSpec,
    pub action_dim: i64,
    vs: nn::VarStore,
    target_vs: nn::VarStore,
    critic: CriticSide,
    target: CriticSide,
    actor_projection: Option<Projection>,
    actor: nn::Sequential,
    decoder: Option<Decoder>,
    log_alpha: Tensor,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    encoder_opt: Option<Adam>,
    decoder_opt: Option<Adam>,
    updates: u64,
}

const ONLINE: &str = "agent.safetensors";
const TARGET: &str = "target.safetensors";
const OPTIMIZERS: [&str; 5] = ["actor", "critic", "alpha", "encoder", "decoder"];

impl Sac {
    pub fn new(config: SacConfig, spec: ObservationSpec, action_dim: i64, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let mut target_vs = nn::VarStore::new(device);
        let root = vs.root();
        let critic = CriticSide::new(&root, spec, action_dim, &config);
        let target = CriticSide::new(&target_vs.root(), spec, action_dim, &config);
        target_vs
            .copy(&vs)
            .expect("target networks mirror the critic's");
        target_vs.freeze();
        let actor_root = &root / "actor";
        let (actor_projection, decoder, features) = match spec {
            ObservationSpec::State { dim } => (None, None, dim),
            ObservationSpec::Pixels { channels, size } => {
                let side = conv_output_side(size, config.encoder.layers);
                (
                    Some(Projection::new(
                        &(&actor_root / "encoder"),
                        config.encoder.filters * side * side,
                        config.encoder.feature_dim,
                    )),
                    Some(Decoder::new(
                        &(&root / "decoder"),
                        channels,
                        size,
                        &config.encoder,
                    )),
                    config.encoder.feature_dim,
                )
            }
        };
        let actor = mlp(&actor_root, features, config.hidden, 2 * action_dim);
        let log_alpha = root.var(
            "log_alpha",
            &[1],
            nn::Init::Const(config.init_temperature.ln()),
        );
        let adam = |prefixes: &[&str], lr: f64, beta1: f64| {
            Adam::over_prefixes(&vs, prefixes, lr, beta1, 0.999)
        };
        let actor_opt = adam(&["actor."], config.actor_lr, 0.9);
        let critic_opt = adam(&["encoder.", "critic."], config.critic_lr, 0.9);
        let alpha_opt = adam(&["log_alpha"], config.alpha_lr, config.alpha_beta1);
        let (encoder_opt, decoder_opt) = match spec {
            ObservationSpec::State { .. } => (None, None),
            ObservationSpec::Pixels { .. } => {
                let mut d = adam(&["decoder."], config.encoder.decoder_lr, 0.9);
                d.weight_decay = config.encoder.decoder_weight_decay;
                (Some(adam(&["encoder."], config.encoder.lr, 0.9)), Some(d))
            }
        };
        Self {
            config,
            spec,
            action_dim,
            vs,
            target_vs,
            critic,
            target,
            actor_projection,
            actor,
            decoder,
            log_alpha,
            actor_opt,
            critic_opt,
            alpha_opt,
            encoder_opt,
            decoder_opt,
            updates: 0,
        }
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Sets one learning rate for actor, critic, encoder and decoder (the temperature's
    /// stays); `None` restores the configured ones.
    pub fn override_learning_rates(&mut self, rate: Option<f64>) {
        let c = &self.config;
        self.actor_opt.learning_rate = rate.unwrap_or(c.actor_lr);
        self.critic_opt.learning_rate = rate.unwrap_or(c.critic_lr);
        if let Some(opt) = self.encoder_opt.as_mut() {
            opt.learning_rate = rate.unwrap_or(c.encoder.lr);
        }
        if let Some(opt) = self.decoder_opt.as_mut() {
            opt.learning_rate = rate.unwrap_or(c.encoder.decoder_lr);
        }
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }

    /// The actor's features: shared conv output, cut from the graph, then its own head.
    fn actor_features(&self, obs: &Tensor) -> Tensor {
        let conv = self.critic.conv_features(obs).detach();
        match &self.actor_projection {
            Some(p) => p.forward(&conv),
            None => conv,
        }
    }

    /// (tanh mean, tanh sample, log-probability of the sample) for features.
    fn policy(&self, features: &Tensor) -> (Tensor, Tensor, Tensor) {
        let out = features.apply(&self.actor);
        let parts = out.chunk(2, 1);
        let (mu, log_std) = (&parts[0], &parts[1]);
        let [lo, hi] = self.config.actor_log_std_range;
        let log_std = (log_std.tanh() + 1.0) * (0.5 * (hi - lo)) + lo;
        let noise = mu.randn_like();
        let pi = mu + &noise * log_std.exp();
        let log_prob = (noise.square() * -0.5 - &log_std).sum_dim_intlist(-1, true, Kind::Float)
            - 0.5 * (2.0 * std::f64::consts::PI).ln() * self.action_dim as f64;
        let (mu, pi) = (mu.tanh(), pi.tanh());
        let log_prob = log_prob
            - (-pi.square() + (1.0 + 1e-6))
                .relu()
                .log()
                .sum_dim_intlist(-1, true, Kind::Float);
        (mu, pi, log_prob)
    }

    /// Actions in (−1, 1) for observations N×… (storage kind): the mean if `deterministic`,
    /// else a sample.
    pub fn act(&self, obs: &Tensor, deterministic: bool) -> Tensor {
        tch::no_grad(|| {
            let (mu, pi, _) = self.policy(&self.actor_features(&obs.to_device(self.device())));
            if deterministic { mu } else { pi }
        })
    }

    /// One SAC-AE update from `batch`: the critic every call; actor and temperature every
    /// `actor_update_every`, targets every `target_update_every`, the autoencoder every call.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let shifted;
        let pad = self.config.augment_shift_px;
        let jitter = self.config.augment_colour_jitter;
        let batch = if self.decoder.is_some() && (pad > 0 || jitter > 0.0) {
            let shift = |x: &Tensor| {
                let shifted = crate::augment::random_shift(&x.to_kind(Kind::Float), pad);
                crate::augment::colour_jitter_stacked(&shifted, jitter, 255.0)
            };
            shifted = Batch {
                obs: shift(&batch.obs),
                action: batch.action.shallow_clone(),
                reward: batch.reward.shallow_clone(),
                next_obs: shift(&batch.next_obs),
                not_done: batch.not_done.shallow_clone(),
                demonstration: batch.demonstration.shallow_clone(),
            };
            &shifted
        } else {
            batch
        };
        self.updates += 1;
        let critic_loss = self.update_critic(batch);
        let actor_loss = self
            .updates
            .is_multiple_of(self.config.actor_update_every)
            .then(|| self.update_actor_and_alpha(batch));
        if self.updates.is_multiple_of(self.config.target_update_every) {
            self.update_targets();
        }
        let reconstruction_loss = self
            .decoder
            .is_some()
            .then(|| self.update_decoder(&batch.obs));
        UpdateStats {
            critic_loss,
            actor_loss,
            alpha: self.alpha(),
            reconstruction_loss,
        }
    }

    fn update_critic(&mut self, b: &Batch) -> f64 {
        let target_q = tch::no_grad(|| {
            let (_, next_action, next_log_prob) = self.policy(&self.actor_features(&b.next_obs));
            let (t1, t2) = self
                .target
                .q(&self.target.features(&b.next_obs), &next_action);
            let soft = t1.minimum(&t2) - self.log_alpha.exp() * next_log_prob;
            &b.reward + &b.not_done * self.config.discount * soft
        });
        let (q1, q2) = self.critic.q(&self.critic.features(&b.obs), &b.action);
        let loss = q1.mse_loss(&target_q, tch::Reduction::Mean)
            + q2.mse_loss(&target_q, tch::Reduction::Mean);
        self.critic_opt.backward_step(&loss);
        loss.double_value(&[])
    }

    /// The actor's loss only moves the actor (its head and MLP) and then the temperature;
    /// the critic sees the actor's actions through detached features. With `bc_weight` > 0
    /// the loss also pulls the mean action towards the batch's demonstrated actions.
    pub fn update_actor_and_alpha(&mut self, batch: &Batch) -> f64 {
        let obs = &batch.obs;
        // One conv pass serves both heads: neither may send gradient into the convs.
        let conv = tch::no_grad(|| self.critic.conv_features(obs));
        let actor_features = match &self.actor_projection {
            Some(p) => p.forward(&conv),
            None => conv.shallow_clone(),
        };
        let (_, action, log_prob) = self.policy(&actor_features);
        let features = tch::no_grad(|| match &self.critic.projection {
            Some(p) => p.forward(&conv),
            None => conv.shallow_clone(),
        });
        let (q1, q2) = self.critic.q(&features, &action);
        let q = q1.minimum(&q2);
        let alpha = self.log_alpha.exp().detach();
        let mut loss = (&alpha * &log_prob - &q).mean(Kind::Float);
        if self.config.bc_weight > 0.0 {
            // TD3+BC's normalisation (Fujimoto & Gu 2021): the squared error is scaled by the
            // batch's mean |Q|, so the weight means the same whatever the return scale (SQIL's
            // Q grows towards 1 / (1 − γ) on demonstrations). The sampled action, not the mean:
            // its error is (mean − a)² + spread², so where there are demonstrations the term
            // also holds the spread down against the entropy bonus — before interactions,
            // when the critic is flat, the bonus alone would widen the policy to uniform.
            let squared = (&action - &batch.action)
                .square()
                .mean_dim(-1, true, Kind::Float);
            // Kept on the device (no host read per update); a batch without demonstrations
            // adds zero.
            let demo_rows = batch.demonstration.sum(Kind::Float).clamp_min(1.0);
            let bc = (squared * &batch.demonstration).sum(Kind::Float) / demo_rows;
            let scale = q.abs().mean(Kind::Float).detach().clamp_min(1.0);
            loss += bc * scale * self.config.bc_weight;
        }
        self.actor_opt.backward_step(&loss);
        let target_entropy = -(self.action_dim as f64);
        let alpha_loss =
            (self.log_alpha.exp() * (-log_prob.detach() - target_entropy)).mean(Kind::Float);
        self.alpha_opt.backward_step(&alpha_loss);
        loss.double_value(&[])
    }

    fn update_decoder(&mut self, obs: &Tensor) -> f64 {
        let decoder = self.decoder.as_ref().expect("pixel agent");
        let h = self.critic.features(obs);
        let target = obs.to_kind(Kind::Float) / 255.0 - 0.5;
        let reconstruction = decoder.forward(&h);
        let rec_loss = reconstruction.mse_loss(&target, tch::Reduction::Mean);
        let latent = (h.square().sum_dim_intlist(1, false, Kind::Float) * 0.5).mean(Kind::Float);
        let loss = &rec_loss + latent * self.config.encoder.latent_lambda;
        let (enc, dec) = (
            self.encoder_opt.as_mut().expect("pixel agent"),
            self.decoder_opt.as_mut().expect("pixel agent"),
        );
        enc.zero_grad();
        dec.zero_grad();
        loss.backward();
        enc.step();
        dec.step();
        rec_loss.double_value(&[])
    }

    fn update_targets(&mut self) {
        let online = self.vs.variables();
        let (critic_tau, encoder_tau) = (self.config.critic_tau, self.config.encoder_tau);
        tch::no_grad(|| {
            for (name, mut target) in self.target_vs.variables() {
                let tau = if name.starts_with("encoder.") {
                    encoder_tau
                } else {
                    critic_tau
                };
                let _ = target.lerp_(&online[&name], tau);
            }
        });
    }

    /// Conv weights of the shared encoder (for the gradient-isolation test and inspection).
    pub fn encoder_conv_weights(&self) -> Vec<Tensor> {
        let mut named: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .filter(|(n, _)| n.starts_with("encoder.conv"))
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named.into_iter().map(|(_, t)| t.copy()).collect()
    }

    /// All online variables by name (copies).
    pub fn variables(&self) -> Vec<(String, Tensor)> {
        let mut named: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .map(|(n, t)| (n, t.copy()))
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    }

    fn optimizers(&self) -> [Option<&Adam>; 5] {
        [
            Some(&self.actor_opt),
            Some(&self.critic_opt),
            Some(&self.alpha_opt),
            self.encoder_opt.as_ref(),
            self.decoder_opt.as_ref(),
        ]
    }

    /// Writes the online and target weights and every optimizer's state into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), tch::TchError> {
        self.vs.save(dir.join(ONLINE))?;
        self.target_vs.save(dir.join(TARGET))?;
        for (opt, name) in self.optimizers().into_iter().zip(OPTIMIZERS) {
            if let Some(opt) = opt {
                opt.save(&dir.join(format!("adam_{name}.safetensors")))?;
            }
        }
        let updates = Tensor::from_slice(&[self.updates as i64]);
        Tensor::write_safetensors(&[("updates", updates)], dir.join("updates.safetensors"))
    }

    /// Online weights only (enough to act).
    pub fn load_weights(&mut self, dir: &Path) -> Result<(), tch::TchError> {
        self.vs.load(dir.join(ONLINE))
    }

    /// Restores what [`Sac::save`] wrote, to continue training.
    pub fn load(&mut self, dir: &Path) -> Result<(), tch::TchError> {
        self.vs.load(dir.join(ONLINE))?;
        self.target_vs.load(dir.join(TARGET))?;
        let mut opts = [
            Some(&mut self.actor_opt),
            Some(&mut self.critic_opt),
            Some(&mut self.alpha_opt),
            self.encoder_opt.as_mut(),
            self.decoder_opt.as_mut(),
        ];
        for (opt, name) in opts.iter_mut().zip(OPTIMIZERS) {
            if let Some(opt) = opt {
                opt.load(&dir.join(format!("adam_{name}.safetensors")))?;
            }
        }
        let stored = Tensor::read_safetensors(dir.join("updates.safetensors"))?;
        self.updates = stored
            .first()
            .map_or(0, |(_, t)| t.int64_value(&[0]).max(0) as u64);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel_batch(n: i64, channels: i64, size: i64) -> Batch {
        let obs = Tensor::randint(256, [n, channels, size, size], (Kind::Uint8, Device::Cpu));
        let next_obs = Tensor::randint(256, [n, channels, size, size], (Kind::Uint8, Device::Cpu));
        Batch {
            obs,
            action: Tensor::rand([n, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0,
            reward: Tensor::rand([n, 1], (Kind::Float, Device::Cpu)),
            next_obs,
            not_done: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            // The first half are demonstrations (what SQIL's replay gives).
            demonstration: Tensor::cat(
                &[
                    Tensor::ones([n / 2, 1], (Kind::Float, Device::Cpu)),
                    Tensor::zeros([n - n / 2, 1], (Kind::Float, Device::Cpu)),
                ],
                0,
            ),
        }
    }

    fn small() -> SacConfig {
        SacConfig {
            hidden: 32,
            ..Default::default()
        }
    }

    #[test]
    fn the_actor_loss_leaves_the_shared_conv_weights_unchanged() {
        let spec = ObservationSpec::Pixels {
            channels: 9,
            size: 32,
        };
        // With the behaviour-cloning term on, which must not reach the convs either.
        let config = SacConfig {
            bc_weight: 1.0,
            ..small()
        };
        let mut agent = Sac::new(config, spec, 3, Device::Cpu);
        let batch = pixel_batch(8, 9, 32);
        let convs = agent.encoder_conv_weights();
        let before: Vec<(String, Tensor)> = agent.variables();
        agent.update_actor_and_alpha(&batch);
        let after = agent.variables();
        for (a, b) in convs.iter().zip(agent.encoder_conv_weights()) {
            assert!(a.equal(&b), "a conv weight moved under the actor's loss");
        }
        let changed = |prefix: &str| {
            before
                .iter()
                .zip(&after)
                .filter(|((n, _), _)| n.starts_with(prefix))
                .any(|((_, x), (_, y))| !x.equal(y))
        };
        assert!(changed("actor."), "the actor did not learn");
        assert!(changed("log_alpha"), "the temperature did not move");
        assert!(!changed("critic."), "the actor's loss moved a critic");
        assert!(
            !changed("encoder."),
            "the actor's loss moved the critic's encoder"
        );
        // The critic's and decoder's losses do train the convs.
        agent.update(&batch);
        let moved = convs
            .iter()
            .zip(agent.encoder_conv_weights())
            .any(|(a, b)| !a.equal(&b));
        assert!(moved, "critic and decoder updates left the convs alone");
    }

    #[test]
    fn the_behaviour_cloning_term_pulls_the_mean_action_to_the_demonstrated_one() {
        tch::manual_seed(5);
        let spec = ObservationSpec::State { dim: 4 };
        let n = 32;
        let demonstrated = Tensor::from_slice(&[0.5f32, -0.3]).expand([n, 2], false);
        let batch = Batch {
            obs: Tensor::randn([n, 4], (Kind::Float, Device::Cpu)),
            action: demonstrated.copy(),
            reward: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            next_obs: Tensor::randn([n, 4], (Kind::Float, Device::Cpu)),
            not_done: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            demonstration: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
        };
        let error = |agent: &Sac| {
            (agent.act(&batch.obs, true) - &demonstrated)
                .square()
                .mean(Kind::Float)
                .double_value(&[])
        };
        let mut errors = Vec::new();
        for bc_weight in [0.0, 1.0, 10.0] {
            tch::manual_seed(6);
            let config = SacConfig {
                bc_weight,
                ..small()
            };
            let mut agent = Sac::new(config, spec, 2, Device::Cpu);
            for _ in 0..300 {
                agent.update_actor_and_alpha(&batch);
            }
            errors.push(error(&agent));
        }
        // Without the term the actor follows an untrained critic; with it, the demonstrations,
        // the closer the heavier the term weighs against the critic and the entropy bonus.
        eprintln!("mean action errors for weights 0, 1, 10: {errors:?}");
        assert!(errors[2] < 0.01, "errors {errors:?}");
        assert!(
            errors[0] > 10.0 * errors[2] && errors[1] < errors[0],
            "errors {errors:?}"
        );
    }

    #[test]
    fn decoder_reconstructs_the_input_shape_for_even_and_odd_sides() {
        for size in [32, 33, 64] {
            let c = EncoderConfig::default();
            let vs = nn::VarStore::new(Device::Cpu);
            let d = Decoder::new(&vs.root(), 6, size, &c);
            let out = d.forward(&Tensor::zeros(
                [2, c.feature_dim],
                (Kind::Float, Device::Cpu),
            ));
            assert_eq!(out.size(), vec![2, 6, size, size], "side {size}");
        }
    }

    #[test]
    fn squashed_actions_stay_in_range_and_the_log_probability_is_finite() {
        let mut agent = Sac::new(small(), ObservationSpec::State { dim: 4 }, 2, Device::Cpu);
        let obs = Tensor::randn([64, 4], (Kind::Float, Device::Cpu)) * 100.0;
        let a = agent.act(&obs, false);
        assert_eq!(a.size(), vec![64, 2]);
        assert!(a.abs().max().double_value(&[]) <= 1.0);
        let (_, _, lp) = agent.policy(&agent.actor_features(&obs));
        assert!(lp.isfinite().all().int64_value(&[]) == 1);
        // Target networks start equal to the online critic and move only by Polyak steps.
        let n = 16;
        let batch = Batch {
            obs: Tensor::randn([n, 4], (Kind::Float, Device::Cpu)),
            action: Tensor::zeros([n, 2], (Kind::Float, Device::Cpu)),
            reward: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            next_obs: Tensor::randn([n, 4], (Kind::Float, Device::Cpu)),
            not_done: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            demonstration: Tensor::zeros([n, 1], (Kind::Float, Device::Cpu)),
        };
        let online_before = agent.vs.variables()["critic.q1.l1.weight"].copy();
        let target_before = agent.target_vs.variables()["critic.q1.l1.weight"].copy();
        assert!(online_before.equal(&target_before));
        agent.update(&batch);
        agent.update(&batch);
        let online = agent.vs.variables()["critic.q1.l1.weight"].copy();
        let target = agent.target_vs.variables()["critic.q1.l1.weight"].copy();
        let expected = &target_before + (&online - &target_before) * agent.config.critic_tau;
        assert!(
            (target - expected).abs().max().double_value(&[]) < 1e-6,
            "the target is not a Polyak step towards the online critic"
        );
    }

    #[test]
    fn save_and_load_continue_identically() {
        let spec = ObservationSpec::Pixels {
            channels: 3,
            size: 16,
        };
        let mut a = Sac::new(small(), spec, 3, Device::Cpu);
        let batch = pixel_batch(4, 3, 16);
        a.update(&batch);
        let dir = tempfile::tempdir().unwrap();
        a.save(dir.path()).unwrap();
        let mut b = Sac::new(small(), spec, 3, Device::Cpu);
        b.load(dir.path()).unwrap();
        assert_eq!(b.updates(), 1);
        for ((n, x), (_, y)) in a.variables().iter().zip(b.variables()) {
            assert!(x.equal(&y), "{n}");
        }
        let other = Sac::new(small(), ObservationSpec::State { dim: 4 }, 3, Device::Cpu);
        let mut other = other;
        assert!(other.load(dir.path()).is_err());
    }
}
