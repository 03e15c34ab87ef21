//! CycleGAN training (Zhu et al. 2017) with the reference implementation's defaults: LSGAN
//! losses, cycle loss λ = 10 in both directions, identity loss 0.5·λ, image pools of 50,
//! Adam (2e-4, β1 = 0.5), a constant learning rate for `epochs` then a linear decay to zero over
//! `decay_epochs`. Domain A is the human hand, B the robot: `G_A: A → B` is the generator the
//! pipeline applies.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Tensor};
use watchlearn_nn::Adam;

use crate::model::{Discriminator, Generator, NetworkConfig};
use crate::pool::ImagePool;

/// The `[translate.train]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CycleGanConfig {
    pub network: NetworkConfig,
    /// Epochs at the initial learning rate (the reference's n_epochs).
    pub epochs: usize,
    /// Epochs of linear decay after them (n_epochs_decay).
    pub decay_epochs: usize,
    pub batch_size: i64,
    pub learning_rate: f64,
    pub beta1: f64,
    /// Cycle-consistency weight λ (both directions).
    pub cycle_weight: f64,
    /// Identity loss weight, as a fraction of λ.
    pub identity_weight: f64,
    pub pool_size: usize,
    /// Write a generator checkpoint every this many epochs (for `translate select`).
    pub checkpoint_every: usize,
    /// Random horizontal flips of the training images.
    pub flip: bool,
}

impl Default for CycleGanConfig {
    fn default() -> Self {
        Self {
            network: NetworkConfig::default(),
            epochs: 100,
            decay_epochs: 100,
            batch_size: 1,
            learning_rate: 2e-4,
            beta1: 0.5,
            cycle_weight: 10.0,
            identity_weight: 0.5,
            pool_size: 50,
            checkpoint_every: 10,
            flip: true,
        }
    }
}

impl CycleGanConfig {
    pub fn total_epochs(&self) -> usize {
        self.epochs + self.decay_epochs
    }

    /// The learning rate during epoch `epoch` (0-based): the reference's `lambda_rule`.
    pub fn learning_rate_at(&self, epoch: usize) -> f64 {
        let past = (epoch + 1).saturating_sub(self.epochs) as f64;
        self.learning_rate * (1.0 - past / (self.decay_epochs as f64 + 1.0)).max(0.0)
    }
}

/// One step's losses (the reference's names).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepLosses {
    pub d_a: f64,
    pub g_a: f64,
    pub cycle_a: f64,
    pub idt_a: f64,
    pub d_b: f64,
    pub g_b: f64,
    pub cycle_b: f64,
    pub idt_b: f64,
}

impl StepLosses {
    pub const CSV_HEADER: &'static str = "d_a,g_a,cycle_a,idt_a,d_b,g_b,cycle_b,idt_b";

    pub fn csv(&self) -> String {
        format!(
            "{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}",
            self.d_a,
            self.g_a,
            self.cycle_a,
            self.idt_a,
            self.d_b,
            self.g_b,
            self.cycle_b,
            self.idt_b
        )
    }

    pub fn add(&mut self, other: &StepLosses, weight: f64) {
        self.d_a += weight * other.d_a;
        self.g_a += weight * other.g_a;
        self.cycle_a += weight * other.cycle_a;
        self.idt_a += weight * other.idt_a;
        self.d_b += weight * other.d_b;
        self.g_b += weight * other.g_b;
        self.cycle_b += weight * other.cycle_b;
        self.idt_b += weight * other.idt_b;
    }
}

/// Both generators and both discriminators with their optimizers and pools. The generators
/// live in one var store (`g_a.*`, `g_b.*`), the discriminators in another (`d_a.*`, `d_b.*`),
/// so each optimizer sees exactly its own variables.
#[derive(Debug)]
pub struct CycleGan {
    pub config: CycleGanConfig,
    pub generators: nn::VarStore,
    pub discriminators: nn::VarStore,
    pub g_a: Generator,
    pub g_b: Generator,
    d_a: Discriminator,
    d_b: Discriminator,
    opt_g: Adam,
    opt_d: Adam,
    pool_a: ImagePool,
    pool_b: ImagePool,
}

/// LSGAN: mean squared distance of the patch scores to 1 (real) or 0 (fake).
fn lsgan(scores: &Tensor, real: bool) -> Tensor {
    let target = if real { 1.0 } else { 0.0 };
    (scores - target).square().mean(tch::Kind::Float)
}

impl CycleGan {
    /// Fresh networks for images of side `size` (picks the residual block count); `seed`
    /// drives the image pools.
    pub fn new(config: CycleGanConfig, size: i64, device: Device, seed: u64) -> Self {
        let generators = nn::VarStore::new(device);
        let discriminators = nn::VarStore::new(device);
        let n = &config.network;
        let blocks = n.blocks_for(size);
        let g_a = Generator::new(&(generators.root() / "g_a"), n.generator_filters, blocks);
        let g_b = Generator::new(&(generators.root() / "g_b"), n.generator_filters, blocks);
        let d_a = Discriminator::new(
            &(discriminators.root() / "d_a"),
            n.discriminator_filters,
            n.discriminator_layers,
        );
        let d_b = Discriminator::new(
            &(discriminators.root() / "d_b"),
            n.discriminator_filters,
            n.discriminator_layers,
        );
        let opt_g = Adam::with_betas(&generators, config.learning_rate, config.beta1, 0.999);
        let opt_d = Adam::with_betas(&discriminators, config.learning_rate, config.beta1, 0.999);
        Self {
            pool_a: ImagePool::new(config.pool_size, seed ^ 0xa),
            pool_b: ImagePool::new(config.pool_size, seed ^ 0xb),
            config,
            generators,
            discriminators,
            g_a,
            g_b,
            d_a,
            d_b,
            opt_g,
            opt_d,
        }
    }

    /// Sets up epoch `epoch` (0-based): its learning rate, and the pools' random streams
    /// reseeded from (`seed`, epoch), so that a run resumed at an epoch boundary continues
    /// exactly as an uninterrupted one.
    pub fn start_epoch(&mut self, epoch: usize, seed: u64) {
        let lr = self.config.learning_rate_at(epoch);
        self.opt_g.learning_rate = lr;
        self.opt_d.learning_rate = lr;
        let base = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ epoch as u64;
        self.pool_a.reseed(base ^ 0xa);
        self.pool_b.reseed(base ^ 0xb);
    }

    /// Hand images to robot images (both in [-1, 1]), without gradients.
    pub fn translate(&self, hand: &Tensor) -> Tensor {
        tch::no_grad(|| self.g_a.forward(hand))
    }

    /// One optimisation step on unpaired batches `real_a` (hand) and `real_b` (robot) in
    /// [-1, 1]: first the generators (discriminators frozen), then each discriminator on real
    /// images and pooled fakes.
    pub fn step(&mut self, real_a: &Tensor, real_b: &Tensor) -> StepLosses {
        let c = &self.config;
        let (lambda, idt) = (c.cycle_weight, c.cycle_weight * c.identity_weight);
        // Generators. Freezing the discriminators spares their weight gradients, as the
        // reference does with requires_grad(False).
        self.discriminators.freeze();
        let fake_b = self.g_a.forward(real_a);
        let rec_a = self.g_b.forward(&fake_b);
        let fake_a = self.g_b.forward(real_b);
        let rec_b = self.g_a.forward(&fake_a);
        let g_a = lsgan(&self.d_a.forward(&fake_b), true);
        let g_b = lsgan(&self.d_b.forward(&fake_a), true);
        let cycle_a = rec_a.l1_loss(real_a, tch::Reduction::Mean) * lambda;
        let cycle_b = rec_b.l1_loss(real_b, tch::Reduction::Mean) * lambda;
        let (idt_a, idt_b) = if idt > 0.0 {
            (
                self.g_a
                    .forward(real_b)
                    .l1_loss(real_b, tch::Reduction::Mean)
                    * idt,
                self.g_b
                    .forward(real_a)
                    .l1_loss(real_a, tch::Reduction::Mean)
                    * idt,
            )
        } else {
            let zero = Tensor::zeros([], (tch::Kind::Float, real_a.device()));
            (zero.shallow_clone(), zero)
        };
        let total = &g_a + &g_b + &cycle_a + &cycle_b + &idt_a + &idt_b;
        self.opt_g.backward_step(&total);
        self.discriminators.unfreeze();
        // Discriminators: D_A judges robot images (real B vs G_A's fakes), D_B hand images.
        let pooled_b = self.pool_b.query(&fake_b);
        let d_a = (lsgan(&self.d_a.forward(real_b), true)
            + lsgan(&self.d_a.forward(&pooled_b), false))
            * 0.5;
        let pooled_a = self.pool_a.query(&fake_a);
        let d_b = (lsgan(&self.d_b.forward(real_a), true)
            + lsgan(&self.d_b.forward(&pooled_a), false))
            * 0.5;
        self.opt_d.backward_step(&(&d_a + &d_b));
        let v = |t: &Tensor| t.double_value(&[]);
        StepLosses {
            d_a: v(&d_a),
            g_a: v(&g_a),
            cycle_a: v(&cycle_a),
            idt_a: v(&idt_a),
            d_b: v(&d_b),
            g_b: v(&g_b),
            cycle_b: v(&cycle_b),
            idt_b: v(&idt_b),
        }
    }

    /// The losses of a step on `real_a`, `real_b` without updating anything (pools untouched:
    /// the discriminators see the fakes themselves).
    pub fn losses(&self, real_a: &Tensor, real_b: &Tensor) -> StepLosses {
        let c = &self.config;
        let (lambda, idt) = (c.cycle_weight, c.cycle_weight * c.identity_weight);
        tch::no_grad(|| {
            let fake_b = self.g_a.forward(real_a);
            let fake_a = self.g_b.forward(real_b);
            let v = |t: Tensor| t.double_value(&[]);
            StepLosses {
                g_a: v(lsgan(&self.d_a.forward(&fake_b), true)),
                g_b: v(lsgan(&self.d_b.forward(&fake_a), true)),
                cycle_a: v(self
                    .g_b
                    .forward(&fake_b)
                    .l1_loss(real_a, tch::Reduction::Mean)
                    * lambda),
                cycle_b: v(self
                    .g_a
                    .forward(&fake_a)
                    .l1_loss(real_b, tch::Reduction::Mean)
                    * lambda),
                idt_a: v(self
                    .g_a
                    .forward(real_b)
                    .l1_loss(real_b, tch::Reduction::Mean)
                    * idt),
                idt_b: v(self
                    .g_b
                    .forward(real_a)
                    .l1_loss(real_a, tch::Reduction::Mean)
                    * idt),
                d_a: v((lsgan(&self.d_a.forward(real_b), true)
                    + lsgan(&self.d_a.forward(&fake_b), false))
                    * 0.5),
                d_b: v((lsgan(&self.d_b.forward(real_a), true)
                    + lsgan(&self.d_b.forward(&fake_a), false))
                    * 0.5),
            }
        })
    }

    /// Writes everything training needs to continue into `dir` (existing files replaced):
    /// `generators.safetensors`, `discriminators.safetensors`, `adam_g.safetensors`,
    /// `adam_d.safetensors`, `pools.safetensors`.
    pub fn save_training_state(&self, dir: &Path) -> Result<(), tch::TchError> {
        self.generators.save(dir.join("generators.safetensors"))?;
        self.discriminators
            .save(dir.join("discriminators.safetensors"))?;
        self.opt_g.save(&dir.join("adam_g.safetensors"))?;
        self.opt_d.save(&dir.join("adam_d.safetensors"))?;
        let mut pools = Vec::new();
        for (name, pool) in [("pool_a", &self.pool_a), ("pool_b", &self.pool_b)] {
            if let Some(t) = pool.contents() {
                pools.push((name.to_string(), t.to_device(Device::Cpu)));
            }
        }
        if pools.is_empty() {
            pools.push((
                "empty".into(),
                Tensor::zeros([1], (tch::Kind::Float, Device::Cpu)),
            ));
        }
        Tensor::write_safetensors(&pools, dir.join("pools.safetensors"))
    }

    /// Restores what [`CycleGan::save_training_state`] wrote.
    pub fn load_training_state(&mut self, dir: &Path) -> Result<(), tch::TchError> {
        self.generators.load(dir.join("generators.safetensors"))?;
        self.discriminators
            .load(dir.join("discriminators.safetensors"))?;
        self.opt_g.load(&dir.join("adam_g.safetensors"))?;
        self.opt_d.load(&dir.join("adam_d.safetensors"))?;
        let device = self.generators.device();
        for (name, tensor) in Tensor::read_safetensors(dir.join("pools.safetensors"))? {
            match name.as_str() {
                "pool_a" => self.pool_a.restore(&tensor.to_device(device)),
                "pool_b" => self.pool_b.restore(&tensor.to_device(device)),
                _ => {}
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    fn tiny() -> CycleGanConfig {
        CycleGanConfig {
            network: NetworkConfig {
                generator_filters: 8,
                residual_blocks: Some(1),
                discriminator_filters: 8,
                discriminator_layers: 2,
            },
            pool_size: 4,
            ..Default::default()
        }
    }

    fn batch(seed: i64, shade: f64) -> Tensor {
        tch::manual_seed(seed);
        (Tensor::rand([2, 3, 4, 4], (Kind::Float, Device::Cpu)).upsample_bilinear2d(
            [16, 16],
            false,
            None,
            None,
        ) * 0.5
            + shade)
            * 2.0
            - 1.0
    }

    #[test]
    fn learning_rate_is_constant_then_decays_linearly_to_zero() {
        let c = CycleGanConfig {
            epochs: 100,
            decay_epochs: 100,
            ..Default::default()
        };
        assert_eq!(c.learning_rate_at(0), 2e-4);
        assert_eq!(c.learning_rate_at(99), 2e-4);
        // The reference's lambda_rule: 1 - max(0, epoch + 1 - n_epochs) / (n_epochs_decay + 1).
        assert!((c.learning_rate_at(100) - 2e-4 * (1.0 - 1.0 / 101.0)).abs() < 1e-15);
        assert!((c.learning_rate_at(199) - 2e-4 * (1.0 - 100.0 / 101.0)).abs() < 1e-15);
    }

    #[test]
    fn training_steps_lower_each_loss_on_a_fixed_batch() {
        tch::manual_seed(0);
        let mut gan = CycleGan::new(tiny(), 16, Device::Cpu, 1);
        let (a, b) = (batch(1, 0.0), batch(2, 0.5));
        let before = gan.losses(&a, &b);
        for _ in 0..30 {
            gan.step(&a, &b);
        }
        let after = gan.losses(&a, &b);
        // The reconstruction and identity terms and both discriminators must improve; the
        // generators' adversarial terms are a contest with the discriminators, so they are
        // checked over the generator-only step below.
        for (name, x, y) in [
            ("cycle_a", before.cycle_a, after.cycle_a),
            ("cycle_b", before.cycle_b, after.cycle_b),
            ("idt_a", before.idt_a, after.idt_a),
            ("idt_b", before.idt_b, after.idt_b),
            ("d_a", before.d_a, after.d_a),
            ("d_b", before.d_b, after.d_b),
        ] {
            assert!(y < x, "{name}: {x} -> {y}");
        }
        // With the discriminators held, generator steps lower the adversarial losses too.
        let d_a_before = gan.losses(&a, &b);
        let mut opt = Adam::with_betas(&gan.generators, 2e-4, 0.5, 0.999);
        for _ in 0..10 {
            let loss = lsgan(&gan.d_a.forward(&gan.g_a.forward(&a)), true)
                + lsgan(&gan.d_b.forward(&gan.g_b.forward(&b)), true);
            opt.backward_step(&loss);
        }
        let d_a_after = gan.losses(&a, &b);
        assert!(d_a_after.g_a < d_a_before.g_a && d_a_after.g_b < d_a_before.g_b);
    }

    #[test]
    fn saved_state_resumes_to_identical_outputs() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (batch(3, 0.0), batch(4, 0.5));
        tch::manual_seed(5);
        let mut gan = CycleGan::new(tiny(), 16, Device::Cpu, 9);
        for _ in 0..3 {
            gan.step(&a, &b);
        }
        gan.save_training_state(dir.path()).unwrap();
        tch::manual_seed(77);
        let mut other = CycleGan::new(tiny(), 16, Device::Cpu, 9);
        other.load_training_state(dir.path()).unwrap();
        gan.start_epoch(1, 9);
        other.start_epoch(1, 9);
        let same = |x: &CycleGan, y: &CycleGan| {
            x.translate(&a)
                .eq_tensor(&y.translate(&a))
                .all()
                .int64_value(&[])
                == 1
        };
        assert!(same(&gan, &other), "loaded generator differs");
        // And training continues identically (optimizer moments and pools restored).
        gan.step(&a, &b);
        other.step(&a, &b);
        assert!(same(&gan, &other), "resumed training diverged");
    }
}
