//! What is wrong with an episode or dataset, if anything.

use std::path::{Path, PathBuf};

use watchlearn_data::check::{EpisodeCheck, Severity, check};

/// The findings of [`check_dir`] over an episode or a dataset.
#[derive(Debug, Clone)]
pub struct CheckReport {
    pub dir: PathBuf,
    pub results: Vec<EpisodeCheck>,
    pub errors: usize,
    pub warnings: usize,
}

/// Checks `dir` (an episode or a folder of episodes); findings are in the report, not errors.
pub fn check_dir(dir: &Path) -> anyhow::Result<CheckReport> {
    let results = check(dir)?;
    let errors: usize = results
        .iter()
        .flat_map(|r| &r.findings)
        .filter(|f| f.severity == Severity::Error)
        .count();
    let warnings: usize = results
        .iter()
        .flat_map(|r| &r.findings)
        .filter(|f| f.severity == Severity::Warning)
        .count();
    Ok(CheckReport {
        dir: dir.to_path_buf(),
        results,
        errors,
        warnings,
    })
}

impl CheckReport {
    /// An error when anything is wrong, naming the folder.
    pub fn ensure_clean(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.errors == 0,
            "{}: {} error(s) found (listed above)",
            self.dir.display(),
            self.errors
        );
        Ok(())
    }
}

impl std::fmt::Display for CheckReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (results, errors, warnings) = (&self.results, self.errors, self.warnings);
        for r in results {
            if r.frames > 0 || r.findings.is_empty() {
                let cams: Vec<String> = r
                    .cameras
                    .iter()
                    .map(|c| {
                        format!(
                            "{} {}×{} depth {:.0} % valid",
                            c.name,
                            c.width,
                            c.height,
                            c.valid_depth * 100.0
                        )
                    })
                    .collect();
                writeln!(
                    f,
                    "{}: {} frames at {} fps; {}",
                    r.dir.display(),
                    r.frames,
                    r.fps,
                    cams.join("; ")
                )?;
            }
            for finding in &r.findings {
                let level = match finding.severity {
                    Severity::Error => "error",
                    Severity::Warning => "warning",
                };
                writeln!(
                    f,
                    "  {level}: {}: {}",
                    finding.path.display(),
                    finding.message
                )?;
            }
        }
        write!(
            f,
            "{} episode(s) checked: {errors} error(s), {warnings} warning(s)",
            results.iter().filter(|r| r.frames > 0).count()
        )?;
        Ok(())
    }
}
