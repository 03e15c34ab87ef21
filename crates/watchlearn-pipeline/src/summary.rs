//! `summary.json` of `watchlearn run`: every number of the report, as one type that the report
//! writes and `watchlearn tables` reads, so neither looks fields up by name. Written with
//! every object's keys sorted (through `serde_json::Value`), the bytes earlier versions wrote;
//! what older summaries lack is optional.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use watchlearn_eval::CellResult;

use crate::pipeline::RunSeeds;
use crate::stages::StageSummary;
use crate::tracking::TrackingReport;
use crate::translate::Selection;

/// One `watchlearn run`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    /// "profile quick", or the config file's path.
    pub profile: String,
    pub seed: u64,
    pub device: String,
    pub threads: usize,
    pub versions: Versions,
    pub machine: Machine,
    /// Wall time of the invocation that wrote it, seconds.
    #[serde(default)]
    pub wall_s: f64,
    #[serde(default)]
    pub stages: Vec<StageSummary>,
    /// By task name.
    pub tasks: BTreeMap<String, TaskSummary>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Versions {
    pub watchlearn: String,
    pub libtorch: String,
}

/// Where it ran.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    pub memory_gib: Option<f64>,
    #[serde(default)]
    pub os: String,
    #[serde(default)]
    pub arch: String,
}

impl Machine {
    /// This machine.
    pub fn this() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|s| s.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let memory_gib = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("MemTotal:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
                .map(|kb| (kb / 1024.0 / 1024.0 * 10.0).round() / 10.0)
        });
        Self {
            cpu,
            cores: std::thread::available_parallelism().map_or(0, |n| n.get()),
            memory_gib,
            os: std::env::consts::OS.into(),
            arch: std::env::consts::ARCH.into(),
        }
    }

    /// "cpu (N cores, M GiB)".
    pub fn describe(&self) -> String {
        // As JSON writes the number (23.5, 24.0; null when unknown).
        let memory = serde_json::to_string(&self.memory_gib).unwrap_or_default();
        format!("{} ({} cores, {memory} GiB)", self.cpu, self.cores)
    }
}

/// One task of a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TaskSummary {
    /// The frames BC learnt from (`ImageStream`'s name).
    pub bc_images: String,
    /// Tracking on the demonstrations.
    pub keypoints: TrackingReport,
    /// The paper's Table 1 (hand motion recovered), where the run measured it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table1: Option<TrackingReport>,
    /// The translator checkpoint chosen, and every checkpoint's scores (CycleGAN runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation: Option<Selection>,
    /// `cyclegan` or `overlay` (summaries before the overlay: CycleGAN).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translator: Option<String>,
    /// The translated demonstrations against their paired robot frames, per camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paired_scores: Option<Vec<crate::overlay::PairedScores>>,
    /// The first seed of each data set and of the test trials.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<RunSeeds>,
    /// Success per start offset, by policy row (the report's labels).
    pub evaluation: BTreeMap<String, Vec<CellResult>>,
    #[serde(default)]
    pub bc_seeds: Vec<u64>,
    #[serde(default)]
    pub bc_kept_seed: Option<u64>,
    /// The evaluation row of the BC policy handed on (summaries before the BC ensemble name
    /// only `bc_kept_seed`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc_handed_on: Option<String>,
    /// The paper's Table 5 (SQIL and RAQ at one budget), where the run compared them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table5: Option<Vec<CellResult>>,
}

impl Summary {
    /// Reads a summary; the error names the file.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let value: serde_json::Value = crate::io::read_json(path)?;
        serde_json::from_value(value)
            .with_context(|| format!("{}: not a run summary", path.display()))
    }

    /// The summary as pretty JSON with sorted keys.
    pub fn to_json(&self) -> anyhow::Result<String> {
        Ok(serde_json::to_string_pretty(&serde_json::to_value(self)?)?)
    }
}
