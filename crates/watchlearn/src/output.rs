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

/// Whether an error is stdout's reader going away, which is not a failure of the command.
pub fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// The first `n` numbers of a JSON array, two decimals, joined by `separator` (NaN where a
/// value is missing): how reports print a vector such as x / y / z.
pub fn numbers(v: &serde_json::Value, n: usize, separator: &str) -> String {
    (0..n)
        .map(|i| format!("{:.2}", v[i].as_f64().unwrap_or(f64::NAN)))
        .collect::<Vec<_>>()
        .join(separator)
}
