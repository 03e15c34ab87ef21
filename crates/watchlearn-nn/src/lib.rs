//! Shared libtorch (`tch`) building blocks for every learning stage of watchlearn.
//!
//! Owns: compute-device selection, runtime setup (threads, seeds), the libtorch/CUDA report,
//! numerical gradient checks and the learning-stack smoke check. Later: EfficientNet/MBConv,
//! init, checkpoints and training-loop helpers. Must not know about tasks, files of episodes,
//! physics or rendering: stages build on this crate, never the other way round.

pub mod device;
pub mod efficientnet;
pub mod gradcheck;
pub mod runtime;
pub mod smoke;

pub use device::{DeviceError, DeviceSpec};
pub use runtime::{LibtorchInfo, Runtime, RuntimeConfig};
