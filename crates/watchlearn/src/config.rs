//! The watchlearn config file: one section per pipeline stage, each a serde struct owned by
//! that stage's crate, with defaults. Unknown keys are errors, reported with file, line and
//! column on one line.

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use watchlearn_keypoints::KeypointsConfig;
use watchlearn_nn::RuntimeConfig;
use watchlearn_nn::smoke::SmokeConfig;
use watchlearn_policy::{BcConfig, OnlineConfig, RaqConfig, SacConfig};
use watchlearn_sim::cameras::CameraConfig;
use watchlearn_sim::demonstrator::HumanMotionConfig;
use watchlearn_sim::geometry::DepthNoiseModel;
use watchlearn_sim::place::PlaceTaskConfig;
use watchlearn_sim::pour::PourTaskConfig;
use watchlearn_sim::task::TasksConfig;
use watchlearn_translate::CycleGanConfig;

use crate::cli::GlobalArgs;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub runtime: RuntimeConfig,
    pub smoke: SmokeConfig,
    pub place: PlaceTaskConfig,
    pub pour: PourTaskConfig,
    pub cameras: CameraConfig,
    pub depth_noise: DepthNoiseModel,
    /// How the simulated human demonstrator moves.
    pub human: HumanMotionConfig,
    pub keypoints: KeypointsConfig,
    /// CycleGAN training (hand → robot images).
    pub translate: CycleGanConfig,
    /// Behaviour cloning.
    pub bc: BcConfig,
    /// Soft actor-critic with the image autoencoder (SQIL's and RAQ's learner).
    pub sac: SacConfig,
    /// Interaction budget, frame stacking and early stop of SQIL and RAQ.
    pub online: OnlineConfig,
    /// RAQ's success classifier and query schedule.
    pub raq: RaqConfig,
}

impl Config {
    /// Defaults, overlaid by the file named by `--config` (if any), overlaid by flags.
    pub fn effective(global: &GlobalArgs) -> anyhow::Result<Self> {
        let mut config = match &global.config {
            Some(path) => Self::load(path)?,
            None => Self::default(),
        };
        if let Some(device) = global.device {
            config.runtime.device = device;
        }
        if let Some(threads) = global.threads {
            config.runtime.threads = threads;
        }
        if let Some(seed) = global.seed {
            config.runtime.seed = seed;
        }
        Ok(config)
    }

    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        Self::parse(&text).with_context(|| format!("config {}", path.display()))
    }

    pub fn parse(text: &str) -> anyhow::Result<Self> {
        toml::from_str(text).map_err(|e| {
            let location = e.span().map(|span| {
                let before = &text[..span.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                format!("line {line}, column {column}: ")
            });
            anyhow::anyhow!("{}{}", location.unwrap_or_default(), e.message().trim())
        })
    }

    pub fn tasks(&self) -> TasksConfig {
        TasksConfig {
            place: self.place.clone(),
            pour: self.pour.clone(),
        }
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config types serialise to TOML")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn printed_defaults_parse_back_to_the_same_config() {
        let config = Config::default();
        assert_eq!(Config::parse(&config.to_toml()).unwrap(), config);
    }

    #[test]
    fn partial_file_keeps_defaults_for_the_rest() {
        let config = Config::parse("[smoke]\nsteps = 7\n").unwrap();
        assert_eq!(config.smoke.steps, 7);
        assert_eq!(config.smoke.batch_size, SmokeConfig::default().batch_size);
        assert_eq!(config.runtime, RuntimeConfig::default());
    }

    #[test]
    fn unknown_key_is_a_one_line_error_naming_field_and_line() {
        let err = Config::parse("[runtime]\nseed = 1\nthreds = 2\n")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("line 3, column 1:"), "{err}");
        assert!(err.contains("unknown field `threds`"), "{err}");
        assert!(!err.contains('\n'), "{err}");
    }

    #[test]
    fn bad_device_value_is_rejected_with_the_accepted_forms() {
        let err = Config::parse("[runtime]\ndevice = \"tpu\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown device 'tpu'"), "{err}");
    }
}
