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
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::EnvConfig;
use watchlearn_sim::geometry::DepthNoiseModel;
use watchlearn_sim::place::PlaceTaskConfig;
use watchlearn_sim::pour::PourTaskConfig;
use watchlearn_sim::task::{TaskKind, TasksConfig};
use watchlearn_translate::CycleGanConfig;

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
    /// The person segmenter of the robot-overlay translator.
    pub segment: watchlearn_keypoints::segment::SegmentConfig,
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
    pub run: crate::pipeline::RunConfig,
}

/// What a caller lays over the files: a config file and the `[runtime]` keys every command
/// can set (the command line's global flags).
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// A TOML file laid over the defaults (or over a profile).
    pub config: Option<std::path::PathBuf>,
    pub device: Option<watchlearn_nn::DeviceSpec>,
    pub threads: Option<usize>,
    pub seed: Option<u64>,
}

impl Config {
    /// Defaults, overlaid by the overrides' config file (if any), overlaid by their keys.
    pub fn effective(global: &Overrides) -> anyhow::Result<Self> {
        let config = match &global.config {
            Some(path) => Self::load(path)?,
            None => Self::default(),
        };
        Ok(config.with_flags(global))
    }

    /// The overrides' keys over the `[runtime]` section.
    fn with_flags(mut self, global: &Overrides) -> Self {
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

    /// A base file (a `run` profile) with the overrides' config file laid over it key by key (tables
    /// merge, other values replace), then the flags; returns the config and its TOML.
    pub fn layered(base_name: &str, base: &str, global: &Overrides) -> anyhow::Result<Self> {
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
            let message = e.message().trim();
            // Keys that earlier versions had: say what took their place.
            let replaced = ["keypoint_init", "translate_init"]
                .iter()
                .any(|key| message.contains(&format!("unknown field `{key}`")));
            let hint = if replaced {
                "; [run] keypoint_init and translate_init were replaced by \
                 modules = [\"NAME\", …], task modules (docs/modules.md)"
            } else {
                ""
            };
            anyhow::anyhow!("{}{message}{hint}", location.unwrap_or_default())
        })
    }

    pub fn tasks(&self) -> TasksConfig {
        TasksConfig {
            place: self.place.clone(),
            pour: self.pour.clone(),
        }
    }

    /// The simulated environment of `task` in `embodiment` as this config describes it.
    pub fn env(&self, task: TaskKind, embodiment: Embodiment) -> EnvConfig {
        EnvConfig {
            task,
            embodiment,
            tasks: self.tasks(),
            cameras: self.cameras.clone(),
            depth_noise: self.depth_noise.clone(),
            variety: false,
            appearance: None,
        }
    }

    /// [`Config::env`] with a command's rendering choices laid over it.
    pub fn render_env(
        &self,
        task: TaskKind,
        embodiment: Embodiment,
        render: &RenderOptions,
    ) -> EnvConfig {
        let mut env = self.env(task, embodiment);
        if let Some(size) = render.size {
            env.cameras.size = size;
        }
        env.cameras.jitter.enabled |= render.camera_jitter;
        if render.no_depth_noise {
            env.depth_noise.enabled = false;
        }
        env.variety = render.variety;
        env.appearance = render.appearance;
        env
    }

    /// libtorch intra-op threads: `[runtime] threads`, or one per core when 0.
    pub fn threads(&self) -> usize {
        match self.runtime.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config types serialise to TOML")
    }
}

/// Rendering choices of the commands that produce images, over `[cameras]`/`[depth_noise]`.
#[derive(Debug, Clone, Default)]
pub struct RenderOptions {
    /// Square image size in pixels (instead of `[cameras] size`).
    pub size: Option<u32>,
    /// Perturb the camera poses per episode as if set up by eye.
    pub camera_jitter: bool,
    /// Exact depth (quantised to 1 mm) instead of the D435 noise model.
    pub no_depth_noise: bool,
    /// Random scene styles: backgrounds, colours, lighting, skin, distractors.
    pub variety: bool,
    /// The person's look (a named or given appearance, or `random` per episode).
    pub appearance: Option<watchlearn_sim::embodiment::AppearanceChoice>,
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
        let global = Overrides {
            seed: Some(5),
            config: Some(overlay),
            ..Overrides::default()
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
        for (name, text) in crate::pipeline::PROFILES {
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

    #[test]
    fn a_key_of_an_earlier_version_says_what_replaced_it() {
        let err = Config::parse("[run]\nkeypoint_init = \"models/keypoints-small-64\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("line 2, column 1: unknown field `keypoint_init`"),
            "{err}"
        );
        assert!(err.contains("replaced by modules = [\"NAME\", …]"), "{err}");
    }
}
