//! BC's seeds trained side by side, each in a child process with its share of the cores. Owns
//! starting, watching and reaping those processes, and the child's side ([`run_child`]); what a
//! seed trains and how is `policy::bc_train_command`'s, unchanged. The caller says how to start
//! a child ([`ChildLauncher`]: the command line starts itself with a hidden subcommand), so this
//! crate knows no command-line grammar.
//!
//! Why processes and not threads: libtorch draws every random number (weights, data order,
//! random shift, colour jitter) from one global generator, so seeds trained in threads of one
//! process would interleave their draws and no seed's result would be reproducible. A process
//! has its own generator and thread pool. Why side by side at all: on 2 cores one BC step with
//! 2 intra-op threads takes 372 ms and with 1 thread 561 ms, and two 1-thread steps run at once
//! in 557 ms each, so two seeds side by side train 1.34× faster than one after the other
//! (`watchlearn bench bc`), and three seeds' `bc train` 1.40–1.62× (bench/bc_seeds_side_by_side.sh;
//! docs/benchmarks.md): the small convolutions of a 64² EfficientNet do not keep two cores busy.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use watchlearn_nn::{DeviceSpec, Runtime, RuntimeConfig};
use watchlearn_policy::BcConfig;

use super::policy::BcRequest;
use crate::progress::Progress;

/// How to start a child process that runs [`run_child`] on a request file: `program`, then
/// `args`, then the file's path.
#[derive(Debug, Clone)]
pub struct ChildLauncher {
    pub program: PathBuf,
    pub args: Vec<std::ffi::OsString>,
}

/// Intra-op threads per child when `jobs` seeds are to be trained with `threads` in all, or
/// `None` to train them one after the other in this process (one seed, one thread, or a GPU,
/// which one process already fills).
pub fn threads_each(jobs: usize, threads: usize, device: tch::Device) -> Option<usize> {
    (jobs >= 2 && threads >= 2 && device == tch::Device::Cpu).then(|| (threads / jobs).max(1))
}

/// One seed to train: its request (`out` already prepared: fresh, or holding the run to resume).
#[derive(Debug)]
pub struct SeedJob {
    pub seed: u64,
    pub request: BcRequest,
}

/// Everything a child trains from: the file it is started with.
#[derive(Debug, Serialize, Deserialize)]
pub struct ChildRequest {
    pub runtime: RuntimeConfig,
    pub bc: BcConfig,
    pub request: BcRequest,
}

/// The child's side: trains the seed its request file describes, silently (its log is its
/// stderr, which the parent reads when it fails).
pub fn run_child(request_file: &Path) -> anyhow::Result<()> {
    let child: ChildRequest = crate::io::read_json(request_file)?;
    let runtime = Runtime::init(&child.runtime)?;
    let summary = super::policy::bc_train_command(
        &child.bc,
        &child.request,
        &runtime,
        &crate::progress::NoProgress,
    )?;
    tracing::info!("{summary}");
    Ok(())
}

/// Set in a child's environment to its parent's process id: the child exits once that
/// process is gone (see [`exit_with_parent_if_asked`]).
const PARENT_ENV: &str = "WATCHLEARN_EXIT_WITH_PARENT";

/// In a child started by [`train`]: watches the parent and stops this process once it has
/// gone. Why: a parent killed outright (SIGKILL, a closed session) takes no children with it on
/// Linux, and a seed left training would race the re-run that resumes it in the same folder.
/// Checkpoints are written whole and renamed into place, so stopping between two of them loses
/// at most the epoch in progress. It aborts rather than exits: `exit` would run libtorch's
/// static destructors while the main thread is inside libtorch (seen: "corrupted double-linked
/// list"). (`prctl(PR_SET_PDEATHSIG)` would do this in the kernel, but needs `unsafe`, which
/// the workspace forbids.)
pub fn exit_with_parent_if_asked() {
    let Some(parent) = std::env::var(PARENT_ENV)
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
    else {
        return;
    };
    std::thread::spawn(move || {
        loop {
            // Orphans are re-parented (to init or a subreaper), so the id changes.
            if std::os::unix::process::parent_id() != parent {
                tracing::error!("the process that started this one ({parent}) has gone; stopping");
                std::process::abort();
            }
            std::thread::sleep(Duration::from_millis(500));
        }
    });
}

const CHILD_REQUEST: &str = "bc-request.json";
const CHILD_LOG: &str = "train.log";

fn child_command(
    launcher: &ChildLauncher,
    request_path: &Path,
    out: &Path,
) -> anyhow::Result<Command> {
    let log_path = out.join(CHILD_LOG);
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    let mut c = Command::new(&launcher.program);
    c.args(&launcher.args).arg(request_path);
    // The child's whole configuration is the file written for it, not the caller's.
    c.env_remove("WATCHLEARN_CONFIG")
        .env(PARENT_ENV, std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    Ok(c)
}

/// Epochs a BC run folder's record says are done (0 while there is none yet).
fn epochs_done(out: &Path) -> u64 {
    #[derive(serde::Deserialize)]
    struct Done {
        epochs_done: u64,
    }
    crate::run_folder::RunFolder::read::<Done>(out, &crate::run_folder::BC_RUN)
        .map_or(0, |d| d.epochs_done)
}

/// The last non-empty line of a child's log: its one-line error.
fn last_line(log: &Path) -> String {
    std::fs::read_to_string(log)
        .ok()
        .and_then(|t| {
            t.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(String::from)
        })
        .unwrap_or_else(|| "no output".into())
}

/// Trains every job in its own child process (started by `launcher`) with `threads` intra-op
/// threads, all at once, and waits for them; one progress bar counts their epochs. When a child
/// fails the others are stopped (their checkpoints stay, so a re-run resumes them) and the
/// error names the seed, its last log line and its log.
pub fn train(
    launcher: &ChildLauncher,
    config: &BcConfig,
    jobs: &[SeedJob],
    threads: usize,
    progress: &dyn Progress,
) -> anyhow::Result<()> {
    let mut children: Vec<(&SeedJob, Child)> = Vec::with_capacity(jobs.len());
    let stop_all = |children: &mut Vec<(&SeedJob, Child)>| {
        for (_, child) in children.iter_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    };
    for job in jobs {
        let request_path = job.request.out.join(CHILD_REQUEST);
        let child = ChildRequest {
            runtime: RuntimeConfig {
                device: DeviceSpec::Cpu,
                threads,
                seed: job.seed,
            },
            bc: config.clone(),
            request: job.request.clone(),
        };
        let spawned = crate::io::write_json(&request_path, &child)
            .and_then(|()| child_command(launcher, &request_path, &job.request.out))
            .and_then(|mut c| {
                c.spawn().with_context(|| {
                    format!(
                        "cannot start {} for BC seed {}",
                        launcher.program.display(),
                        job.seed
                    )
                })
            });
        match spawned {
            Ok(child) => children.push((job, child)),
            Err(e) => {
                stop_all(&mut children);
                return Err(e);
            }
        }
    }
    tracing::info!(
        "BC seeds {:?} side by side, {threads} thread(s) each; logs: <seed folder>/{CHILD_LOG}",
        jobs.iter().map(|j| j.seed).collect::<Vec<_>>()
    );
    let outs: Vec<PathBuf> = jobs.iter().map(|j| j.request.out.clone()).collect();
    let total = (config.epochs * jobs.len()) as u64;
    let bar = progress.bar(total, "bc seeds");
    let mut running: Vec<bool> = vec![true; children.len()];
    while running.iter().any(|&r| r) {
        for (k, (job, child)) in children.iter_mut().enumerate() {
            if !running[k] {
                continue;
            }
            let status = match child.try_wait() {
                Ok(s) => s,
                Err(e) => {
                    let seed = job.seed;
                    stop_all(&mut children);
                    return Err(e).with_context(|| format!("cannot watch BC seed {seed}"));
                }
            };
            if let Some(status) = status {
                running[k] = false;
                if !status.success() {
                    let log = job.request.out.join(CHILD_LOG);
                    let (seed, line) = (job.seed, last_line(&log));
                    stop_all(&mut children);
                    anyhow::bail!(
                        "BC seed {seed} failed ({status}): {line} (log: {})",
                        log.display()
                    );
                }
            }
        }
        bar.set_position(outs.iter().map(|o| epochs_done(o)).sum());
        std::thread::sleep(Duration::from_millis(250));
    }
    bar.finish();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_go_side_by_side_only_on_a_cpu_with_threads_to_share() {
        let cpu = tch::Device::Cpu;
        assert_eq!(threads_each(3, 2, cpu), Some(1));
        assert_eq!(threads_each(2, 2, cpu), Some(1));
        assert_eq!(threads_each(3, 16, cpu), Some(5));
        assert_eq!(threads_each(1, 16, cpu), None);
        assert_eq!(threads_each(3, 1, cpu), None);
        assert_eq!(threads_each(3, 16, tch::Device::Cuda(0)), None);
    }

    #[test]
    fn a_failing_child_is_reported_by_seed_with_its_last_log_line() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("bc-seed7");
        std::fs::create_dir_all(&out).unwrap();
        let job = SeedJob {
            seed: 7,
            request: BcRequest {
                demos: vec![dir.path().join("no-such-demos")],
                out: out.clone(),
                images: crate::policy::ImageStream::Rgb,
                actions: crate::policy::ActionStream::Truth,
                action_camera: "front".into(),
                encoder_init: None,
                resume: false,
            },
        };
        // `false` stands in for a child that fails after printing nothing.
        let launcher = ChildLauncher {
            program: "false".into(),
            args: Vec::new(),
        };
        let err = train(
            &launcher,
            &BcConfig::default(),
            &[job],
            1,
            &crate::progress::NoProgress,
        )
        .unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("BC seed 7 failed"), "{text}");
        assert!(text.contains("no output"), "{text}");
        assert!(text.contains("train.log"), "{text}");
        let written: ChildRequest = crate::io::read_json(&out.join(CHILD_REQUEST)).unwrap();
        assert_eq!(written.runtime.seed, 7);
        assert_eq!(written.request.out, out);
    }
}
