//! The image pool of Shrivastava et al. (2017), as CycleGAN uses it: the discriminator is
//! shown generated images from a history of up to `capacity` past ones, not only the newest,
//! which damps the oscillation between generator and discriminator.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tch::Tensor;

#[derive(Debug)]
pub struct ImagePool {
    capacity: usize,
    images: Vec<Tensor>,
    rng: StdRng,
}

impl ImagePool {
    pub fn new(capacity: usize, seed: u64) -> Self {
        Self {
            capacity,
            images: Vec::with_capacity(capacity),
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// Restarts the random stream (at each epoch, so that a resumed run draws what an
    /// uninterrupted one would have).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = StdRng::seed_from_u64(seed);
    }

    pub fn len(&self) -> usize {
        self.images.len()
    }

    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// For each image of the batch (N×C×H×W, detached here): while the pool fills, the image
    /// itself (and it is stored); then with probability ½ the image itself, else a stored one
    /// at random, which the new image replaces. Capacity 0 returns the batch unchanged.
    pub fn query(&mut self, batch: &Tensor) -> Tensor {
        let batch = batch.detach();
        if self.capacity == 0 {
            return batch;
        }
        let n = batch.size()[0];
        let mut out = Vec::with_capacity(n as usize);
        for i in 0..n {
            let image = batch.get(i).copy();
            if self.images.len() < self.capacity {
                self.images.push(image.shallow_clone());
                out.push(image);
            } else if self.rng.random_bool(0.5) {
                let slot = self.rng.random_range(0..self.capacity);
                let stored = std::mem::replace(&mut self.images[slot], image);
                out.push(stored);
            } else {
                out.push(image);
            }
        }
        Tensor::stack(&out, 0)
    }

    /// The stored images (for checkpoints), N×C×H×W; `None` while empty.
    pub fn contents(&self) -> Option<Tensor> {
        (!self.images.is_empty()).then(|| Tensor::stack(&self.images, 0))
    }

    /// Refills the pool from [`ImagePool::contents`] of a checkpoint.
    pub fn restore(&mut self, images: &Tensor) {
        let n = images.size()[0].min(self.capacity as i64);
        self.images = (0..n).map(|i| images.get(i).copy()).collect();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn images(values: &[f32]) -> Tensor {
        Tensor::from_slice(values).view([values.len() as i64, 1, 1, 1])
    }

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
    }

    #[test]
    fn fills_first_then_mixes_history_about_half_the_time() {
        let mut pool = ImagePool::new(4, 7);
        // Filling: the images come back as they are.
        assert_eq!(
            values(&pool.query(&images(&[1.0, 2.0, 3.0]))),
            [1.0, 2.0, 3.0]
        );
        assert_eq!(values(&pool.query(&images(&[4.0]))), [4.0]);
        assert_eq!(pool.len(), 4);
        // Full: each returned image is either the new one or one seen before.
        let mut seen: Vec<f32> = vec![1.0, 2.0, 3.0, 4.0];
        let (mut from_history, mut total) = (0, 0);
        for step in 0..400 {
            let new: Vec<f32> = (0..2).map(|j| 100.0 + (2 * step + j) as f32).collect();
            let out = values(&pool.query(&images(&new)));
            // An image stored earlier in the same batch may come back for a later one.
            seen.extend(&new);
            for (o, n) in out.iter().zip(&new) {
                if o != n {
                    assert!(seen.contains(o), "{o} was never given to the pool");
                    from_history += 1;
                }
                total += 1;
            }
            assert_eq!(pool.len(), 4);
        }
        let share = from_history as f64 / total as f64;
        assert!((share - 0.5).abs() < 0.06, "history share {share}");
    }

    #[test]
    fn zero_capacity_passes_through_and_outputs_are_detached() {
        let mut pool = ImagePool::new(0, 1);
        let x = Tensor::ones([2, 3, 4, 4], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let y = pool.query(&x);
        assert!(!y.requires_grad());
        assert_eq!(y.size(), x.size());
    }

    #[test]
    fn contents_restore_the_pool() {
        let mut pool = ImagePool::new(3, 2);
        let _ = pool.query(&images(&[1.0, 2.0, 3.0]));
        let mut other = ImagePool::new(3, 2);
        other.restore(&pool.contents().unwrap());
        assert_eq!(values(&other.contents().unwrap()), [1.0, 2.0, 3.0]);
    }
}
