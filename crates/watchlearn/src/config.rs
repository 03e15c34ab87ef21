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
    /// What `watchlearn run` records, trains and evaluates (the profiles set it).
    pub run: crate::commands::pipeline::RunConfig,
}

impl Config {
    /// Defaults, overlaid by the file named by `--config` (if any), overlaid by flags.
    pub fn effective(global: &GlobalArgs) -> anyhow::Result<Self> {
        let config = match &global.config {
            Some(path) => Self::load(path)?,
            None => Self::default(),
        };
        Ok(config.with_flags(global))
    }

    /// The global flags over the `[runtime]` section.
    fn with_flags(mut self, global: &GlobalArgs) -> Self {
        if let Some(device) = global.device {
            self.runtime.device = device;
        }
        if let Some(threads) = global.threads {
            self.runtime.threads = threads;
        }
        if let Some(seed) = global.seed {
            self.runtime.seed = seed;
        }
        self
    }

    /// A base file (a `run` profile) with `--config FILE` laid over it key by key (tables
    /// merge, other values replace), then the flags; returns the config and its TOML.
    pub fn layered(base_name: &str, base: &str, global: &GlobalArgs) -> anyhow::Result<Self> {
        let mut table: toml::Table = base
            .parse()
            .map_err(|e: toml::de::Error| anyhow::anyhow!("{}", e.message().trim()))
            .with_context(|| base_name.to_string())?;
        if let Some(path) = &global.config {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config {}", path.display()))?;
            // Parsed on its own first, so that its errors name its own lines.
            Self::parse(&text).with_context(|| format!("config {}", path.display()))?;
            let overlay: toml::Table = text.parse().expect("parsed above");
            merge(&mut table, overlay);
        }
        let text = toml::to_string(&table).expect("TOML tables serialise");
        let config = Self::parse(&text).with_context(|| base_name.to_string())?;
        Ok(config.with_flags(global))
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

/// Lays `overlay` over `base`: tables merge recursively, everything else is replaced.
fn merge(base: &mut toml::Table, overlay: toml::Table) {
    for (key, value) in overlay {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_file_overlays_a_profile_key_by_key() {
        let dir = tempfile::tempdir().unwrap();
        let overlay = dir.path().join("mine.toml");
        std::fs::write(&overlay, "[bc]\nepochs = 3\n[run]\ntrials = 7\n").unwrap();
        let global = GlobalArgs {
            device: None,
            threads: None,
            seed: Some(5),
            config: Some(overlay),
            verbose: 0,
            quiet: false,
        };
        let base = "[bc]\nepochs = 30\nbatch_size = 8\n[run]\nimage_size = 32\n";
        let config = Config::layered("profile test", base, &global).unwrap();
        assert_eq!(config.bc.epochs, 3);
        assert_eq!(config.bc.batch_size, 8);
        assert_eq!(config.run.image_size, 32);
        assert_eq!(config.run.trials, 7);
        assert_eq!(config.runtime.seed, 5);
    }

    #[test]
    fn the_shipped_profiles_parse() {
        for (name, text) in crate::commands::pipeline::PROFILES {
            Config::parse(text).unwrap_or_else(|e| panic!("profile {name}: {e}"));
        }
    }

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
