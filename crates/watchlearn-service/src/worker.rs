//! Workers: each takes the oldest runnable job from the database under a lease, keeps the
//! lease alive with heartbeats (which also carry the job's progress), runs it, and ends it —
//! unless the lease was lost, in which case another worker has the job and this one drops it
//! without writing anything more. One job at a time per worker process: libtorch's thread
//! pool is per process, and a job uses all of it.

use std::sync::Arc;
use std::time::Duration;

use crate::db::{JobState, Lease, LeaseLost};
use crate::jobs::{JobContext, JobProgress, run_job};

/// How a worker behaves.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// Its name in the jobs table (`host:pid` by default).
    pub name: String,
    /// How long a lease lasts without a heartbeat; a killed worker's job is taken over this
    /// long after its last heartbeat.
    pub lease: Duration,
    /// How often an idle worker looks for work.
    pub poll: Duration,
}

impl WorkerOptions {
    pub fn new(name: String) -> Self {
        Self {
            name,
            lease: Duration::from_secs(30),
            poll: Duration::from_millis(500),
        }
    }
}

/// The default worker name: host name and process id.
pub fn default_name() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "worker".into());
    format!("{host}:{}", std::process::id())
}

/// Runs jobs until `shutdown` turns true (checked between jobs).
pub async fn run(
    ctx: JobContext,
    options: WorkerOptions,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<()> {
    let lease_ms = options.lease.as_millis() as i64;
    tracing::info!(worker = %options.name, store = %ctx.store.url(), "worker started");
    loop {
        if *shutdown.borrow() {
            return Ok(());
        }
        let claimed = match ctx.db.claim_job(&options.name, lease_ms).await {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!("cannot claim a job: {e:#}");
                None
            }
        };
        match claimed {
            Some(lease) => run_leased(&ctx, lease, options.lease).await,
            None => {
                tokio::select! {
                    _ = tokio::time::sleep(options.poll) => {}
                    _ = shutdown.changed() => {}
                }
            }
        }
    }
}

/// Whether `e` says the lease is gone (or the job was stopped because of it).
fn lease_lost(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<LeaseLost>().is_some()
            || c.downcast_ref::<watchlearn_pipeline::progress::Stopped>()
                .is_some()
    })
}

async fn run_leased(ctx: &JobContext, lease: Lease, lease_length: Duration) {
    let id = lease.job.id.clone();
    tracing::info!(job = %id, attempt = lease.job.attempts, "job leased");
    let progress = Arc::new(JobProgress::default());
    let lease_ms = lease_length.as_millis() as i64;
    let heartbeat = {
        let db = ctx.db.clone();
        let lease = lease.clone();
        let progress = progress.clone();
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(lease_length / 3).await;
                match db.heartbeat(&lease, lease_ms, &progress.snapshot()).await {
                    Ok(()) => {}
                    Err(e) if lease_lost(&e) => {
                        tracing::warn!(job = %lease.job.id, "{e:#}: stopping it");
                        progress.request_stop();
                        return;
                    }
                    Err(e) => tracing::warn!(job = %lease.job.id, "heartbeat failed: {e:#}"),
                }
            }
        })
    };
    let outcome = {
        let ctx = ctx.clone();
        let lease = lease.clone();
        let progress = progress.clone();
        tokio::task::spawn_blocking(move || run_job(&ctx, &lease, &progress)).await
    };
    heartbeat.abort();
    let outcome = match outcome {
        Ok(o) => o,
        Err(join) => Err(anyhow::anyhow!("the job's thread panicked: {join}")),
    };
    let snapshot = progress.snapshot();
    let ended = match &outcome {
        Ok(()) => {
            ctx.db
                .finish_job(&lease, JobState::Succeeded, None, &snapshot)
                .await
        }
        Err(e) if lease_lost(e) => {
            tracing::warn!(job = %id, "dropped: {e:#}");
            return;
        }
        Err(e) => {
            let message = crate::jobs::failure_message(e, &ctx.work_dir.join(&id), &ctx.store);
            let _ = ctx.db.log(&lease, &format!("failed: {message}")).await;
            ctx.db
                .finish_job(&lease, JobState::Failed, Some(&message), &snapshot)
                .await
        }
    };
    match ended {
        Ok(()) => tracing::info!(job = %id, ok = outcome.is_ok(), "job ended"),
        Err(e) => tracing::warn!(job = %id, "cannot end the job: {e:#}"),
    }
    // The work directory's outputs are all in the store now.
    let _ = std::fs::remove_dir_all(ctx.work_dir.join(&id));
}
