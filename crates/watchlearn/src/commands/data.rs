//! `watchlearn data check`: what is wrong with an episode or dataset, if anything.

use std::fmt::Write as _;
use std::path::Path;

use watchlearn_data::check::{Severity, check};

pub fn check_command(dir: &Path, json: bool) -> anyhow::Result<()> {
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
    if json {
        crate::output::println(&serde_json::to_string_pretty(&results)?)?;
    } else {
        let mut s = String::new();
        for r in &results {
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
                    s,
                    "{}: {} frames at {} fps; {}",
                    r.dir.display(),
                    r.frames,
                    r.fps,
                    cams.join("; ")
                )?;
            }
            for f in &r.findings {
                let level = match f.severity {
                    Severity::Error => "error",
                    Severity::Warning => "warning",
                };
                writeln!(s, "  {level}: {}: {}", f.path.display(), f.message)?;
            }
        }
        write!(
            s,
            "{} episode(s) checked: {errors} error(s), {warnings} warning(s)",
            results.iter().filter(|r| r.frames > 0).count()
        )?;
        crate::output::println(&s)?;
    }
    anyhow::ensure!(
        errors == 0,
        "{}: {errors} error(s) found (listed above)",
        dir.display()
    );
    Ok(())
}
