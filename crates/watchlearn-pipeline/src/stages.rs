//! The stage cache of `watchlearn run`: each stage is keyed by a hash of everything it reads
//! (its config, its inputs' hashes, the watchlearn version), and counts as done only once its
//! record says so. The record is written last, atomically, after the stage's outputs, so a
//! killed run never takes half-written output for finished work: on re-run an unfinished stage
//! with the same key is resumed (training stages continue from their last checkpoint), a stage
//! whose key changed is redone from scratch, and a finished one is skipped.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use crate::run_stages::StageRequest;

/// What `stages/<name>.json` says about a stage.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageRecord {
    pub stage: String,
    /// Hex SHA-256 of the stage's inputs.
    pub key: String,
    pub complete: bool,
    /// Wall time of the attempt that finished the stage, seconds.
    pub seconds: f64,
    /// Attempts that started this key (1 = ran once without interruption).
    pub attempts: u32,
    /// The inputs the key was made from, for whoever wonders why a stage re-ran.
    pub inputs: serde_json::Value,
}

/// How a stage went in this invocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Done by an earlier invocation with the same key.
    Cached,
    /// Ran from scratch.
    Ran,
    /// An interrupted earlier attempt with the same key was continued.
    Resumed,
}

/// One stage as the report shows it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageSummary {
    pub task: String,
    pub stage: String,
    pub key: String,
    pub outcome: Outcome,
    /// Wall time of the attempt that finished it (for cached stages: the earlier run's).
    pub seconds: f64,
    pub attempts: u32,
}

/// The stages of one run folder.
#[derive(Debug)]
pub struct StageCache {
    records: PathBuf,
    pub summaries: Vec<StageSummary>,
}

/// Hex SHA-256 of a value's JSON (struct fields in declaration order, maps sorted).
pub fn key_of(value: &serde_json::Value) -> String {
    let text = serde_json::to_string(value).expect("JSON values serialise");
    sha256_hex(text.as_bytes())
}

/// Hex SHA-256 of bytes (stage keys, and pre-trained modules' weights inside them).
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl StageCache {
    pub fn new(run_dir: &Path) -> anyhow::Result<Self> {
        let records = run_dir.join("stages");
        std::fs::create_dir_all(&records)
            .with_context(|| format!("cannot create {}", records.display()))?;
        Ok(Self {
            records,
            summaries: Vec::new(),
        })
    }

    fn record_path(&self, task: &str, stage: &str) -> PathBuf {
        self.records.join(format!("{task}-{stage}.json"))
    }

    fn read(&self, path: &Path) -> Option<StageRecord> {
        let text = std::fs::read_to_string(path).ok()?;
        serde_json::from_str(&text).ok()
    }

    fn write(&self, path: &Path, record: &StageRecord) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(record)?;
        crate::io::write_atomically(path, |p| Ok(std::fs::write(p, &text)?))
    }

    /// Runs `body(resume)` unless the stage is already done for these inputs; returns the
    /// stage's key, which downstream stages include in theirs. `resume` is true when an
    /// unfinished attempt with the same key exists: the body may continue its work then (it
    /// must still produce complete outputs), otherwise it starts from nothing.
    pub fn run(
        &mut self,
        task: &str,
        request: &impl StageRequest,
        body: impl FnOnce(bool) -> anyhow::Result<()>,
    ) -> anyhow::Result<String> {
        let keys = self.run_group(task, std::slice::from_ref(request), |pending| {
            body(pending[0].1)
        })?;
        Ok(keys.into_iter().next().expect("one stage, one key"))
    }

    /// Runs several stages as one piece of work (BC's seeds, trained side by side): those
    /// already done for their inputs are skipped, and `body` gets the others as
    /// `(index into stages, resume)`, once. Only when it returns are their records marked
    /// done, each with an equal share of the body's wall time, so that the report's total stays
    /// the run's time. Returns every stage's key, in order.
    pub fn run_group<R: StageRequest>(
        &mut self,
        task: &str,
        requests: &[R],
        body: impl FnOnce(&[(usize, bool)]) -> anyhow::Result<()>,
    ) -> anyhow::Result<Vec<String>> {
        let stages: Vec<(String, serde_json::Value)> = requests
            .iter()
            .map(|r| Ok((r.stage(), serde_json::to_value(r)?)))
            .collect::<anyhow::Result<_>>()?;
        let mut keys = Vec::with_capacity(stages.len());
        let mut pending: Vec<(usize, bool)> = Vec::new();
        let mut records: Vec<(PathBuf, StageRecord)> = Vec::new();
        let mut done: Vec<Option<StageSummary>> = Vec::with_capacity(stages.len());
        for (i, (stage, inputs)) in stages.iter().enumerate() {
            let inputs = serde_json::json!({
                "watchlearn": env!("CARGO_PKG_VERSION"),
                "stage": stage,
                "inputs": inputs,
            });
            let key = key_of(&inputs);
            let path = self.record_path(task, stage);
            let previous = self.read(&path).filter(|r| r.key == key);
            keys.push(key.clone());
            if let Some(finished) = previous.as_ref().filter(|r| r.complete) {
                tracing::info!(
                    "{task}: {stage}: cached ({:.0} s when it ran)",
                    finished.seconds
                );
                done.push(Some(StageSummary {
                    task: task.into(),
                    stage: stage.clone(),
                    key,
                    outcome: Outcome::Cached,
                    seconds: finished.seconds,
                    attempts: finished.attempts,
                }));
                continue;
            }
            let resume = previous.is_some();
            let record = StageRecord {
                stage: stage.clone(),
                key,
                complete: false,
                seconds: 0.0,
                attempts: previous.map_or(0, |r| r.attempts) + 1,
                inputs,
            };
            self.write(&path, &record)?;
            tracing::info!(
                "{task}: {stage}: {}",
                if resume {
                    "resuming an interrupted attempt"
                } else {
                    "running"
                }
            );
            pending.push((i, resume));
            records.push((path, record));
            done.push(None);
        }
        if !pending.is_empty() {
            let start = Instant::now();
            let names: Vec<&str> = pending.iter().map(|&(i, _)| stages[i].0.as_str()).collect();
            let what = match names.as_slice() {
                [one] => format!("{task}: stage {one}"),
                many => format!("{task}: stages {}", many.join(", ")),
            };
            body(&pending).with_context(|| what)?;
            let share = start.elapsed().as_secs_f64() / pending.len() as f64;
            for ((path, record), &(i, resume)) in records.iter_mut().zip(&pending) {
                record.complete = true;
                record.seconds = share;
                self.write(path, record)?;
                done[i] = Some(StageSummary {
                    task: task.into(),
                    stage: record.stage.clone(),
                    key: record.key.clone(),
                    outcome: if resume {
                        Outcome::Resumed
                    } else {
                        Outcome::Ran
                    },
                    seconds: share,
                    attempts: record.attempts,
                });
            }
            let together = if names.len() > 1 { " together" } else { "" };
            tracing::info!(
                "{task}: {}: done in {:.1} s{together}",
                names.join(", "),
                share * pending.len() as f64
            );
        }
        self.summaries.extend(
            done.into_iter()
                .map(|s| s.expect("every stage is cached or ran")),
        );
        Ok(keys)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stage whose only input is `n`.
    #[derive(Serialize)]
    struct Counted {
        #[serde(skip)]
        stage: String,
        n: i64,
    }

    impl StageRequest for Counted {
        fn stage(&self) -> String {
            self.stage.clone()
        }
    }

    fn counted(stage: &str, n: i64) -> Counted {
        Counted {
            stage: stage.into(),
            n,
        }
    }

    #[test]
    fn a_finished_stage_is_skipped_an_interrupted_one_resumed_a_changed_one_redone() {
        let dir = tempfile::tempdir().unwrap();
        let mut cache = StageCache::new(dir.path()).unwrap();
        let inputs = counted("demos", 1);
        // Interrupted: the body fails, the record stays incomplete.
        let err = cache
            .run("place", &inputs, |resume| {
                assert!(!resume);
                anyhow::bail!("killed")
            })
            .unwrap_err();
        assert!(format!("{err:#}").contains("killed"));
        // Same inputs again: resumed, then done.
        let mut resumed = None;
        let key = cache
            .run("place", &inputs, |resume| {
                resumed = Some(resume);
                Ok(())
            })
            .unwrap();
        assert_eq!(resumed, Some(true));
        assert_eq!(cache.summaries.last().unwrap().outcome, Outcome::Resumed);
        assert_eq!(cache.summaries.last().unwrap().attempts, 2);
        // Done: skipped, same key.
        let again = cache
            .run("place", &inputs, |_| panic!("must not run"))
            .unwrap();
        assert_eq!(again, key);
        assert_eq!(cache.summaries.last().unwrap().outcome, Outcome::Cached);
        // Changed inputs: a new key, run from scratch.
        let mut fresh = None;
        let changed = cache
            .run("place", &counted("demos", 2), |resume| {
                fresh = Some(!resume);
                Ok(())
            })
            .unwrap();
        assert_eq!(fresh, Some(true));
        assert_ne!(changed, key);
    }

    #[test]
    fn a_group_runs_only_its_unfinished_stages_and_shares_their_time() {
        let dir = tempfile::tempdir().unwrap();
        let mut cache = StageCache::new(dir.path()).unwrap();
        let stages: Vec<Counted> = (0..3)
            .map(|i| counted(&format!("bc-train-seed{i}"), i))
            .collect();
        // Seed 1 finished alone earlier; the group then fails: 0 and 2 stay unfinished.
        let key1 = cache
            .run("pour", &counted("bc-train-seed1", 1), |_| Ok(()))
            .unwrap();
        let err = cache
            .run_group("pour", &stages, |pending| {
                assert_eq!(pending, &[(0, false), (2, false)]);
                anyhow::bail!("killed")
            })
            .unwrap_err();
        assert!(format!("{err:#}").contains("bc-train-seed0, bc-train-seed2"));
        let mut seen = Vec::new();
        let keys = cache
            .run_group("pour", &stages, |pending| {
                seen = pending.to_vec();
                std::thread::sleep(std::time::Duration::from_millis(20));
                Ok(())
            })
            .unwrap();
        assert_eq!(seen, vec![(0, true), (2, true)]);
        assert_eq!(keys[1], key1);
        let last: Vec<&StageSummary> = cache.summaries.iter().rev().take(3).rev().collect();
        assert_eq!(
            last.iter().map(|s| s.outcome).collect::<Vec<_>>(),
            [Outcome::Resumed, Outcome::Cached, Outcome::Resumed]
        );
        assert_eq!(last[0].seconds, last[2].seconds);
        assert!(last[0].seconds >= 0.01);
        // All done: the body is not called, the keys are the same.
        let again = cache
            .run_group("pour", &stages, |_| panic!("must not run"))
            .unwrap();
        assert_eq!(again, keys);
    }

    #[test]
    fn keys_do_not_depend_on_map_insertion_order() {
        let a = serde_json::json!({"a": 1, "b": [1, 2]});
        let b = serde_json::json!({"b": [1, 2], "a": 1});
        assert_eq!(key_of(&a), key_of(&b));
        assert_ne!(
            key_of(&a),
            key_of(&serde_json::json!({"a": 2, "b": [1, 2]}))
        );
    }
}
