//! Policies learnt from demonstrations (paper §2.3–2.4): behaviour cloning with an
//! EfficientNet encoder per camera view (Fig. 8); the blind-replay floor every visual policy
//! must beat. SAC-AE, SQIL and RAQ are to follow here.
//!
//! Owns the networks, action normalisation, augmentation and training loops. Must not read
//! files, step the simulator or write reports: the CLI hands it tensors (images N×3×H×W in
//! [0, 1] per view, actions N×A) and evaluation drives the environments.

pub mod augment;
pub mod bc;
pub mod normalise;
pub mod replay;

pub use bc::{BcConfig, BcPolicy};
pub use normalise::ActionNormaliser;
pub use replay::BlindReplay;
