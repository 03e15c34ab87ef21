//! Process-wide libtorch setup (device, thread pool, seed) and the report of what libtorch
//! this process actually loaded. Everything that trains or infers starts from a [`Runtime`].

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::device::{DeviceError, DeviceSpec};

/// The `[runtime]` section of a watchlearn config; CLI flags override it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// `auto`, `cpu`, `cuda` or `cuda:N`.
    pub device: DeviceSpec,
    /// Intra-op threads for libtorch; 0 keeps libtorch's default (one per core).
    pub threads: usize,
    /// Root seed: every random thing (weights, data order, simulator resets) derives from it.
    pub seed: u64,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            device: DeviceSpec::Auto,
            threads: 0,
            seed: 0,
        }
    }
}

/// The resolved, applied runtime: pass it (or its device) to whatever runs a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Runtime {
    pub device: tch::Device,
    pub requested: DeviceSpec,
    pub threads: usize,
    pub seed: u64,
}

impl Runtime {
    /// Resolves the device, sizes libtorch's thread pool and seeds libtorch's generators.
    /// Fails (without side effects on the device) when the device cannot be had.
    pub fn init(config: &RuntimeConfig) -> Result<Self, DeviceError> {
        let device = config.device.resolve()?;
        if config.threads > 0 {
            tch::set_num_threads(i32::try_from(config.threads).unwrap_or(i32::MAX));
        }
        tch::manual_seed(config.seed as i64);
        if device.is_cuda() {
            tch::Cuda::manual_seed_all(config.seed);
        }
        Ok(Self {
            device,
            requested: config.device,
            threads: usize::try_from(tch::get_num_threads()).unwrap_or(0),
            seed: config.seed,
        })
    }

    /// `cpu` or `cuda:N`, the same spelling `--device` accepts.
    pub fn device_label(&self) -> String {
        match self.device {
            tch::Device::Cuda(i) => format!("cuda:{i}"),
            other => format!("{other:?}").to_ascii_lowercase(),
        }
    }
}

/// What libtorch this process runs on, for `watchlearn info` and for run reports.
#[derive(Debug, Clone, Serialize)]
pub struct LibtorchInfo {
    /// e.g. `2.11.0+cu130`, read beside the loaded `libtorch_cpu.so`.
    pub version: String,
    /// Directory of the loaded libtorch (`None` if it cannot be located).
    pub location: Option<PathBuf>,
    pub built_with_cuda: bool,
    pub cuda_runtime_version: Option<String>,
    pub cudnn_version: Option<String>,
    pub cuda_available: bool,
    pub cuda_devices: Vec<CudaDevice>,
    /// Why device names could not be read, when CUDA is available but NVML is not.
    pub cuda_device_names_error: Option<String>,
    pub intra_op_threads: usize,
    pub interop_threads: usize,
    pub mkl: bool,
    pub mkldnn: bool,
    pub openmp: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct CudaDevice {
    pub index: usize,
    pub name: String,
}

impl LibtorchInfo {
    pub fn collect() -> Self {
        let location = loaded_libtorch_dir();
        let version = location
            .as_deref()
            .and_then(version_beside)
            .unwrap_or_else(|| "unknown (libtorch_cpu.so not found in this process)".into());
        let device_count = usize::try_from(tch::Cuda::device_count()).unwrap_or(0);
        let (cuda_devices, cuda_device_names_error) = if device_count == 0 {
            (Vec::new(), None)
        } else {
            match nvml_device_names(device_count) {
                Ok(names) => (names, None),
                Err(e) => (
                    (0..device_count)
                        .map(|index| CudaDevice {
                            index,
                            name: "unknown".into(),
                        })
                        .collect(),
                    Some(e),
                ),
            }
        };
        let built_with_cuda = libtorch_has_cuda();
        Self {
            version,
            location,
            built_with_cuda,
            cuda_runtime_version: built_with_cuda
                .then(|| cuda_version_string(tch::utils::version_cudart())),
            cudnn_version: built_with_cuda
                .then(|| cudnn_version_string(tch::utils::version_cudnn())),
            cuda_available: device_count > 0,
            cuda_devices,
            cuda_device_names_error,
            intra_op_threads: usize::try_from(tch::get_num_threads()).unwrap_or(0),
            interop_threads: usize::try_from(tch::get_num_interop_threads()).unwrap_or(0),
            mkl: tch::utils::has_mkl(),
            mkldnn: tch::utils::has_mkldnn(),
            openmp: tch::utils::has_openmp(),
        }
    }
}

/// The path of a shared library mapped into this process whose path ends with `suffix`.
/// Read from `/proc/self/maps` so reports show what was loaded, not what was built against.
fn loaded_library(suffix: &str) -> Option<PathBuf> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|line| line.split_whitespace().nth(5))
        .find(|path| path.ends_with(suffix))
        .map(PathBuf::from)
}

/// Whether the loaded libtorch is a CUDA build. `at::hasCUDA()` (tch's `has_cuda`) answers
/// "is a GPU usable", not "was it built with CUDA", so we look for `libtorch_cuda.so` instead.
pub fn libtorch_has_cuda() -> bool {
    loaded_library("/libtorch_cuda.so").is_some()
}

/// The directory above the `lib/` that holds the loaded `libtorch_cpu.so`.
fn loaded_libtorch_dir() -> Option<PathBuf> {
    loaded_library("/libtorch_cpu.so")?
        .parent()?
        .parent()
        .map(PathBuf::from)
}

/// The wheel ships `version.py` (`__version__ = '2.11.0+cu130'`); standalone libtorch
/// archives ship `build-version`.
fn version_beside(dir: &std::path::Path) -> Option<String> {
    if let Ok(text) = std::fs::read_to_string(dir.join("version.py")) {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with("__version__"))?;
        return line.split(['\'', '"']).nth(1).map(str::to_string);
    }
    std::fs::read_to_string(dir.join("build-version"))
        .ok()
        .map(|v| v.trim().to_string())
}

/// CUDA encodes versions as 1000·major + 10·minor (e.g. 13000 = 13.0).
fn cuda_version_string(v: i64) -> String {
    format!("{}.{}", v / 1000, (v % 1000) / 10)
}

/// cuDNN ≥ 9 encodes versions as 10000·major + 100·minor + patch (e.g. 91900 = 9.19.0).
fn cudnn_version_string(v: i64) -> String {
    format!("{}.{}.{}", v / 10000, (v % 10000) / 100, v % 100)
}

/// Device names come from NVML (the driver's management library) because libtorch's C API,
/// as tch exposes it, has no device-property call. NVML enumerates all GPUs, so indices match
/// CUDA's only when `CUDA_VISIBLE_DEVICES` is unset — we then say so rather than guess.
fn nvml_device_names(count: usize) -> Result<Vec<CudaDevice>, String> {
    if std::env::var_os("CUDA_VISIBLE_DEVICES").is_some() {
        return Err("CUDA_VISIBLE_DEVICES is set: NVML indices may not match CUDA's".into());
    }
    let nvml = nvml_wrapper::Nvml::init().map_err(|e| format!("NVML: {e}"))?;
    (0..count)
        .map(|index| {
            let name = nvml
                .device_by_index(index as u32)
                .and_then(|d| d.name())
                .map_err(|e| format!("NVML device {index}: {e}"))?;
            Ok(CudaDevice { index, name })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_the_loaded_libtorch_of_the_project_venv() {
        let info = LibtorchInfo::collect();
        assert!(
            info.location.is_some(),
            "libtorch_cpu.so not found in /proc/self/maps"
        );
        assert!(
            info.version.starts_with("2.11.0"),
            "expected libtorch 2.11.0 (pinned torch wheel), found {}",
            info.version
        );
        assert!(info.intra_op_threads >= 1);
    }

    #[test]
    fn cuda_and_cudnn_version_codes_decode() {
        assert_eq!(cuda_version_string(13000), "13.0");
        assert_eq!(cuda_version_string(12080), "12.8");
        assert_eq!(cudnn_version_string(91900), "9.19.0");
    }
}
