//! Command results go to stdout through here: a closed pipe (`watchlearn … | head`) ends the
//! command quietly instead of panicking inside `println!`.

use std::io::Write;

pub fn print(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    Ok(())
}

pub fn println(text: &str) -> anyhow::Result<()> {
    print(&format!("{text}\n"))
}

/// An error on one line, in the command line's words: `{:#}` joins the context chain
/// ("reading cfg.toml: unknown field"); a run folder that is already taken names the flags
/// that choose between resuming it and starting elsewhere.
pub fn error_line(err: &anyhow::Error) -> String {
    let line = format!("{err:#}");
    let taken = err
        .chain()
        .find_map(|e| e.downcast_ref::<watchlearn_pipeline::io::OccupiedRunFolder>());
    match taken {
        Some(taken) => line.replace(
            &taken.to_string(),
            &format!(
                "{}: already holds {}; use --resume or another --out",
                taken.dir.display(),
                taken.holds
            ),
        ),
        None => line,
    }
}

/// Whether an error is stdout's reader going away, which is not a failure of the command.
pub fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// A command's result: `json` prints `value` as JSON, otherwise `text` (one trailing newline).
pub fn show(
    text: &(impl std::fmt::Display + ?Sized),
    value: &impl serde::Serialize,
    json: bool,
) -> anyhow::Result<()> {
    if json {
        println(&serde_json::to_string_pretty(value)?)
    } else {
        println(&text.to_string())
    }
}
