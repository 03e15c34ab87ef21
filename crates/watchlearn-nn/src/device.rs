//! Which compute device to run on, as a user writes it (`auto`, `cpu`, `cuda`, `cuda:N`), and
//! its resolution to a `tch::Device` with an error that says why a request cannot be met.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A device request. `Auto` picks CUDA device 0 when libtorch sees one, else the CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceSpec {
    #[default]
    Auto,
    Cpu,
    Cuda(usize),
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DeviceError {
    #[error("unknown device '{0}': expected auto, cpu, cuda or cuda:N")]
    Unknown(String),
    #[error(
        "device {requested} requested but CUDA is not available ({reason}); use --device cpu or auto"
    )]
    CudaUnavailable {
        requested: DeviceSpec,
        reason: String,
    },
    #[error("device {requested} requested but only {count} CUDA device(s) are visible")]
    CudaIndexOutOfRange { requested: DeviceSpec, count: usize },
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Auto => f.write_str("auto"),
            DeviceSpec::Cpu => f.write_str("cpu"),
            DeviceSpec::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl FromStr for DeviceSpec {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let lower = s.trim().to_ascii_lowercase();
        match lower.as_str() {
            "auto" => Ok(DeviceSpec::Auto),
            "cpu" => Ok(DeviceSpec::Cpu),
            "cuda" | "gpu" => Ok(DeviceSpec::Cuda(0)),
            other => other
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(DeviceSpec::Cuda)
                .ok_or_else(|| DeviceError::Unknown(s.to_string())),
        }
    }
}

impl Serialize for DeviceSpec {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for DeviceSpec {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let s = String::deserialize(deserializer)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

impl DeviceSpec {
    /// Resolves the request against what libtorch can see on this machine.
    pub fn resolve(self) -> Result<tch::Device, DeviceError> {
        let count = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
        self.resolve_with(count, crate::runtime::libtorch_has_cuda())
    }

    /// Resolution given the visible CUDA device count and whether libtorch was built with CUDA;
    /// split out so the decision is testable on machines without a GPU.
    pub fn resolve_with(
        self,
        cuda_devices: usize,
        libtorch_has_cuda: bool,
    ) -> Result<tch::Device, DeviceError> {
        match self {
            DeviceSpec::Cpu => Ok(tch::Device::Cpu),
            DeviceSpec::Auto if cuda_devices > 0 => Ok(tch::Device::Cuda(0)),
            DeviceSpec::Auto => Ok(tch::Device::Cpu),
            DeviceSpec::Cuda(_) if cuda_devices == 0 => Err(DeviceError::CudaUnavailable {
                requested: self,
                reason: if libtorch_has_cuda {
                    "libtorch has CUDA support but finds no GPU or driver".into()
                } else {
                    "this libtorch was built without CUDA".into()
                },
            }),
            DeviceSpec::Cuda(i) if i >= cuda_devices => Err(DeviceError::CudaIndexOutOfRange {
                requested: self,
                count: cuda_devices,
            }),
            DeviceSpec::Cuda(i) => Ok(tch::Device::Cuda(i)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_documented_form_and_round_trips() {
        for (text, spec) in [
            ("auto", DeviceSpec::Auto),
            ("cpu", DeviceSpec::Cpu),
            ("CUDA", DeviceSpec::Cuda(0)),
            ("cuda:3", DeviceSpec::Cuda(3)),
        ] {
            let parsed: DeviceSpec = text.parse().unwrap();
            assert_eq!(parsed, spec);
            assert_eq!(parsed.to_string().parse::<DeviceSpec>().unwrap(), spec);
        }
        for bad in ["", "tpu", "cuda:", "cuda:-1", "cuda:x"] {
            assert!(
                bad.parse::<DeviceSpec>().is_err(),
                "{bad:?} should not parse"
            );
        }
    }

    #[test]
    fn cuda_request_without_gpu_is_an_error_and_auto_falls_back_to_cpu() {
        assert_eq!(DeviceSpec::Auto.resolve_with(0, true), Ok(tch::Device::Cpu));
        assert_eq!(
            DeviceSpec::Auto.resolve_with(2, true),
            Ok(tch::Device::Cuda(0))
        );
        let err = DeviceSpec::Cuda(0).resolve_with(0, true).unwrap_err();
        assert!(err.to_string().contains("CUDA is not available"), "{err}");
        assert!(!err.to_string().contains('\n'));
        assert_eq!(
            DeviceSpec::Cuda(2).resolve_with(2, true),
            Err(DeviceError::CudaIndexOutOfRange {
                requested: DeviceSpec::Cuda(2),
                count: 2
            })
        );
        assert_eq!(
            DeviceSpec::Cuda(1).resolve_with(2, true),
            Ok(tch::Device::Cuda(1))
        );
    }
}
