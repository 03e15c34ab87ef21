//! Metadata and the job queue: tokens, recordings, jobs (with their leases), finished stages,
//! job logs and artefacts, in SQLite (the default, one file) or PostgreSQL (`--database
//! postgres://…`, for many machines).
//!
//! One sqlx `Any` pool and one set of statements for both: every statement is a single
//! `$n`-parameter statement that both engines accept, so there is one code path to test. The
//! only difference is the job claim, where PostgreSQL's `FOR UPDATE SKIP LOCKED` lets
//! concurrent workers pass over a row another is claiming (SQLite serialises writers, so its
//! single `UPDATE … RETURNING` is already atomic).
//!
//! Why a jobs table with leases rather than a queue crate (apalis): a job here is long (minutes
//! to hours), resumable stage by stage, and must finish exactly once even when its worker is
//! killed. That needs a lease token that fences every write of the job (a worker whose lease
//! lapsed and was re-leased can no longer heartbeat, log, record a stage or finish), which is
//! three `WHERE id = $1 AND lease = $2` clauses here and would sit beside, not inside, a
//! queue crate's own storage. Its schema would be a second one to migrate and back up.

use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use sqlx::Row;
use sqlx::any::{AnyPoolOptions, AnyRow};
use sqlx::{AnyPool, AssertSqlSafe};

/// Milliseconds since the Unix epoch: every time the database holds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Backend {
    Sqlite,
    Postgres,
}

/// The metadata database.
#[derive(Debug, Clone)]
pub struct Db {
    pool: AnyPool,
    backend: Backend,
}

const SCHEMA: &[&str] = &[
    "CREATE TABLE IF NOT EXISTS tokens (
        id TEXT PRIMARY KEY, hash TEXT NOT NULL, role TEXT NOT NULL, name TEXT NOT NULL,
        created_ms BIGINT NOT NULL)",
    "CREATE TABLE IF NOT EXISTS recordings (
        id TEXT PRIMARY KEY, owner TEXT NOT NULL, sha256 TEXT NOT NULL, file_name TEXT NOT NULL,
        kind TEXT NOT NULL, size BIGINT NOT NULL, store_key TEXT NOT NULL,
        created_ms BIGINT NOT NULL, UNIQUE (owner, sha256))",
    "CREATE TABLE IF NOT EXISTS jobs (
        id TEXT PRIMARY KEY, owner TEXT NOT NULL, spec TEXT NOT NULL, state TEXT NOT NULL,
        attempts BIGINT NOT NULL, lease TEXT, lease_until BIGINT, worker TEXT,
        progress TEXT NOT NULL, error TEXT, created_ms BIGINT NOT NULL,
        updated_ms BIGINT NOT NULL, finished_ms BIGINT)",
    "CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs (state, created_ms)",
    "CREATE TABLE IF NOT EXISTS job_stages (
        job_id TEXT NOT NULL, stage TEXT NOT NULL, store_key TEXT NOT NULL,
        sha256 TEXT NOT NULL, summary TEXT NOT NULL, finished_ms BIGINT NOT NULL,
        PRIMARY KEY (job_id, stage))",
    "CREATE TABLE IF NOT EXISTS job_log (
        job_id TEXT NOT NULL, seq BIGINT NOT NULL, ms BIGINT NOT NULL, line TEXT NOT NULL,
        PRIMARY KEY (job_id, seq))",
    "CREATE TABLE IF NOT EXISTS artefacts (
        job_id TEXT NOT NULL, name TEXT NOT NULL, store_key TEXT NOT NULL, size BIGINT NOT NULL,
        sha256 TEXT NOT NULL, PRIMARY KEY (job_id, name))",
];

/// A stored API token (its secret only as an argon2 hash).
#[derive(Debug, Clone)]
pub struct TokenRow {
    pub id: String,
    pub hash: String,
    pub role: String,
    pub name: String,
}

/// A token as listings show it: who and what, not its hash.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TokenInfo {
    /// The 12 hex digits after `wl_`.
    pub id: String,
    pub role: String,
    pub name: String,
    pub created_ms: i64,
}

/// An uploaded recording.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RecordingRow {
    pub id: String,
    pub owner: String,
    pub sha256: String,
    pub file_name: String,
    /// `bag`, `zip` or `tar`.
    pub kind: String,
    pub size: i64,
    #[serde(skip)]
    pub store_key: String,
    pub created_ms: i64,
}

/// A job's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
}

impl JobState {
    pub fn name(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
        }
    }

    fn parse(s: &str) -> anyhow::Result<Self> {
        Ok(match s {
            "queued" => Self::Queued,
            "running" => Self::Running,
            "succeeded" => Self::Succeeded,
            "failed" => Self::Failed,
            other => anyhow::bail!("jobs table: unknown state {other:?}"),
        })
    }

    pub fn finished(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed)
    }
}

/// A job as the database holds it.
#[derive(Debug, Clone, Serialize)]
pub struct JobRow {
    pub id: String,
    pub owner: String,
    pub spec: serde_json::Value,
    pub state: JobState,
    pub attempts: i64,
    pub worker: Option<String>,
    pub progress: serde_json::Value,
    pub error: Option<String>,
    pub created_ms: i64,
    pub updated_ms: i64,
    pub finished_ms: Option<i64>,
}

/// A job leased to a worker: the lease token fences every write the worker makes.
#[derive(Debug, Clone)]
pub struct Lease {
    pub job: JobRow,
    pub token: String,
}

/// A finished stage of a job: its outputs as one archive in the store.
#[derive(Debug, Clone, Serialize)]
pub struct StageRow {
    pub stage: String,
    #[serde(skip)]
    pub store_key: String,
    pub sha256: String,
    pub summary: String,
    pub finished_ms: i64,
}

/// A downloadable output of a job.
#[derive(Debug, Clone, Serialize)]
pub struct ArtefactRow {
    pub name: String,
    #[serde(skip)]
    pub store_key: String,
    pub size: i64,
    pub sha256: String,
}

/// One line of a job's log.
#[derive(Debug, Clone, Serialize)]
pub struct LogLine {
    pub seq: i64,
    pub ms: i64,
    pub line: String,
}

/// The lease was lost: another worker holds the job now, or it finished.
#[derive(Debug, thiserror::Error)]
#[error("job {0}: the lease was lost (the job was re-leased to another worker)")]
pub struct LeaseLost(pub String);

fn job_row(row: &AnyRow) -> anyhow::Result<JobRow> {
    let spec: String = row.try_get("spec")?;
    let progress: String = row.try_get("progress")?;
    let state: String = row.try_get("state")?;
    Ok(JobRow {
        id: row.try_get("id")?,
        owner: row.try_get("owner")?,
        spec: serde_json::from_str(&spec).context("jobs table: spec is not JSON")?,
        state: JobState::parse(&state)?,
        attempts: row.try_get("attempts")?,
        worker: row.try_get("worker")?,
        progress: serde_json::from_str(&progress).context("jobs table: progress is not JSON")?,
        error: row.try_get("error")?,
        created_ms: row.try_get("created_ms")?,
        updated_ms: row.try_get("updated_ms")?,
        finished_ms: row.try_get("finished_ms")?,
    })
}

fn recording_row(row: &AnyRow) -> anyhow::Result<RecordingRow> {
    Ok(RecordingRow {
        id: row.try_get("id")?,
        owner: row.try_get("owner")?,
        sha256: row.try_get("sha256")?,
        file_name: row.try_get("file_name")?,
        kind: row.try_get("kind")?,
        size: row.try_get("size")?,
        store_key: row.try_get("store_key")?,
        created_ms: row.try_get("created_ms")?,
    })
}

const JOB_COLUMNS: &str = "id, owner, spec, state, attempts, worker, progress, error, \
                           created_ms, updated_ms, finished_ms";

impl Db {
    /// Opens (creating where needed) the database at `url`: `sqlite://PATH` (the file is
    /// created) or `postgres://…`; makes the schema if missing.
    pub async fn open(url: &str) -> anyhow::Result<Self> {
        sqlx::any::install_default_drivers();
        let (backend, url) = if let Some(path) = url.strip_prefix("sqlite://") {
            let path = path.split('?').next().unwrap_or(path);
            if let Some(parent) = std::path::Path::new(path).parent()
                && !parent.as_os_str().is_empty()
            {
                std::fs::create_dir_all(parent)
                    .with_context(|| format!("cannot create {}", parent.display()))?;
            }
            (Backend::Sqlite, format!("sqlite://{path}?mode=rwc"))
        } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            (Backend::Postgres, url.to_string())
        } else {
            anyhow::bail!("database {url}: not sqlite://PATH or postgres://…");
        };
        let shown = redact(&url);
        let mut options = AnyPoolOptions::new();
        if backend == Backend::Sqlite {
            // WAL lets readers go on while a worker writes; the busy timeout makes a second
            // writer wait for the first instead of failing at once.
            options = options.max_connections(4).after_connect(|conn, _| {
                Box::pin(async move {
                    sqlx::Executor::execute(&mut *conn, "PRAGMA journal_mode = WAL").await?;
                    sqlx::Executor::execute(&mut *conn, "PRAGMA busy_timeout = 10000").await?;
                    sqlx::Executor::execute(&mut *conn, "PRAGMA synchronous = NORMAL").await?;
                    Ok(())
                })
            });
        } else {
            options = options.max_connections(8);
        }
        let pool = options
            .acquire_timeout(std::time::Duration::from_secs(30))
            .connect(&url)
            .await
            .with_context(|| format!("database {shown}: cannot connect"))?;
        let db = Self { pool, backend };
        db.migrate()
            .await
            .with_context(|| format!("database {shown}: cannot create the schema"))?;
        Ok(db)
    }

    async fn migrate(&self) -> anyhow::Result<()> {
        let mut conn = self.pool.acquire().await?;
        // Two processes starting at once on PostgreSQL would race on CREATE … IF NOT EXISTS
        // (it is not atomic there); a session lock makes the second wait.
        if self.backend == Backend::Postgres {
            sqlx::query("SELECT pg_advisory_lock(715017)")
                .execute(&mut *conn)
                .await?;
        }
        let mut outcome = Ok(());
        for &statement in SCHEMA {
            if let Err(e) = sqlx::query(statement).execute(&mut *conn).await {
                outcome = Err(e);
                break;
            }
        }
        if self.backend == Backend::Postgres {
            sqlx::query("SELECT pg_advisory_unlock(715017)")
                .execute(&mut *conn)
                .await?;
        }
        Ok(outcome?)
    }

    // ---- tokens ----

    pub async fn insert_token(&self, row: &TokenRow) -> anyhow::Result<()> {
        sqlx::query(
            "INSERT INTO tokens (id, hash, role, name, created_ms) VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(&row.id)
        .bind(&row.hash)
        .bind(&row.role)
        .bind(&row.name)
        .bind(now_ms())
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    pub async fn token(&self, id: &str) -> anyhow::Result<Option<TokenRow>> {
        let row = sqlx::query("SELECT id, hash, role, name FROM tokens WHERE id = $1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| {
            Ok(TokenRow {
                id: r.try_get("id")?,
                hash: r.try_get("hash")?,
                role: r.try_get("role")?,
                name: r.try_get("name")?,
            })
        })
        .transpose()
    }

    /// Every token, oldest first (never their hashes).
    pub async fn tokens(&self) -> anyhow::Result<Vec<TokenInfo>> {
        let rows =
            sqlx::query("SELECT id, role, name, created_ms FROM tokens ORDER BY created_ms, id")
                .fetch_all(&self.pool)
                .await?;
        rows.iter()
            .map(|r| {
                Ok(TokenInfo {
                    id: r.try_get("id")?,
                    role: r.try_get("role")?,
                    name: r.try_get("name")?,
                    created_ms: r.try_get("created_ms")?,
                })
            })
            .collect()
    }

    /// Revokes a token (its row goes); whether there was one.
    pub async fn delete_token(&self, id: &str) -> anyhow::Result<bool> {
        let done = sqlx::query("DELETE FROM tokens WHERE id = $1")
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(done.rows_affected() > 0)
    }

    // ---- recordings ----

    /// Inserts the recording unless its owner already has one with the same SHA-256; returns
    /// the stored row and whether it was new.
    pub async fn insert_recording(
        &self,
        row: &RecordingRow,
    ) -> anyhow::Result<(RecordingRow, bool)> {
        let inserted = sqlx::query(
            "INSERT INTO recordings (id, owner, sha256, file_name, kind, size, store_key, created_ms)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8) ON CONFLICT (owner, sha256) DO NOTHING",
        )
        .bind(&row.id)
        .bind(&row.owner)
        .bind(&row.sha256)
        .bind(&row.file_name)
        .bind(&row.kind)
        .bind(row.size)
        .bind(&row.store_key)
        .bind(row.created_ms)
        .execute(&self.pool)
        .await?
        .rows_affected()
            == 1;
        let stored = sqlx::query("SELECT * FROM recordings WHERE owner = $1 AND sha256 = $2")
            .bind(&row.owner)
            .bind(&row.sha256)
            .fetch_one(&self.pool)
            .await?;
        Ok((recording_row(&stored)?, inserted))
    }

    /// Recordings visible to `owner` (all of them for `None`, an admin).
    pub async fn recordings(&self, owner: Option<&str>) -> anyhow::Result<Vec<RecordingRow>> {
        let rows = match owner {
            Some(o) => {
                sqlx::query("SELECT * FROM recordings WHERE owner = $1 ORDER BY created_ms, id")
                    .bind(o)
                    .fetch_all(&self.pool)
                    .await?
            }
            None => {
                sqlx::query("SELECT * FROM recordings ORDER BY created_ms, id")
                    .fetch_all(&self.pool)
                    .await?
            }
        };
        rows.iter().map(recording_row).collect()
    }

    /// The owner's recording with these bytes, if any (the upload's idempotence).
    pub async fn recording_by_sha256(
        &self,
        owner: &str,
        sha256: &str,
    ) -> anyhow::Result<Option<RecordingRow>> {
        let row = sqlx::query("SELECT * FROM recordings WHERE owner = $1 AND sha256 = $2")
            .bind(owner)
            .bind(sha256)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(recording_row).transpose()
    }

    pub async fn recording(&self, id: &str) -> anyhow::Result<Option<RecordingRow>> {
        let row = sqlx::query("SELECT * FROM recordings WHERE id = $1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(recording_row).transpose()
    }

    pub async fn count_recordings(&self) -> anyhow::Result<i64> {
        let row = sqlx::query("SELECT COUNT(*) AS n FROM recordings")
            .fetch_one(&self.pool)
            .await?;
        Ok(row.try_get("n")?)
    }

    // ---- jobs ----

    pub async fn insert_job(
        &self,
        id: &str,
        owner: &str,
        spec: &serde_json::Value,
    ) -> anyhow::Result<()> {
        let now = now_ms();
        sqlx::query(
            "INSERT INTO jobs (id, owner, spec, state, attempts, progress, created_ms, updated_ms)
             VALUES ($1, $2, $3, 'queued', 0, '{}', $4, $4)",
        )
        .bind(id)
        .bind(owner)
        .bind(spec.to_string())
        .bind(now)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    pub async fn job(&self, id: &str) -> anyhow::Result<Option<JobRow>> {
        let row = sqlx::query(AssertSqlSafe(format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1"
        )))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(job_row).transpose()
    }

    pub async fn jobs(&self, owner: Option<&str>) -> anyhow::Result<Vec<JobRow>> {
        let rows =
            match owner {
                Some(o) => sqlx::query(AssertSqlSafe(format!(
                    "SELECT {JOB_COLUMNS} FROM jobs WHERE owner = $1 ORDER BY created_ms DESC, id"
                )))
                .bind(o)
                .fetch_all(&self.pool)
                .await?,
                None => {
                    sqlx::query(AssertSqlSafe(format!(
                        "SELECT {JOB_COLUMNS} FROM jobs ORDER BY created_ms DESC, id"
                    )))
                    .fetch_all(&self.pool)
                    .await?
                }
            };
        rows.iter().map(job_row).collect()
    }

    /// Leases the oldest job that is queued, or running under a lease that lapsed (its worker
    /// died), to `worker` for `lease_ms`.
    pub async fn claim_job(&self, worker: &str, lease_ms: i64) -> anyhow::Result<Option<Lease>> {
        let token = crate::ids::random_hex(16);
        let now = now_ms();
        let skip_locked = match self.backend {
            Backend::Postgres => " FOR UPDATE SKIP LOCKED",
            Backend::Sqlite => "",
        };
        let sql = format!(
            "UPDATE jobs SET state = 'running', lease = $1, lease_until = $2, worker = $3,
                 attempts = attempts + 1, updated_ms = $4
             WHERE id = (SELECT id FROM jobs
                         WHERE state = 'queued' OR (state = 'running' AND lease_until < $4)
                         ORDER BY created_ms, id LIMIT 1{skip_locked})
             RETURNING {JOB_COLUMNS}"
        );
        // Built from constants only (no request value is ever formatted into SQL).
        let row = sqlx::query(AssertSqlSafe(sql))
            .bind(&token)
            .bind(now + lease_ms)
            .bind(worker)
            .bind(now)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row
            .as_ref()
            .map(job_row)
            .transpose()?
            .map(|job| Lease { job, token }))
    }

    /// Extends the lease and stores the progress; [`LeaseLost`] if another worker holds it.
    pub async fn heartbeat(
        &self,
        lease: &Lease,
        lease_ms: i64,
        progress: &serde_json::Value,
    ) -> anyhow::Result<()> {
        let now = now_ms();
        let n = sqlx::query(
            "UPDATE jobs SET lease_until = $1, progress = $2, updated_ms = $3
             WHERE id = $4 AND lease = $5 AND state = 'running'",
        )
        .bind(now + lease_ms)
        .bind(progress.to_string())
        .bind(now)
        .bind(&lease.job.id)
        .bind(&lease.token)
        .execute(&self.pool)
        .await?
        .rows_affected();
        if n == 0 {
            return Err(LeaseLost(lease.job.id.clone()).into());
        }
        Ok(())
    }

    /// Ends the job (succeeded, or failed with `error`) if the lease is still held.
    pub async fn finish_job(
        &self,
        lease: &Lease,
        state: JobState,
        error: Option<&str>,
        progress: &serde_json::Value,
    ) -> anyhow::Result<()> {
        let now = now_ms();
        let n = sqlx::query(
            "UPDATE jobs SET state = $1, error = $2, progress = $3, lease = NULL,
                 lease_until = NULL, updated_ms = $4, finished_ms = $4
             WHERE id = $5 AND lease = $6 AND state = 'running'",
        )
        .bind(state.name())
        .bind(error)
        .bind(progress.to_string())
        .bind(now)
        .bind(&lease.job.id)
        .bind(&lease.token)
        .execute(&self.pool)
        .await?
        .rows_affected();
        if n == 0 {
            return Err(LeaseLost(lease.job.id.clone()).into());
        }
        Ok(())
    }

    // ---- stages, artefacts, log (fenced by the lease) ----

    async fn holds(&self, lease: &Lease) -> anyhow::Result<()> {
        let row = sqlx::query("SELECT COUNT(*) AS n FROM jobs WHERE id = $1 AND lease = $2")
            .bind(&lease.job.id)
            .bind(&lease.token)
            .fetch_one(&self.pool)
            .await?;
        let n: i64 = row.try_get("n")?;
        if n == 0 {
            return Err(LeaseLost(lease.job.id.clone()).into());
        }
        Ok(())
    }

    pub async fn record_stage(&self, lease: &Lease, stage: &StageRow) -> anyhow::Result<()> {
        self.holds(lease).await?;
        sqlx::query(
            "INSERT INTO job_stages (job_id, stage, store_key, sha256, summary, finished_ms)
             VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (job_id, stage) DO NOTHING",
        )
        .bind(&lease.job.id)
        .bind(&stage.stage)
        .bind(&stage.store_key)
        .bind(&stage.sha256)
        .bind(&stage.summary)
        .bind(stage.finished_ms)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    pub async fn stages(&self, job: &str) -> anyhow::Result<Vec<StageRow>> {
        let rows = sqlx::query(
            "SELECT stage, store_key, sha256, summary, finished_ms FROM job_stages
             WHERE job_id = $1 ORDER BY finished_ms, stage",
        )
        .bind(job)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(StageRow {
                    stage: r.try_get("stage")?,
                    store_key: r.try_get("store_key")?,
                    sha256: r.try_get("sha256")?,
                    summary: r.try_get("summary")?,
                    finished_ms: r.try_get("finished_ms")?,
                })
            })
            .collect()
    }

    /// Lists an artefact, after its object is whole in the store.
    pub async fn record_artefact(&self, lease: &Lease, a: &ArtefactRow) -> anyhow::Result<()> {
        self.holds(lease).await?;
        sqlx::query(
            "INSERT INTO artefacts (job_id, name, store_key, size, sha256)
             VALUES ($1, $2, $3, $4, $5) ON CONFLICT (job_id, name) DO NOTHING",
        )
        .bind(&lease.job.id)
        .bind(&a.name)
        .bind(&a.store_key)
        .bind(a.size)
        .bind(&a.sha256)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    pub async fn artefacts(&self, job: &str) -> anyhow::Result<Vec<ArtefactRow>> {
        let rows = sqlx::query(
            "SELECT name, store_key, size, sha256 FROM artefacts WHERE job_id = $1 ORDER BY name",
        )
        .bind(job)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(ArtefactRow {
                    name: r.try_get("name")?,
                    store_key: r.try_get("store_key")?,
                    size: r.try_get("size")?,
                    sha256: r.try_get("sha256")?,
                })
            })
            .collect()
    }

    /// Appends a line to the job's log (while the lease is held).
    pub async fn log(&self, lease: &Lease, line: &str) -> anyhow::Result<()> {
        self.holds(lease).await?;
        sqlx::query(
            "INSERT INTO job_log (job_id, seq, ms, line)
             SELECT $1, COALESCE(MAX(seq), 0) + 1, $2, $3 FROM job_log WHERE job_id = $1",
        )
        .bind(&lease.job.id)
        .bind(now_ms())
        .bind(line)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    pub async fn log_lines(&self, job: &str, after: i64) -> anyhow::Result<Vec<LogLine>> {
        let rows = sqlx::query(
            "SELECT seq, ms, line FROM job_log WHERE job_id = $1 AND seq > $2 ORDER BY seq",
        )
        .bind(job)
        .bind(after)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(LogLine {
                    seq: r.try_get("seq")?,
                    ms: r.try_get("ms")?,
                    line: r.try_get("line")?,
                })
            })
            .collect()
    }
}

/// The URL with any password hidden, for messages.
pub fn redact(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(scheme), Some(at)) if at > scheme => {
            let userinfo = &url[scheme + 3..at];
            match userinfo.find(':') {
                Some(colon) => format!(
                    "{}{}:***{}",
                    &url[..scheme + 3],
                    &userinfo[..colon],
                    &url[at..]
                ),
                None => url.to_string(),
            }
        }
        _ => url.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn temp_db() -> (tempfile::TempDir, Db) {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("meta.db").display());
        let db = Db::open(&url).await.unwrap();
        (dir, db)
    }

    #[test]
    fn passwords_are_hidden_in_urls() {
        assert_eq!(
            redact("postgres://wl:secret@127.0.0.1:5432/wl"),
            "postgres://wl:***@127.0.0.1:5432/wl"
        );
        assert_eq!(redact("sqlite:///tmp/a.db"), "sqlite:///tmp/a.db");
    }

    #[tokio::test]
    async fn a_lapsed_lease_is_taken_over_and_fences_the_first_worker() {
        let (_dir, db) = temp_db().await;
        db.insert_job("j1", "alice", &serde_json::json!({}))
            .await
            .unwrap();
        let first = db.claim_job("w1", 60_000).await.unwrap().unwrap();
        assert_eq!(first.job.attempts, 1);
        // Held: nobody else gets it.
        assert!(db.claim_job("w2", 60_000).await.unwrap().is_none());
        // Its lease lapses (a heartbeat with a negative length puts it in the past).
        db.heartbeat(&first, -1, &serde_json::json!({}))
            .await
            .unwrap();
        let second = db.claim_job("w2", 60_000).await.unwrap().unwrap();
        assert_eq!(second.job.attempts, 2);
        // The first worker can no longer write anything about the job.
        let e = db.heartbeat(&first, 60_000, &serde_json::json!({})).await;
        assert!(e.unwrap_err().downcast_ref::<LeaseLost>().is_some());
        assert!(db.log(&first, "late").await.is_err());
        assert!(
            db.finish_job(&first, JobState::Succeeded, None, &serde_json::json!({}))
                .await
                .is_err()
        );
        db.finish_job(&second, JobState::Succeeded, None, &serde_json::json!({}))
            .await
            .unwrap();
        let job = db.job("j1").await.unwrap().unwrap();
        assert_eq!(job.state, JobState::Succeeded);
        assert_eq!(job.worker.as_deref(), Some("w2"));
        assert!(db.claim_job("w3", 60_000).await.unwrap().is_none());
    }

    #[tokio::test]
    async fn the_same_file_twice_is_one_recording_per_owner() {
        let (_dir, db) = temp_db().await;
        let row = |id: &str, owner: &str| RecordingRow {
            id: id.into(),
            owner: owner.into(),
            sha256: "ab".repeat(32),
            file_name: "demo.bag".into(),
            kind: "bag".into(),
            size: 10,
            store_key: "recordings/x".into(),
            created_ms: 1,
        };
        let (a, new_a) = db.insert_recording(&row("r1", "alice")).await.unwrap();
        let (b, new_b) = db.insert_recording(&row("r2", "alice")).await.unwrap();
        let (c, new_c) = db.insert_recording(&row("r3", "bob")).await.unwrap();
        assert!(new_a && !new_b && new_c);
        assert_eq!(a.id, "r1");
        assert_eq!(b.id, "r1");
        assert_eq!(c.id, "r3");
        assert_eq!(db.recordings(Some("alice")).await.unwrap().len(), 1);
        assert_eq!(db.recordings(None).await.unwrap().len(), 2);
    }

    #[tokio::test]
    async fn log_lines_number_in_order() {
        let (_dir, db) = temp_db().await;
        db.insert_job("j1", "alice", &serde_json::json!({}))
            .await
            .unwrap();
        let lease = db.claim_job("w1", 60_000).await.unwrap().unwrap();
        for line in ["a", "b", "c"] {
            db.log(&lease, line).await.unwrap();
        }
        let lines = db.log_lines("j1", 1).await.unwrap();
        let got: Vec<(i64, &str)> = lines.iter().map(|l| (l.seq, l.line.as_str())).collect();
        assert_eq!(got, vec![(2, "b"), (3, "c")]);
    }
}
