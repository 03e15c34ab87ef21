//! Policies learnt from demonstrations (paper §2.3–2.4): behaviour cloning with an
//! EfficientNet encoder per camera view (Fig. 8); soft actor-critic with an image autoencoder
//! (SAC-AE) as the learner of SQIL (demonstrations rewarded 1, interactions 0) and of the RAQ
//! baseline (a success classifier with active queries); the blind-replay floor every visual
//! policy must beat.
//!
//! Owns the networks, action normalisation, augmentation, replay buffers and training loops.
//! Must not read files, step the simulator or write reports: the CLI hands it tensors (images
//! N×3×H×W in [0, 1] per view, actions N×A), and online learning reaches a task only through
//! the [`online::Environment`] trait, which the evaluation crate binds to the simulator.

pub mod augment;
pub mod bc;
pub mod buffer;
pub mod normalise;
pub mod online;
pub mod raq;
pub mod replay;
pub mod sac;

pub use bc::{BcConfig, BcPolicy};
pub use buffer::{ReplayBuffer, SqilReplay};
pub use normalise::ActionNormaliser;
pub use online::{EnvStep, Environment, FrameStack, OnlineConfig, train_online};
pub use raq::{Raq, RaqConfig};
pub use replay::BlindReplay;
pub use sac::{ObservationSpec, Sac, SacConfig};
