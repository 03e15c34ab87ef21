//! File writes that never leave half a file or half a folder behind, and JSON in and out with
//! errors that name the file. Every stage writes through these, so a killed run finds either
//! the old complete state or the new one.

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// A stage asked to start a new run in a folder that already holds one (and not to resume
/// it): the command line adds which flags choose between the two.
#[derive(Debug)]
pub struct OccupiedRunFolder {
    pub dir: std::path::PathBuf,
    /// What is there: "a policy", "a trained model" …
    pub holds: &'static str,
}

impl std::fmt::Display for OccupiedRunFolder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: already holds {}; resume it or choose another folder",
            self.dir.display(),
            self.holds
        )
    }
}

impl std::error::Error for OccupiedRunFolder {}

/// Writes `path` by letting `write` fill a temporary sibling, then renaming it into place.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    // Same extension as the target: libtorch picks the file format from it.
    let name = path
        .file_name()
        .map_or_else(Default::default, |n| n.to_string_lossy().to_string());
    let temp = path.with_file_name(format!(".partial-{name}"));
    write(&temp)?;
    std::fs::rename(&temp, path).with_context(|| format!("cannot write {}", path.display()))
}

/// `value` as pretty JSON at `path`, atomically.
pub fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    write_atomically(path, |p| Ok(std::fs::write(p, &text)?))
}

/// `text` at `path`, atomically.
pub fn write_text(path: &Path, text: &str) -> anyhow::Result<()> {
    write_atomically(path, |p| {
        std::fs::write(p, text).with_context(|| format!("cannot write {}", p.display()))
    })
}

/// A JSON file read into `T`; the error names the file.
pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not the expected JSON", path.display()))
}

/// Replaces directory `dir` by what `fill` writes into a fresh temporary one, so that `dir`
/// is always either the old or the new complete state.
pub fn replace_dir(
    dir: &Path,
    fill: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let name = dir
        .file_name()
        .map_or_else(Default::default, |n| n.to_string_lossy().to_string());
    let temp = dir.with_file_name(format!("{name}.partial"));
    let old = dir.with_file_name(format!("{name}.old"));
    let _ = std::fs::remove_dir_all(&temp);
    std::fs::create_dir_all(&temp).with_context(|| format!("cannot create {}", temp.display()))?;
    fill(&temp)?;
    let _ = std::fs::remove_dir_all(&old);
    if dir.exists() {
        std::fs::rename(dir, &old).with_context(|| format!("cannot replace {}", dir.display()))?;
    }
    std::fs::rename(&temp, dir).with_context(|| format!("cannot write {}", dir.display()))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// Empties `dir` (creating it), for a stage that starts from nothing.
pub fn fresh_dir(dir: &Path) -> anyhow::Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot remove {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}
