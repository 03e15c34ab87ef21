//! The folder of one training run — keypoint model, translator, BC policy or online agent —
//! and the one set of rules all four keep: a **record** file says what was run and how far it
//! got; a new run refuses a folder that already holds a record; resuming reads the record
//! back (the run's own settings win over the ones given now, except the length of training);
//! weight files are written whole (temporary file, then rename) and the record after them, so
//! the record never claims more than the weights hold; CSV logs are cut back to the rows the
//! record accounts for, so a run killed after logging an epoch but before its record does not
//! log that epoch twice.
//!
//! The file names are each kind's historical ones (`state.json`, `run.json` with `state/`,
//! `policy.json`, `online.json`), so runs and modules written by earlier versions load and
//! resume unchanged. What is *in* a record stays with the stage that owns it: this module
//! never looks inside one.
//!
//! It owns no training and no formats of weights: callers hand it closures that write them.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::io::OccupiedRunFolder;

/// Which rows of a CSV log a resumed run keeps: row index (from 0, after the header), line.
pub type KeepRow<'a> = &'a dyn Fn(usize, &str) -> bool;

/// Writes one file at the path given (a temporary one, renamed into place after).
pub type WriteFile<'a> = &'a dyn Fn(&Path) -> anyhow::Result<()>;

/// How a record's paths read. Records written before this field named the paths they were given
/// (relative to the working directory of the command that made them); newer ones name them
/// relative to the run folder, so that a run folder read on another machine, or made by a
/// service worker in its own work directory, says the same bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordPaths {
    #[default]
    WorkingDirectory,
    RunFolder,
}

/// `path` as a record of the run in `run` names it (`RecordPaths::RunFolder`): relative to
/// the run folder where the two share a folder below the root (the demonstrations beside a
/// run, a module in the same checkout), else absolute (`/data/…` from `/home/…/runs/…`), so
/// that moving the run folder with its neighbours keeps it whole and a far path stays put.
pub fn path_for_record(run: &Path, path: &Path) -> anyhow::Result<PathBuf> {
    let absolute = |p: &Path| {
        std::path::absolute(p)
            .map(|a| lexically_normal(&a))
            .with_context(|| format!("{}: no absolute form", p.display()))
    };
    let (run, path) = (absolute(run)?, absolute(path)?);
    fn below_root(p: &Path) -> Option<std::path::Component<'_>> {
        p.components()
            .find(|c| matches!(c, std::path::Component::Normal(_)))
    }
    if below_root(&run) != below_root(&path) || below_root(&path).is_none() {
        return Ok(path);
    }
    // Both absolute and normal, so a relative path always exists; the fallback keeps this
    // total.
    Ok(pathdiff::diff_paths(&path, &run).unwrap_or(path))
}

/// A path a record of the run in `run` names, as a path to open now.
pub fn path_from_record(run: &Path, paths: RecordPaths, recorded: &Path) -> PathBuf {
    match paths {
        RecordPaths::WorkingDirectory => recorded.to_path_buf(),
        RecordPaths::RunFolder => lexically_normal(&run.join(recorded)),
    }
}

/// `path` with each `..` taking back a name before it and `.` left out. Lexical on purpose
/// (`std` has no such function, and `canonicalize` would resolve links and need the path to
/// exist): it undoes `path_for_record`, which is lexical too.
fn lexically_normal(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            // `/..` is `/`.
            Component::ParentDir if out.has_root() => {}
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// One kind of run folder: its record file and how errors name it.
#[derive(Debug)]
pub struct RunKind {
    /// The record file, relative to the run folder.
    pub record: &'static str,
    /// What a folder with a record holds, for refusing to start a new run over it.
    pub holds: &'static str,
    /// The kind of run, for errors: "a {noun}".
    pub noun: &'static str,
    /// The command that makes such a run, for errors when something else is given.
    pub command: &'static str,
}

/// `keypoints train`: `state.json`, `checkpoint.safetensors`, `optimizer.safetensors`,
/// `metrics.csv`.
pub const KEYPOINT_RUN: RunKind = RunKind {
    record: "state.json",
    holds: "a trained model",
    noun: "keypoint run",
    command: "keypoints train",
};

/// `translate train`: `run.json` (written once), `checkpoints/`, `state/` (the training state
/// with its epoch count, replaced whole), `losses.csv`.
pub const TRANSLATION_RUN: RunKind = RunKind {
    record: "run.json",
    holds: "a translation run",
    noun: "translation run",
    command: "translate train",
};

/// `bc train`: `policy.json`, `policy.safetensors`, `optimizer.safetensors`, `losses.csv`.
pub const BC_RUN: RunKind = RunKind {
    record: "policy.json",
    holds: "a policy",
    noun: "BC run",
    command: "bc train",
};

/// `sqil train` / `raq train`: `online.json`, `state/`, `best/`, `episodes.csv`, …
pub const ONLINE_RUN: RunKind = RunKind {
    record: "online.json",
    holds: "a run",
    noun: "online run",
    command: "sqil train` or `raq train",
};

/// An open run folder.
#[derive(Debug, Clone)]
pub struct RunFolder {
    dir: PathBuf,
    kind: &'static RunKind,
}

impl RunFolder {
    /// Whether `dir` holds a run of `kind` (its record is there).
    pub fn holds_run(dir: &Path, kind: &'static RunKind) -> bool {
        dir.join(kind.record).is_file()
    }

    /// A new run in `dir`; refused when `dir` already holds one. The folder is created with
    /// the first file saved, so a run that fails before that (bad data) leaves nothing.
    pub fn start(dir: &Path, kind: &'static RunKind) -> anyhow::Result<Self> {
        if Self::holds_run(dir, kind) {
            return Err(OccupiedRunFolder {
                dir: dir.to_path_buf(),
                holds: kind.holds,
            }
            .into());
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            kind,
        })
    }

    /// The run in `dir`, to continue or amend: its folder and its record.
    pub fn existing<R: DeserializeOwned>(
        dir: &Path,
        kind: &'static RunKind,
    ) -> anyhow::Result<(Self, R)> {
        if !Self::holds_run(dir, kind) {
            anyhow::bail!(
                "{} holds no {} (no {})",
                dir.display(),
                kind.noun,
                kind.record
            );
        }
        let record = Self::read(dir, kind)?;
        Ok((
            Self {
                dir: dir.to_path_buf(),
                kind,
            },
            record,
        ))
    }

    /// [`Self::existing`] when `resume`, else [`Self::start`] (and no record).
    pub fn open<R: DeserializeOwned>(
        dir: &Path,
        kind: &'static RunKind,
        resume: bool,
    ) -> anyhow::Result<(Self, Option<R>)> {
        if resume {
            let (folder, record) = Self::existing(dir, kind).context("cannot resume")?;
            Ok((folder, Some(record)))
        } else {
            Ok((Self::start(dir, kind)?, None))
        }
    }

    /// The record of the run in `dir`, to load what it trained (not to continue it).
    pub fn read<R: DeserializeOwned>(dir: &Path, kind: &'static RunKind) -> anyhow::Result<R> {
        let path = dir.join(kind.record);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {} (expected a `{}` run)",
                path.display(),
                kind.command
            )
        })?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not a {} record", path.display(), kind.noun))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// A file of the run.
    pub fn file(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// A sub-folder of the run, created if missing.
    pub fn sub_dir(&self, name: &str) -> anyhow::Result<PathBuf> {
        let dir = self.file(name);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(dir)
    }

    fn create(&self) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("cannot create {}", self.dir.display()))
    }

    pub fn record_path(&self) -> PathBuf {
        self.file(self.kind.record)
    }

    /// Writes the record, whole. Call it after the weights it accounts for are saved.
    pub fn save_record(&self, record: &impl Serialize) -> anyhow::Result<()> {
        self.create()?;
        crate::io::write_json(&self.record_path(), record)
    }

    /// Several files of the same step (weights and optimiser moments): every one is written
    /// to a temporary file first and only then are they renamed into place, so a failed
    /// write leaves the previous step's files untouched. The record, saved after, says which
    /// step they are.
    pub fn save_files(&self, files: &[(&str, WriteFile)]) -> anyhow::Result<()> {
        self.create()?;
        let mut written = Vec::with_capacity(files.len());
        for (name, write) in files {
            // Same extension as the target: libtorch picks the file format from it.
            let temp = self.file(&format!(".partial-{name}"));
            write(&temp).with_context(|| format!("cannot write {}", temp.display()))?;
            written.push((temp, self.file(name)));
        }
        for (temp, path) in written {
            std::fs::rename(&temp, &path)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }

    /// Replaces the sub-folder `name` by what `fill` writes into a fresh one (see
    /// [`crate::io::replace_dir`]).
    pub fn save_dir(
        &self,
        name: &str,
        fill: impl FnOnce(&Path) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        self.create()?;
        crate::io::replace_dir(&self.file(name), fill)
    }

    /// The sub-folder `name` as last saved by [`Self::save_dir`] (holding `marker`, a file
    /// every complete one has): if a kill came between the two renames of a replace, the
    /// previous complete folder is still there as `<name>.old`. None when neither is.
    pub fn saved_dir(&self, name: &str, marker: &str) -> Option<PathBuf> {
        saved_dir(&self.dir, name, marker)
    }

    /// The CSV log `name` with `header`: a fresh run writes the header; a resumed one keeps
    /// the header and the rows `keep` accepts (row index from 0, the line), dropping what was
    /// logged after the record's last save. A resumed run that has no log yet starts one.
    pub fn log(
        &self,
        name: &str,
        header: &str,
        resumed: Option<KeepRow>,
    ) -> anyhow::Result<CsvLog> {
        self.create()?;
        let log = CsvLog {
            path: self.file(name),
        };
        match resumed {
            Some(keep) if log.path.is_file() => log.keep(keep)?,
            _ => crate::io::write_text(&log.path, &format!("{header}\n"))?,
        }
        Ok(log)
    }
}

/// [`RunFolder::saved_dir`] of a run folder given by path (a module's translator, read only).
pub fn saved_dir(run: &Path, name: &str, marker: &str) -> Option<PathBuf> {
    let current = run.join(name);
    let old = run.join(format!("{name}.old"));
    if current.join(marker).is_file() {
        Some(current)
    } else if old.join(marker).is_file() {
        Some(old)
    } else {
        None
    }
}

/// A CSV log of a run: a header and one row per epoch, episode or evaluation.
#[derive(Debug, Clone)]
pub struct CsvLog {
    path: PathBuf,
}

impl CsvLog {
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one row (without its newline).
    pub fn append(&self, row: &str) -> anyhow::Result<()> {
        let mut file = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.path)
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        writeln!(file, "{row}").with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Keeps the header and the rows `keep` accepts.
    fn keep(&self, keep: KeepRow) -> anyhow::Result<()> {
        let text = std::fs::read_to_string(&self.path)
            .with_context(|| format!("cannot read {}", self.path.display()))?;
        let mut lines = text.lines();
        let mut kept: Vec<&str> = lines.next().into_iter().collect();
        kept.extend(
            lines
                .filter(|l| !l.is_empty())
                .enumerate()
                .filter(|(i, l)| keep(*i, l))
                .map(|(_, l)| l),
        );
        crate::io::write_text(&self.path, &(kept.join("\n") + "\n"))
    }
}

/// For [`RunFolder::log`]: keeps the first `n` rows.
pub fn first_rows(n: usize) -> impl Fn(usize, &str) -> bool {
    move |i, _| i < n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Record {
        epochs_done: usize,
    }

    #[test]
    fn a_new_run_refuses_a_used_folder_and_a_resumed_one_reads_its_record() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let err = RunFolder::open::<Record>(&run, &BC_RUN, true).unwrap_err();
        assert_eq!(
            format!("{err:#}"),
            format!(
                "cannot resume: {} holds no BC run (no policy.json)",
                run.display()
            )
        );
        let folder = RunFolder::start(&run, &BC_RUN).unwrap();
        folder.save_record(&Record { epochs_done: 3 }).unwrap();
        let err = RunFolder::start(&run, &BC_RUN).unwrap_err();
        assert!(err.downcast_ref::<OccupiedRunFolder>().is_some(), "{err}");
        let (_, record) = RunFolder::open::<Record>(&run, &BC_RUN, true).unwrap();
        assert_eq!(record, Some(Record { epochs_done: 3 }));
        // Another kind's folder is not this kind's run.
        let err = RunFolder::read::<Record>(&run, &KEYPOINT_RUN).unwrap_err();
        assert!(
            format!("{err:#}").contains("expected a `keypoints train` run"),
            "{err:#}"
        );
        std::fs::write(run.join("policy.json"), "{\"epochs\": 1}").unwrap();
        let err = RunFolder::read::<Record>(&run, &BC_RUN).unwrap_err();
        assert!(
            format!("{err:#}").contains("policy.json: not a BC run record"),
            "{err:#}"
        );
    }

    #[test]
    fn files_of_one_step_are_renamed_only_after_all_are_written() {
        let dir = tempfile::tempdir().unwrap();
        let folder = RunFolder::start(dir.path(), &KEYPOINT_RUN).unwrap();
        let write = |text: &'static str| move |p: &Path| Ok(std::fs::write(p, text)?);
        let (old_a, old_b) = (write("a1"), write("b1"));
        folder
            .save_files(&[("a.bin", &old_a), ("b.bin", &old_b)])
            .unwrap();
        let new_a = write("a2");
        let fails = |_: &Path| -> anyhow::Result<()> { anyhow::bail!("disk full") };
        assert!(
            folder
                .save_files(&[("a.bin", &new_a), ("b.bin", &fails)])
                .is_err()
        );
        let read = |n: &str| std::fs::read_to_string(folder.file(n)).unwrap();
        assert_eq!((read("a.bin"), read("b.bin")), ("a1".into(), "b1".into()));
    }

    #[test]
    fn a_resumed_log_drops_the_rows_logged_after_the_last_record() {
        let dir = tempfile::tempdir().unwrap();
        let folder = RunFolder::start(dir.path(), &TRANSLATION_RUN).unwrap();
        let log = folder.log("losses.csv", "epoch,loss", None).unwrap();
        for row in ["1,0.5", "2,0.4", "3,0.3"] {
            log.append(row).unwrap();
        }
        // The record says two epochs are done: the third is trained (and logged) again.
        let log = folder
            .log("losses.csv", "epoch,loss", Some(&first_rows(2)))
            .unwrap();
        log.append("3,0.31").unwrap();
        assert_eq!(
            std::fs::read_to_string(log.path()).unwrap(),
            "epoch,loss\n1,0.5\n2,0.4\n3,0.31\n"
        );
        // A resumed run without a log starts one.
        let log = folder
            .log("other.csv", "epoch,loss", Some(&first_rows(2)))
            .unwrap();
        assert_eq!(std::fs::read_to_string(log.path()).unwrap(), "epoch,loss\n");
    }

    #[test]
    fn a_saved_folder_is_found_also_when_a_kill_left_only_its_old_copy() {
        let dir = tempfile::tempdir().unwrap();
        let folder = RunFolder::start(dir.path(), &ONLINE_RUN).unwrap();
        assert_eq!(folder.saved_dir("state", "progress.json"), None);
        folder
            .save_dir("state", |d| {
                Ok(std::fs::write(d.join("progress.json"), "1")?)
            })
            .unwrap();
        assert_eq!(
            folder.saved_dir("state", "progress.json"),
            Some(folder.file("state"))
        );
        // Killed between "state → state.old" and "state.partial → state".
        std::fs::rename(folder.file("state"), folder.file("state.old")).unwrap();
        assert_eq!(
            folder.saved_dir("state", "progress.json"),
            Some(folder.file("state.old"))
        );
    }

    #[test]
    fn recorded_paths_read_back_from_anywhere_the_run_folder_goes() {
        let run = Path::new("/work/jobs/7/policy");
        let demos = Path::new("/work/jobs/7/demos");
        let recorded = path_for_record(run, demos).unwrap();
        assert_eq!(recorded, Path::new("../demos"));
        assert_eq!(
            path_from_record(run, RecordPaths::RunFolder, &recorded),
            demos
        );
        // The same run folder elsewhere names its neighbour there.
        assert_eq!(
            path_from_record(
                Path::new("/other/policy"),
                RecordPaths::RunFolder,
                &recorded
            ),
            Path::new("/other/demos")
        );
        // A relative run folder: relative to where the command runs, both ways.
        let recorded = path_for_record(Path::new("runs/a/bc"), Path::new("runs/a/demos")).unwrap();
        assert_eq!(recorded, Path::new("../demos"));
        assert_eq!(
            path_from_record(Path::new("runs/a/bc"), RecordPaths::RunFolder, &recorded),
            Path::new("runs/a/demos")
        );
        // `..` in what was given, and a path far from the run: absolute.
        assert_eq!(
            path_for_record(Path::new("/w/a/../runs/bc"), Path::new("/w/demos")).unwrap(),
            Path::new("../../demos")
        );
        assert_eq!(
            path_for_record(run, Path::new("/data/x/../demos")).unwrap(),
            Path::new("/data/demos")
        );
        // Records from before keep their paths as they were given.
        assert_eq!(
            path_from_record(run, RecordPaths::WorkingDirectory, Path::new("runs/demos")),
            Path::new("runs/demos")
        );
        let old: RecordPaths = serde_json::from_str::<Option<RecordPaths>>("null")
            .unwrap()
            .unwrap_or_default();
        assert_eq!(old, RecordPaths::WorkingDirectory);
    }
}
