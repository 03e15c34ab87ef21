//! Adam whose state can be saved and restored, so that `--resume` continues training exactly
//! where it stopped.
//!
//! Written here rather than using `tch::nn::Adam` because tch wraps libtorch's C++ optimizer
//! behind an opaque handle: its moment estimates and step count cannot be read or written, so a
//! resumed run would restart Adam from zero moments (a visible loss spike and a different
//! trajectory). The update is PyTorch's single-tensor Adam (`torch.optim.Adam`, foreach off,
//! as on CPU), and a test holds it to tch's own optimizer step for step.

use std::collections::HashMap;
use std::path::Path;

use tch::{Kind, Tensor, nn};

/// One trainable variable with its first and second moment estimates.
#[derive(Debug)]
struct Slot {
    name: String,
    variable: Tensor,
    first_moment: Tensor,
    second_moment: Tensor,
}

#[derive(Debug)]
pub struct Adam {
    pub learning_rate: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// L2 penalty added to the gradient (PyTorch's `weight_decay`, not AdamW's decoupled one).
    pub weight_decay: f64,
    steps: i64,
    slots: Vec<Slot>,
}

const STEP_KEY: &str = "adam.step";

impl Adam {
    /// Adam over every trainable variable of `vs` (PyTorch's defaults: β = (0.9, 0.999),
    /// ε = 1e-8).
    pub fn new(vs: &nn::VarStore, learning_rate: f64) -> Self {
        Self::with_betas(vs, learning_rate, 0.9, 0.999)
    }

    pub fn with_betas(vs: &nn::VarStore, learning_rate: f64, beta1: f64, beta2: f64) -> Self {
        Self::over_prefixes(vs, &[""], learning_rate, beta1, beta2)
    }

    /// Adam over the trainable variables of `vs` whose names start with one of `prefixes`
    /// (e.g. SAC-AE's critic optimizer over `encoder.` and `critic.`).
    pub fn over_prefixes(
        vs: &nn::VarStore,
        prefixes: &[&str],
        learning_rate: f64,
        beta1: f64,
        beta2: f64,
    ) -> Self {
        let mut named: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter(|(name, t)| t.requires_grad() && prefixes.iter().any(|p| name.starts_with(p)))
            .collect();
        // Sorted so that the state file lists variables in a stable order.
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let slots = named
            .into_iter()
            .map(|(name, variable)| Slot {
                first_moment: variable.zeros_like(),
                second_moment: variable.zeros_like(),
                name,
                variable,
            })
            .collect();
        Self {
            learning_rate,
            beta1,
            beta2,
            eps: 1e-8,
            weight_decay: 0.0,
            steps: 0,
            slots,
        }
    }

    /// Names of the variables this optimizer updates, sorted.
    pub fn variable_names(&self) -> Vec<&str> {
        self.slots.iter().map(|s| s.name.as_str()).collect()
    }

    /// Number of updates applied so far.
    pub fn steps(&self) -> i64 {
        self.steps
    }

    pub fn zero_grad(&self) {
        for slot in &self.slots {
            let mut grad = slot.variable.grad();
            if grad.defined() {
                let _ = grad.detach_().zero_();
            }
        }
    }

    /// Applies one update from the gradients currently stored on the variables.
    pub fn step(&mut self) {
        self.steps += 1;
        let t = self.steps as f64;
        let bias1 = 1.0 - self.beta1.powf(t);
        let bias2_sqrt = (1.0 - self.beta2.powf(t)).sqrt();
        let step_size = self.learning_rate / bias1;
        tch::no_grad(|| {
            for slot in &mut self.slots {
                let grad = slot.variable.grad();
                if !grad.defined() {
                    continue;
                }
                // Out of place, as PyTorch: the stored gradient stays the loss's own.
                let grad = if self.weight_decay != 0.0 {
                    &grad + &slot.variable * self.weight_decay
                } else {
                    grad
                };
                let _ = slot.first_moment.lerp_(&grad, 1.0 - self.beta1);
                let _ = slot.second_moment.g_mul_scalar_(self.beta2);
                let _ = slot
                    .second_moment
                    .addcmul_(&(&grad * (1.0 - self.beta2)), &grad);
                let denom = (slot.second_moment.sqrt() / bias2_sqrt) + self.eps;
                let _ = slot
                    .variable
                    .addcdiv_(&(&slot.first_moment * -step_size), &denom);
            }
        });
    }

    /// Zeroes the gradients, back-propagates `loss` and applies one update.
    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    /// Writes the moment estimates and the step count as safetensors.
    pub fn save(&self, path: &Path) -> Result<(), tch::TchError> {
        let step = Tensor::from_slice(&[self.steps]);
        let mut named: Vec<(String, Tensor)> = vec![(STEP_KEY.to_string(), step)];
        for slot in &self.slots {
            named.push((
                format!("m.{}", slot.name),
                slot.first_moment.to_device(tch::Device::Cpu),
            ));
            named.push((
                format!("v.{}", slot.name),
                slot.second_moment.to_device(tch::Device::Cpu),
            ));
        }
        Tensor::write_safetensors(&named, path)
    }

    /// Restores what [`Adam::save`] wrote; the variables must be the same (names and shapes).
    pub fn load(&mut self, path: &Path) -> Result<(), tch::TchError> {
        let stored: HashMap<String, Tensor> = Tensor::read_safetensors(path)?.into_iter().collect();
        let lookup = |key: &str, like: &Tensor| -> Result<Tensor, tch::TchError> {
            let t = stored.get(key).ok_or_else(|| {
                tch::TchError::FileFormat(format!("{}: no {key}", path.display()))
            })?;
            if t.size() != like.size() {
                return Err(tch::TchError::Shape(format!(
                    "{}: {key} has shape {:?}, the model needs {:?}",
                    path.display(),
                    t.size(),
                    like.size()
                )));
            }
            Ok(t.to_device(like.device()).to_kind(like.kind()))
        };
        let steps = stored
            .get(STEP_KEY)
            .ok_or_else(|| tch::TchError::FileFormat(format!("{}: no {STEP_KEY}", path.display())))?
            .to_kind(Kind::Int64)
            .int64_value(&[0]);
        let mut restored = Vec::with_capacity(self.slots.len());
        for slot in &self.slots {
            restored.push((
                lookup(&format!("m.{}", slot.name), &slot.first_moment)?,
                lookup(&format!("v.{}", slot.name), &slot.second_moment)?,
            ));
        }
        tch::no_grad(|| {
            for (slot, (m, v)) in self.slots.iter_mut().zip(restored) {
                slot.first_moment.copy_(&m);
                slot.second_moment.copy_(&v);
            }
        });
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{Module, OptimizerConfig};
    use tch::{Device, Kind};

    fn net(vs: &nn::VarStore) -> impl Module + use<> {
        let root = vs.root();
        nn::seq()
            .add(nn::linear(&root / "a", 4, 8, Default::default()))
            .add_fn(|x| x.tanh())
            .add(nn::linear(&root / "b", 8, 2, Default::default()))
    }

    fn batch() -> (Tensor, Tensor) {
        tch::manual_seed(11);
        (
            Tensor::randn([16, 4], (Kind::Float, Device::Cpu)),
            Tensor::randn([16, 2], (Kind::Float, Device::Cpu)),
        )
    }

    fn flat(vs: &nn::VarStore) -> Vec<f32> {
        let mut v: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v.iter()
            .flat_map(|(_, t)| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap())
            .collect()
    }

    #[test]
    fn matches_libtorch_adam_step_for_step() {
        let (x, y) = batch();
        let vs_ours = nn::VarStore::new(Device::Cpu);
        let ours = net(&vs_ours);
        // Same start by copying, not by reseeding: tests run in parallel threads and share
        // libtorch's global generator.
        let mut vs_ref = nn::VarStore::new(Device::Cpu);
        let reference = net(&vs_ref);
        vs_ref.copy(&vs_ours).unwrap();
        let mut adam = Adam::new(&vs_ours, 1e-2);
        let mut opt = nn::Adam::default().build(&vs_ref, 1e-2).unwrap();
        for _ in 0..25 {
            adam.backward_step(&ours.forward(&x).mse_loss(&y, tch::Reduction::Mean));
            opt.backward_step(&reference.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        let (a, b) = (flat(&vs_ours), flat(&vs_ref));
        let worst = a
            .iter()
            .zip(&b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "differs from libtorch's Adam by {worst}");
    }

    #[test]
    fn save_and_load_resume_the_same_trajectory() {
        let (x, y) = batch();
        let dir = tempfile::tempdir().unwrap();
        // Ten steps in one go ...
        let vs_a = nn::VarStore::new(Device::Cpu);
        let a = net(&vs_a);
        let start = dir.path().join("start.safetensors");
        vs_a.save(&start).unwrap();
        let mut adam_a = Adam::new(&vs_a, 5e-3);
        for _ in 0..10 {
            adam_a.backward_step(&a.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        // ... equal five from the same start, save everything, load into a fresh model and
        // optimizer, five more.
        let mut vs_b = nn::VarStore::new(Device::Cpu);
        let b = net(&vs_b);
        vs_b.load(&start).unwrap();
        let mut adam_b = Adam::new(&vs_b, 5e-3);
        for _ in 0..5 {
            adam_b.backward_step(&b.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        vs_b.save(dir.path().join("w.safetensors")).unwrap();
        adam_b.save(&dir.path().join("adam.safetensors")).unwrap();
        let mut vs_c = nn::VarStore::new(Device::Cpu);
        let c = net(&vs_c);
        vs_c.load(dir.path().join("w.safetensors")).unwrap();
        let mut adam_c = Adam::new(&vs_c, 5e-3);
        adam_c.load(&dir.path().join("adam.safetensors")).unwrap();
        assert_eq!(adam_c.steps(), 5);
        for _ in 0..5 {
            adam_c.backward_step(&c.forward(&x).mse_loss(&y, tch::Reduction::Mean));
        }
        assert_eq!(flat(&vs_a), flat(&vs_c));
    }

    #[test]
    fn loading_state_of_another_model_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = nn::linear(vs.root() / "a", 4, 8, Default::default());
        Adam::new(&vs, 1e-3)
            .save(&dir.path().join("adam.safetensors"))
            .unwrap();
        let other = nn::VarStore::new(Device::Cpu);
        let _ = nn::linear(other.root() / "a", 4, 9, Default::default());
        let err = Adam::new(&other, 1e-3)
            .load(&dir.path().join("adam.safetensors"))
            .unwrap_err();
        assert!(err.to_string().contains("shape"), "{err}");
    }
}
