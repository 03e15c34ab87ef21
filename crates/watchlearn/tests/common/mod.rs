//! Helpers shared by the CLI test binaries (each uses a subset).
#![allow(dead_code)]

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

/// Runs the built binary with `args`, ignoring any WATCHLEARN_CONFIG of the caller.
pub fn watchlearn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_watchlearn"))
        .args(args)
        .env_remove("WATCHLEARN_CONFIG")
        .output()
        .unwrap()
}

/// Stderr, asserted to be exactly one line and not a panic.
pub fn stderr_line(out: &Output) -> String {
    let text = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(
        text.lines().count(),
        1,
        "expected one line on stderr, got:\n{text}"
    );
    assert!(!text.contains("panicked"), "{text}");
    text
}

/// Stdout of a run that must have succeeded (else its stderr in the failure).
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `demos record` of `episodes` episodes of `task` by `embodiment` at `size`², into `out`;
/// `extra` adds options. Asserted to succeed.
pub fn record_demos(
    out: &Path,
    task: &str,
    embodiment: &str,
    episodes: usize,
    size: u32,
    extra: &[&str],
) -> String {
    let (episodes, size) = (episodes.to_string(), size.to_string());
    let mut args = vec![
        "-q",
        "demos",
        "record",
        "--task",
        task,
        "--embodiment",
        embodiment,
        "--episodes",
        &episodes,
        "--size",
        &size,
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    ok(&watchlearn(&args))
}

/// Copies the folder `from` to `to`, recursively.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// Starts `command` (a server: `serve`, `label`) and waits up to `limit` for its first line on
/// stdout, `listening on http://ADDR`; returns the child and that address.
pub fn spawn_listening(command: &mut Command, limit: Duration) -> (Child, String) {
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the server starts");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send(line);
        }
    });
    let line = rx
        .recv_timeout(limit)
        .expect("the server prints where it listens (its error is above)");
    let base = line
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();
    (child, base)
}

/// A port free on 127.0.0.1 just now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}
