//! Replay buffers: a ring of transitions stored as tensors (pixels as uint8), and SQIL's pair
//! of buffers — demonstrations with reward 1, the agent's interactions with reward 0, every
//! batch half from each (Reddy et al. 2020).

use std::collections::HashMap;
use std::path::Path;

use rand::Rng;
use rand::rngs::StdRng;
use tch::{Device, Kind, TchError, Tensor};

use crate::sac::{Batch, ObservationSpec};

/// A fixed-capacity ring of (obs, action, reward, next obs, not-done) plus each transition's
/// true success flag (what an oracle would answer about `next_obs`; RAQ's queries read it, the
/// learners never do).
#[derive(Debug)]
pub struct ReplayBuffer {
    obs: Tensor,
    next_obs: Tensor,
    action: Tensor,
    reward: Tensor,
    not_done: Tensor,
    success: Vec<bool>,
    /// Every transition is a demonstration (SQIL's demo buffer): batches say so row by row.
    demonstrations: bool,
    capacity: i64,
    len: i64,
    next: i64,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, spec: ObservationSpec, action_dim: i64) -> Self {
        let capacity = capacity.max(1) as i64;
        let mut shape = vec![capacity];
        shape.extend(spec.shape());
        let opts = (spec.kind(), Device::Cpu);
        let float = (Kind::Float, Device::Cpu);
        Self {
            obs: Tensor::zeros(shape.as_slice(), opts),
            next_obs: Tensor::zeros(shape.as_slice(), opts),
            action: Tensor::zeros([capacity, action_dim], float),
            reward: Tensor::zeros([capacity, 1], float),
            not_done: Tensor::zeros([capacity, 1], float),
            success: vec![false; capacity as usize],
            demonstrations: false,
            capacity,
            len: 0,
            next: 0,
        }
    }

    /// Marks every transition of this buffer as a demonstration (`Batch::demonstration`).
    pub fn of_demonstrations(mut self) -> Self {
        self.demonstrations = true;
        self
    }

    pub fn len(&self) -> usize {
        self.len as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity as usize
    }

    /// Index the next push writes to (the oldest entry once full).
    pub fn next_index(&self) -> usize {
        self.next as usize
    }

    /// Stores one transition, overwriting the oldest when full. `obs` and `next_obs` have the
    /// buffer's observation shape (any kind; converted to the storage kind).
    pub fn push(
        &mut self,
        obs: &Tensor,
        action: &[f64],
        reward: f64,
        next_obs: &Tensor,
        done: bool,
        success: bool,
    ) {
        let i = self.next;
        tch::no_grad(|| {
            self.obs.get(i).copy_(obs);
            self.next_obs.get(i).copy_(next_obs);
            self.action
                .get(i)
                .copy_(&Tensor::from_slice(action).to_kind(Kind::Float));
            let _ = self.reward.get(i).fill_(reward);
            let _ = self.not_done.get(i).fill_(if done { 0.0 } else { 1.0 });
        });
        self.success[i as usize] = success;
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Transitions at `indices`, on `device`.
    pub fn gather(&self, indices: &[i64], device: Device) -> Batch {
        let idx = Tensor::from_slice(indices);
        let pick = |t: &Tensor| t.index_select(0, &idx).to_device(device);
        Batch {
            obs: pick(&self.obs),
            action: pick(&self.action),
            reward: pick(&self.reward),
            next_obs: pick(&self.next_obs),
            not_done: pick(&self.not_done),
            demonstration: Tensor::full(
                [indices.len() as i64, 1],
                if self.demonstrations { 1.0 } else { 0.0 },
                (Kind::Float, device),
            ),
        }
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut StdRng, device: Device) -> Batch {
        assert!(self.len > 0, "sampling from an empty replay buffer");
        let indices: Vec<i64> = (0..n).map(|_| rng.random_range(0..self.len)).collect();
        self.gather(&indices, device)
    }

    /// Next observations at `indices` (storage kind, CPU).
    pub fn next_observations(&self, indices: &[i64]) -> Tensor {
        self.next_obs.index_select(0, &Tensor::from_slice(indices))
    }

    pub fn success(&self, index: usize) -> bool {
        self.success[index]
    }

    /// Writes the stored part of the ring (and where it continues) as safetensors.
    pub fn save(&self, path: &Path) -> Result<(), TchError> {
        let part = |t: &Tensor| t.narrow(0, 0, self.len);
        let success: Vec<u8> = self.success[..self.len as usize]
            .iter()
            .map(|&s| u8::from(s))
            .collect();
        Tensor::write_safetensors(
            &[
                ("obs", part(&self.obs)),
                ("next_obs", part(&self.next_obs)),
                ("action", part(&self.action)),
                ("reward", part(&self.reward)),
                ("not_done", part(&self.not_done)),
                ("success", Tensor::from_slice(&success)),
                ("cursor", Tensor::from_slice(&[self.len, self.next])),
            ],
            path,
        )
    }

    /// Restores what [`ReplayBuffer::save`] wrote into a buffer of the same shapes (and at
    /// least the stored length).
    pub fn load(&mut self, path: &Path) -> Result<(), TchError> {
        let stored: HashMap<String, Tensor> = Tensor::read_safetensors(path)?.into_iter().collect();
        let get = |key: &str| {
            stored.get(key).ok_or_else(|| {
                TchError::FileFormat(format!("{}: no {key} in the replay buffer", path.display()))
            })
        };
        let cursor = Vec::<i64>::try_from(get("cursor")?)?;
        let (len, next) = (cursor[0], cursor[1]);
        if len > self.capacity || next >= self.capacity.max(1) {
            return Err(TchError::Shape(format!(
                "{}: {len} transitions do not fit a buffer of {}",
                path.display(),
                self.capacity
            )));
        }
        for (key, target) in [
            ("obs", &self.obs),
            ("next_obs", &self.next_obs),
            ("action", &self.action),
            ("reward", &self.reward),
            ("not_done", &self.not_done),
        ] {
            let t = get(key)?;
            let mut expected = target.size();
            expected[0] = len;
            if t.size() != expected || t.kind() != target.kind() {
                return Err(TchError::Shape(format!(
                    "{}: {key} is {:?} {:?}, this buffer needs {expected:?} {:?}",
                    path.display(),
                    t.size(),
                    t.kind(),
                    target.kind()
                )));
            }
            tch::no_grad(|| target.narrow(0, 0, len).copy_(t));
        }
        let success = Vec::<u8>::try_from(get("success")?)?;
        for (i, s) in success.iter().enumerate() {
            self.success[i] = *s != 0;
        }
        self.len = len;
        self.next = next;
        Ok(())
    }
}

/// Concatenates batches row-wise (same device).
pub fn concat_batches(parts: &[Batch]) -> Batch {
    let cat = |f: fn(&Batch) -> &Tensor| Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 0);
    Batch {
        obs: cat(|b| &b.obs),
        action: cat(|b| &b.action),
        reward: cat(|b| &b.reward),
        next_obs: cat(|b| &b.next_obs),
        not_done: cat(|b| &b.not_done),
        demonstration: cat(|b| &b.demonstration),
    }
}

/// SQIL's replay: the demonstrations (reward 1) and the agent's own transitions (reward 0,
/// whatever the environment said), sampled half and half.
#[derive(Debug)]
pub struct SqilReplay {
    pub demos: ReplayBuffer,
    pub agent: ReplayBuffer,
}

pub const SQIL_DEMO_REWARD: f64 = 1.0;
pub const SQIL_AGENT_REWARD: f64 = 0.0;

impl SqilReplay {
    pub fn new(demos: ReplayBuffer, agent_capacity: usize, spec: ObservationSpec) -> Self {
        let dim = demos.action.size()[1];
        Self {
            demos: demos.of_demonstrations(),
            agent: ReplayBuffer::new(agent_capacity, spec, dim),
        }
    }

    /// A demonstration transition: reward 1.
    pub fn push_demo(&mut self, obs: &Tensor, action: &[f64], next_obs: &Tensor, done: bool) {
        self.demos
            .push(obs, action, SQIL_DEMO_REWARD, next_obs, done, false);
    }

    /// An interaction: reward 0 regardless of the environment's reward.
    pub fn push_agent(
        &mut self,
        obs: &Tensor,
        action: &[f64],
        next_obs: &Tensor,
        done: bool,
        success: bool,
    ) {
        self.agent
            .push(obs, action, SQIL_AGENT_REWARD, next_obs, done, success);
    }

    /// ⌈n/2⌉ demonstration and ⌊n/2⌋ interaction transitions (all demonstrations while the
    /// agent's buffer is still empty).
    pub fn sample(&self, n: usize, rng: &mut StdRng, device: Device) -> Batch {
        if self.agent.is_empty() {
            return self.demos.sample(n, rng, device);
        }
        let demo_count = n.div_ceil(2);
        concat_batches(&[
            self.demos.sample(demo_count, rng, device),
            self.agent.sample(n - demo_count, rng, device),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    const SPEC: ObservationSpec = ObservationSpec::State { dim: 2 };

    fn obs(marker: f64) -> Tensor {
        Tensor::from_slice(&[marker as f32, 0.0])
    }

    #[test]
    fn the_ring_overwrites_the_oldest_and_keeps_its_fields_together() {
        let mut b = ReplayBuffer::new(3, SPEC, 1);
        for i in 0..5 {
            b.push(
                &obs(i as f64),
                &[i as f64],
                i as f64,
                &obs(i as f64 + 0.5),
                i == 4,
                i == 3,
            );
        }
        assert_eq!(b.len(), 3);
        assert_eq!(b.next_index(), 2);
        let batch = b.gather(&[0, 1, 2], Device::Cpu);
        let first: Vec<f32> = Vec::try_from(batch.obs.select(1, 0)).unwrap();
        // Slots 0 and 1 hold transitions 3 and 4; slot 2 still holds 2.
        assert_eq!(first, vec![3.0, 4.0, 2.0]);
        let reward: Vec<f32> = Vec::try_from(batch.reward.flatten(0, -1)).unwrap();
        assert_eq!(reward, first);
        let not_done: Vec<f32> = Vec::try_from(batch.not_done.flatten(0, -1)).unwrap();
        assert_eq!(not_done, vec![1.0, 0.0, 1.0]);
        let next: Vec<f32> = Vec::try_from(batch.next_obs.select(1, 0)).unwrap();
        assert_eq!(next, vec![3.5, 4.5, 2.5]);
        assert!(b.success(0) && !b.success(1));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("buffer.safetensors");
        b.save(&path).unwrap();
        let mut c = ReplayBuffer::new(3, SPEC, 1);
        c.load(&path).unwrap();
        assert_eq!((c.len(), c.next_index()), (3, 2));
        let again = c.gather(&[0, 1, 2], Device::Cpu);
        assert!(again.next_obs.equal(&batch.next_obs) && again.not_done.equal(&batch.not_done));
        assert!(c.success(0) && !c.success(1));
        let mut wrong = ReplayBuffer::new(3, ObservationSpec::State { dim: 3 }, 1);
        let err = wrong.load(&path).unwrap_err().to_string();
        assert!(err.contains("obs is [3, 2]"), "{err}");
    }

    #[test]
    fn sqil_labels_demos_one_and_interactions_zero_and_mixes_half_and_half() {
        let demos = ReplayBuffer::new(100, SPEC, 1);
        let mut sqil = SqilReplay::new(demos, 100, SPEC);
        for i in 0..10 {
            // Demonstrations carry marker +1, interactions −1.
            sqil.push_demo(&obs(1.0), &[i as f64], &obs(1.0), false);
        }
        let mut rng = StdRng::seed_from_u64(3);
        // Before any interaction, batches are all demonstrations.
        let early = sqil.sample(8, &mut rng, Device::Cpu);
        assert_eq!(early.reward.sum(Kind::Float).double_value(&[]), 8.0);
        for i in 0..30 {
            // Even a successful interaction with environment reward 1 is stored with 0.
            sqil.push_agent(&obs(-1.0), &[i as f64], &obs(-1.0), false, true);
        }
        for n in [64usize, 7] {
            let batch = sqil.sample(n, &mut rng, Device::Cpu);
            let reward: Vec<f32> = Vec::try_from(batch.reward.flatten(0, -1)).unwrap();
            let marker: Vec<f32> = Vec::try_from(batch.obs.select(1, 0)).unwrap();
            let demonstration: Vec<f32> =
                Vec::try_from(batch.demonstration.flatten(0, -1)).unwrap();
            assert_eq!(reward.len(), n);
            let demo_rows = reward.iter().filter(|&&r| r == 1.0).count();
            assert_eq!(demo_rows, n.div_ceil(2), "batch of {n}");
            assert!(reward.iter().all(|&r| r == 0.0 || r == 1.0));
            for ((r, m), d) in reward.iter().zip(&marker).zip(&demonstration) {
                assert_eq!(*r == 1.0, *m == 1.0, "a reward label on the wrong source");
                assert_eq!(
                    *d == 1.0,
                    *m == 1.0,
                    "a demonstration mark on the wrong source"
                );
            }
        }
    }
}
