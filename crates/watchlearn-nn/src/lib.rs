//! Shared libtorch (`tch`) building blocks for every learning stage of watchlearn.
//!
//! Owns: compute-device selection, runtime setup (threads, seeds), the libtorch/CUDA report,
//! numerical gradient checks, the learning-stack smoke check, the EfficientNet backbone
//! (torchvision-compatible) and an Adam whose state is saved with checkpoints. Must not know
//! about tasks, files of episodes,
//! physics or rendering: stages build on this crate, never the other way round.

pub mod device;
pub mod efficientnet;
pub mod gradcheck;
pub mod optim;
pub mod runtime;
pub mod smoke;

pub use device::{DeviceError, DeviceSpec};
pub use optim::Adam;
pub use runtime::{LibtorchInfo, Runtime, RuntimeConfig};
