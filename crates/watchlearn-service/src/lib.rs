//! `watchlearn-service`: the paper's system (Fig. 2) — recordings uploaded to a server, a
//! task module applied to them, the dataset, policy and evaluation handed back. It owns the
//! HTTP API and web page, the metadata database and job queue, the file store and the
//! workers that run jobs.
//!
//! It must not touch the method itself: a job's stages call `watchlearn_pipeline` (import,
//! check, track, translate, export, BC, evaluation) exactly as the command line does, never
//! the command line, and know nothing of models beyond the module registry. Nor does it
//! print or parse arguments: the CLI's `serve` and `worker` commands do.
//!
//! One machine by default (SQLite, a local directory, an in-process worker, 127.0.0.1);
//! many with `postgres://…` and `s3://…`, any number of `watchlearn worker` processes
//! sharing the queue and the store (`docs/service.md`).

pub mod api;
pub mod archive;
pub mod auth;
pub mod db;
pub mod ids;
pub mod jobs;
pub mod label;
pub mod labelling;
pub mod page;
pub mod probe;
pub mod store;
pub mod worker;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use axum::Router;
use axum::http::{HeaderValue, header};
use axum::routing::{delete, get, post};
use tower_http::set_header::SetResponseHeaderLayer;
use tower_http::trace::TraceLayer;

pub use db::Db;
pub use store::Store;

/// An error as one line: its causes joined by ": ", each left out that the one before already
/// says (object_store's errors print their sources in their own message).
pub(crate) fn error_line(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let text = cause.to_string().replace('\n', " ");
        if parts.last().is_some_and(|last| last.contains(&text)) {
            continue;
        }
        parts.push(text);
    }
    parts.join(": ")
}

/// Where the service keeps its state, shared by `serve`, `worker` and `serve token`.
#[derive(Debug, Clone)]
pub struct Backing {
    /// `sqlite://PATH` or `postgres://…`.
    pub database: String,
    /// A directory, `file:///DIR` or `s3://BUCKET/PREFIX`.
    pub store: String,
    /// Local scratch: spooled uploads, jobs' work directories.
    pub work_dir: PathBuf,
}

impl Backing {
    /// The one-machine default under `data_dir`.
    pub fn local(data_dir: &std::path::Path) -> Self {
        Self {
            database: format!("sqlite://{}", data_dir.join("watchlearn.db").display()),
            store: data_dir.join("store").display().to_string(),
            work_dir: data_dir.join("work"),
        }
    }

    pub async fn open(&self) -> anyhow::Result<(Db, Store)> {
        let db = Db::open(&self.database).await?;
        let store = Store::open(&self.store)?;
        std::fs::create_dir_all(&self.work_dir)
            .with_context(|| format!("cannot create {}", self.work_dir.display()))?;
        Ok((db, store))
    }
}

/// What `watchlearn serve` was asked for.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub backing: Backing,
    pub listen: SocketAddr,
    pub max_upload_bytes: u64,
    /// Workers run inside the server (0: only separate `watchlearn worker` processes).
    pub workers: usize,
    pub worker: worker::WorkerOptions,
    pub module_path: Vec<PathBuf>,
    /// The device jobs run on, over their config's `[runtime] device` (a GPU worker's).
    pub device: Option<watchlearn_nn::DeviceSpec>,
    /// Print `listening on http://ADDR` on stdout once bound (what scripts and tests wait for).
    pub announce: bool,
}

/// The router over `state` (tests serve it on their own listener).
pub fn router(state: api::Shared) -> Router {
    Router::new()
        .route("/", get(page::index))
        .route("/login", post(page::login))
        .route("/logout", post(page::logout))
        .route("/openapi.json", get(api::openapi))
        .route("/api/health", get(api::health))
        .route(
            "/api/recordings",
            get(api::list_recordings).post(api::upload),
        )
        .route("/api/recordings/{id}", get(api::show_recording))
        .route("/api/modules", get(api::list_modules))
        .route("/api/jobs", get(api::list_jobs).post(api::create_job))
        .route("/api/jobs/{id}", get(api::show_job))
        .route("/api/jobs/{id}/log", get(api::job_log))
        .route("/api/jobs/{id}/events", get(api::job_events))
        .route("/api/jobs/{id}/artefacts/{name}", get(api::artefact))
        .route("/api/tokens", get(api::list_tokens).post(api::create_token))
        .route("/api/tokens/{id}", delete(api::revoke_token))
        .route("/label/{rec}/{module}", get(labelling::redirect))
        .route("/label/{rec}/{module}/", get(labelling::page))
        .route("/label/{rec}/{module}/api/frames", get(labelling::frames))
        .route("/label/{rec}/{module}/api/check", get(labelling::check))
        .route(
            "/label/{rec}/{module}/frames/{index}",
            get(labelling::image),
        )
        .route(
            "/label/{rec}/{module}/api/labels/{index}",
            axum::routing::put(labelling::put_label).delete(labelling::delete_label),
        )
        .route("/label/{rec}/{module}/{file}", get(labelling::labels_file))
        .layer(SetResponseHeaderLayer::overriding(
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ))
        .layer(SetResponseHeaderLayer::if_not_present(
            header::CACHE_CONTROL,
            HeaderValue::from_static("no-store"),
        ))
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// Serves until SIGINT or SIGTERM; in-process workers finish their current job's stage
/// first only as far as their lease allows (a job cut off is resumed by the next worker).
pub async fn serve(options: ServeOptions) -> anyhow::Result<()> {
    let (db, store) = options.backing.open().await?;
    let spool = options.backing.work_dir.join("spool");
    std::fs::create_dir_all(&spool)
        .with_context(|| format!("cannot create {}", spool.display()))?;
    // Spooled uploads of a server that was killed are never anyone's recording.
    if let Ok(entries) = std::fs::read_dir(&spool) {
        for entry in entries.flatten() {
            let path = entry.path();
            let _ = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
        }
    }
    let state = Arc::new(api::AppState {
        db: db.clone(),
        store: store.clone(),
        verifier: auth::Verifier::default(),
        module_path: options.module_path.clone(),
        max_upload_bytes: options.max_upload_bytes,
        spool,
        labelling: labelling::Labelling::new(
            options.backing.work_dir.join("label"),
            match options.device {
                Some(spec) => spec.resolve()?,
                None => tch::Device::Cpu,
            },
        ),
    });
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut workers = Vec::new();
    for i in 0..options.workers {
        let ctx = jobs::JobContext {
            db: db.clone(),
            store: store.clone(),
            runtime: tokio::runtime::Handle::current(),
            work_dir: options.backing.work_dir.join("jobs"),
            module_path: options.module_path.clone(),
            device: options.device,
        };
        let mut worker_options = options.worker.clone();
        if options.workers > 1 {
            worker_options.name = format!("{}#{i}", worker_options.name);
        }
        workers.push(tokio::spawn(worker::run(
            ctx,
            worker_options,
            stop_rx.clone(),
        )));
    }
    let listener = tokio::net::TcpListener::bind(options.listen)
        .await
        .with_context(|| format!("cannot listen on {}", options.listen))?;
    let bound = listener.local_addr()?;
    tracing::info!(
        "serving on http://{bound} (database {}, store {}, {} in-process worker(s))",
        db::redact(&options.backing.database),
        store.url(),
        options.workers
    );
    if options.announce {
        // A line on stdout that scripts and tests wait for (the port may have been 0).
        println!("listening on http://{bound}");
    }
    axum::serve(listener, router(state))
        .with_graceful_shutdown(shutdown_signal())
        .await
        .context("the HTTP server failed")?;
    let _ = stop_tx.send(true);
    for w in workers {
        w.abort();
    }
    Ok(())
}

/// SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = interrupt => {}
        _ = terminate => {}
    }
}

/// Runs `watchlearn worker`: jobs from the shared queue until SIGINT or SIGTERM.
pub async fn run_worker(
    backing: Backing,
    options: worker::WorkerOptions,
    module_path: Vec<PathBuf>,
    device: Option<watchlearn_nn::DeviceSpec>,
) -> anyhow::Result<()> {
    let (db, store) = backing.open().await?;
    let ctx = jobs::JobContext {
        db,
        store,
        runtime: tokio::runtime::Handle::current(),
        work_dir: backing.work_dir.join("jobs"),
        module_path,
        device,
    };
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let worker = tokio::spawn(worker::run(ctx, options, stop_rx));
    shutdown_signal().await;
    let _ = stop_tx.send(true);
    worker.abort();
    Ok(())
}

/// `watchlearn serve token create`: a new token, printed once.
pub async fn create_token(
    backing: &Backing,
    role: auth::Role,
    name: &str,
) -> anyhow::Result<String> {
    let db = Db::open(&backing.database).await?;
    auth::create_token(&db, role, name).await
}

/// `watchlearn serve token list`: every token (never its hash).
pub async fn list_tokens(backing: &Backing) -> anyhow::Result<Vec<db::TokenInfo>> {
    Db::open(&backing.database).await?.tokens().await
}

/// `watchlearn serve token revoke ID`: the token fails from its next request on, on every
/// server and worker sharing the database.
pub async fn revoke_token(backing: &Backing, id: &str) -> anyhow::Result<()> {
    let db = Db::open(&backing.database).await?;
    anyhow::ensure!(
        db.delete_token(id).await?,
        "token {id}: not found (`watchlearn serve token list` shows the ids)"
    );
    Ok(())
}
