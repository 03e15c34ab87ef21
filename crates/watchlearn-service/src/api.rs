//! The HTTP API (JSON; `docs/service.md`, `docs/service-openapi.json`) and the routes of the
//! web page. Every route but `/api/health`, `/openapi.json` and the login page needs a token
//! (`Authorization: Bearer …`, or the page's cookie); without a valid one: 401. Another
//! user's recording or job is 404, as one that does not exist. Errors are
//! `{"error": "one line"}` with their status.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::body::Body;
use axum::extract::{FromRequestParts, Path as UrlPath, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header, request::Parts};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::StreamExt;
use serde::Deserialize;
use sha2::Digest;
use tokio::io::AsyncWriteExt;

use crate::archive::RecordingKind;
use crate::auth::{Principal, Role, Verifier};
use crate::db::{Db, JobRow, RecordingRow, now_ms};
use crate::ids::{is_id, new_id};
use crate::jobs::{BadRequest, JobRequest, JobSpec, RecordingRef};
use crate::store::Store;

/// What every handler shares.
#[derive(Debug)]
pub struct AppState {
    pub db: Db,
    pub store: Store,
    pub verifier: Verifier,
    pub module_path: Vec<PathBuf>,
    /// Uploads larger than this are refused (413) and nothing of them is kept.
    pub max_upload_bytes: u64,
    /// Where uploads are spooled while they arrive and are checked.
    pub spool: PathBuf,
    /// The labelling page's sessions over uploaded recordings.
    pub labelling: crate::labelling::Labelling,
}

pub type Shared = Arc<AppState>;

/// An error response: a status and one line.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }

    fn not_found(what: &str, id: &str) -> Self {
        Self::new(StatusCode::NOT_FOUND, format!("{what} {id}: not found"))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let line = self.message.replace('\n', " ");
        (self.status, Json(serde_json::json!({ "error": line }))).into_response()
    }
}

impl ApiError {
    /// 507: nothing was kept of what the request would have written.
    fn storage_full(what: &str) -> Self {
        Self::new(
            StatusCode::INSUFFICIENT_STORAGE,
            format!("{what}: the server's storage is full (nothing was kept)"),
        )
    }
}

impl From<anyhow::Error> for ApiError {
    fn from(e: anyhow::Error) -> Self {
        if let Some(bad) = e.downcast_ref::<BadRequest>() {
            return Self::new(StatusCode::UNPROCESSABLE_ENTITY, bad.0.clone());
        }
        tracing::error!("request failed: {e:#}");
        if crate::store::is_storage_full(&e) {
            // The message would name the server's own paths; the log has it.
            return Self::storage_full("request not completed");
        }
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, format!("{e:#}"))
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// The page's cookie.
pub const COOKIE: &str = "wl_token";

/// The caller, from its token.
#[derive(Debug, Clone)]
pub struct Auth(pub Principal);

fn token_of(parts: &Parts) -> Option<String> {
    if let Some(value) = parts.headers.get(header::AUTHORIZATION)
        && let Ok(text) = value.to_str()
        && let Some(token) = text.strip_prefix("Bearer ")
    {
        return Some(token.trim().to_string());
    }
    cookie_token(&parts.headers)
}

/// The page's token from the request's cookies.
pub(crate) fn cookie_token(headers: &HeaderMap) -> Option<String> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|kv| {
            let (k, v) = kv.trim().split_once('=')?;
            (k == COOKIE).then(|| v.to_string())
        })
}

impl FromRequestParts<Shared> for Auth {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &Shared) -> Result<Self, ApiError> {
        let unauthorised = || {
            ApiError::new(
                StatusCode::UNAUTHORIZED,
                "a valid API token is needed (Authorization: Bearer wl_…)",
            )
        };
        let token = token_of(parts).ok_or_else(unauthorised)?;
        match state.verifier.verify(&state.db, &token).await? {
            Some(p) => Ok(Auth(p)),
            None => Err(unauthorised()),
        }
    }
}

// ---- recordings ----

#[derive(Debug, Deserialize)]
pub struct UploadQuery {
    /// The file's name as the client knows it (shown, never used as a path).
    pub name: Option<String>,
}

/// A client's file name, made safe to show: its last component, printable, at most 200 bytes.
fn display_name(name: Option<&str>) -> String {
    let name = name.unwrap_or("recording");
    let last = name.rsplit(['/', '\\']).next().unwrap_or(name);
    let clean: String = last.chars().filter(|c| !c.is_control()).take(200).collect();
    if clean.is_empty() || clean == "." || clean == ".." {
        "recording".into()
    } else {
        clean
    }
}

/// Removes a spooled upload however the handler ends.
struct Spooled(PathBuf);

impl Drop for Spooled {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
        let _ = std::fs::remove_dir_all(self.0.with_extension("probe"));
    }
}

fn too_large(limit: u64) -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        format!("upload larger than the server's limit of {limit} bytes"),
    )
}

/// How much of a refused upload is read (and dropped) before the 413 goes out: a client
/// still sending when the server closes may see the connection reset instead of the answer.
/// Past this the connection is closed at once.
const DRAIN_BYTES: u64 = 16 << 20;

async fn drain(stream: &mut axum::body::BodyDataStream) {
    let mut drained = 0u64;
    while let Some(Ok(chunk)) = stream.next().await {
        drained += chunk.len() as u64;
        if drained > DRAIN_BYTES {
            return;
        }
    }
}

/// An upload that could not be kept (the spooled file goes with its guard): 507 where the disk
/// is full, else a server error naming the file.
fn not_stored(file_name: &str, spooled: &std::path::Path, e: anyhow::Error) -> ApiError {
    let e = e.context(format!("upload {file_name} ({})", spooled.display()));
    if crate::store::is_storage_full(&e) {
        tracing::error!("{e:#}");
        return ApiError::storage_full(&format!("{file_name}: not stored"));
    }
    e.into()
}

/// `POST /api/recordings?name=FILE`: the body is the file, streamed to disk while hashed.
pub async fn upload(
    State(state): State<Shared>,
    Auth(principal): Auth,
    Query(query): Query<UploadQuery>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    let limit = state.max_upload_bytes;
    let mut stream = body.into_data_stream();
    if let Some(length) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
        && length > limit
    {
        if length <= limit + DRAIN_BYTES {
            drain(&mut stream).await;
        }
        return Err(too_large(limit));
    }
    let file_name = display_name(query.name.as_deref());
    let spooled = Spooled(
        state
            .spool
            .join(format!("upload-{}.part", crate::ids::random_hex(8))),
    );
    let mut out = tokio::fs::File::create(&spooled.0)
        .await
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", spooled.0.display()))?;
    let mut hasher = sha2::Sha256::new();
    let mut head = Vec::with_capacity(512);
    let mut size = 0u64;
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("the upload broke off after {size} bytes: {e}"),
            )
        })?;
        size += chunk.len() as u64;
        if size > limit {
            drop(out);
            drain(&mut stream).await;
            return Err(too_large(limit));
        }
        if head.len() < 512 {
            let take = (512 - head.len()).min(chunk.len());
            head.extend_from_slice(&chunk[..take]);
        }
        hasher.update(&chunk);
        if let Err(e) = out.write_all(&chunk).await {
            drop(out);
            drain(&mut stream).await;
            return Err(not_stored(&file_name, &spooled.0, e.into()));
        }
    }
    if let Err(e) = out.flush().await {
        return Err(not_stored(&file_name, &spooled.0, e.into()));
    }
    drop(out);
    let Some(kind) = RecordingKind::sniff(&head) else {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "{file_name}: not a recording (a RealSense .bag or .db3, or a .zip or .tar of an \
                 image folder)"
            ),
        ));
    };
    let sha256 = format!("{:x}", hasher.finalize());
    let existing = state
        .db
        .recording_by_sha256(&principal.name, &sha256)
        .await?;
    if let Some(existing) = &existing
        && state.store.exists(&existing.store_key).await?
    {
        return Ok((StatusCode::OK, Json(existing.clone())).into_response());
    }
    // (A recording whose object the store lost is stored again below, under its old key.)
    // Whether it imports: a truncated bag or a zip-slip archive is refused here, whole.
    let probe_file = spooled.0.clone();
    let probed = tokio::task::spawn_blocking(move || crate::probe::probe(&probe_file, kind))
        .await
        .map_err(|e| anyhow::anyhow!("the probe panicked: {e}"))?;
    if let Err(e) = probed {
        // Importing it needs room too: a full disk is the server's failure, not the file's.
        if crate::store::is_storage_full(&e) {
            return Err(not_stored(&file_name, &spooled.0, e));
        }
        let message = format!("{e:#}").replace(&spooled.0.display().to_string(), &file_name);
        let message = if message.starts_with(&file_name) {
            message
        } else {
            format!("{file_name}: {message}")
        };
        return Err(ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message));
    }
    let store_key = format!("recordings/{sha256}.{}", kind.name());
    if !state.store.exists(&store_key).await?
        && let Err(e) = state.store.put_file(&store_key, &spooled.0).await
    {
        return Err(not_stored(&file_name, &spooled.0, e));
    }
    let row = RecordingRow {
        id: new_id("rec"),
        owner: principal.name.clone(),
        sha256,
        file_name,
        kind: kind.name().into(),
        size: size as i64,
        store_key,
        created_ms: now_ms(),
    };
    let (stored, new) = state.db.insert_recording(&row).await?;
    let status = if new {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(stored)).into_response())
}

pub async fn list_recordings(
    State(state): State<Shared>,
    Auth(p): Auth,
) -> ApiResult<Json<Vec<RecordingRow>>> {
    Ok(Json(state.db.recordings(p.owner_filter()).await?))
}

pub(crate) async fn visible_recording(
    state: &AppState,
    p: &Principal,
    id: &str,
) -> ApiResult<RecordingRow> {
    if !is_id(id, "rec") {
        return Err(ApiError::not_found("recording", id));
    }
    match state.db.recording(id).await? {
        Some(r) if p.may_see(&r.owner) => Ok(r),
        _ => Err(ApiError::not_found("recording", id)),
    }
}

pub async fn show_recording(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath(id): UrlPath<String>,
) -> ApiResult<Json<RecordingRow>> {
    Ok(Json(visible_recording(&state, &p, &id).await?))
}

// ---- modules ----

pub async fn list_modules(
    State(state): State<Shared>,
    Auth(_): Auth,
) -> ApiResult<Json<serde_json::Value>> {
    let modules: Vec<serde_json::Value> = watchlearn_pipeline::modules::list(&state.module_path)
        .into_iter()
        .filter_map(|m| m.ok())
        .map(|m| {
            serde_json::json!({
                "name": m.manifest.name,
                "description": m.manifest.description,
                "tasks": m.manifest.tasks.iter().map(|t| t.name()).collect::<Vec<_>>(),
                "image_size": m.manifest.image_size,
                "cameras": m.manifest.cameras,
                "models": m.components().iter().map(|(k, _)| k.name()).collect::<Vec<_>>(),
            })
        })
        .collect();
    Ok(Json(serde_json::Value::Array(modules)))
}

// ---- jobs ----

pub async fn create_job(
    State(state): State<Shared>,
    Auth(p): Auth,
    body: Result<Json<JobRequest>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(request) =
        body.map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.body_text()))?;
    let mut recordings = Vec::new();
    for id in &request.recordings {
        recordings.push(RecordingRef::of(&visible_recording(&state, &p, id).await?));
    }
    let module_path = state.module_path.clone();
    let checked = request.clone();
    let modules = tokio::task::spawn_blocking(move || checked.check(&module_path))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.0))?;
    let spec = JobSpec {
        request,
        recordings,
        modules,
    };
    let id = new_id("job");
    let value = serde_json::to_value(&spec).map_err(anyhow::Error::from)?;
    state.db.insert_job(&id, &p.name, &value).await?;
    let job = state.db.job(&id).await?.expect("just inserted");
    Ok((StatusCode::CREATED, Json(job_json(&state, job).await?)).into_response())
}

async fn job_json(state: &AppState, job: JobRow) -> ApiResult<serde_json::Value> {
    let stages = state.db.stages(&job.id).await?;
    let artefacts = state.db.artefacts(&job.id).await?;
    let mut value = serde_json::to_value(&job).map_err(anyhow::Error::from)?;
    value["stages"] = serde_json::to_value(stages).map_err(anyhow::Error::from)?;
    value["artefacts"] = serde_json::to_value(artefacts).map_err(anyhow::Error::from)?;
    Ok(value)
}

async fn visible_job(state: &AppState, p: &Principal, id: &str) -> ApiResult<JobRow> {
    if !is_id(id, "job") {
        return Err(ApiError::not_found("job", id));
    }
    match state.db.job(id).await? {
        Some(j) if p.may_see(&j.owner) => Ok(j),
        _ => Err(ApiError::not_found("job", id)),
    }
}

pub async fn list_jobs(
    State(state): State<Shared>,
    Auth(p): Auth,
) -> ApiResult<Json<Vec<serde_json::Value>>> {
    let mut out = Vec::new();
    for job in state.db.jobs(p.owner_filter()).await? {
        out.push(job_json(&state, job).await?);
    }
    Ok(Json(out))
}

pub async fn show_job(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath(id): UrlPath<String>,
) -> ApiResult<Json<serde_json::Value>> {
    let job = visible_job(&state, &p, &id).await?;
    Ok(Json(job_json(&state, job).await?))
}

#[derive(Debug, Deserialize)]
pub struct LogQuery {
    #[serde(default)]
    pub after: i64,
}

pub async fn job_log(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath(id): UrlPath<String>,
    Query(q): Query<LogQuery>,
) -> ApiResult<Json<serde_json::Value>> {
    visible_job(&state, &p, &id).await?;
    let lines = state.db.log_lines(&id, q.after).await?;
    Ok(Json(serde_json::json!({ "lines": lines })))
}

/// `GET /api/jobs/{id}/events`: server-sent events — `progress` (the job row) whenever it
/// changes, `log` for each new log line, and `end` once it has finished.
pub async fn job_events(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath(id): UrlPath<String>,
) -> ApiResult<Response> {
    visible_job(&state, &p, &id).await?;
    let (tx, rx) = tokio::sync::mpsc::channel::<Event>(64);
    tokio::spawn(async move {
        let mut last_update = -1i64;
        let mut last_seq = 0i64;
        loop {
            let Ok(Some(job)) = state.db.job(&id).await else {
                return;
            };
            if let Ok(lines) = state.db.log_lines(&id, last_seq).await {
                for line in lines {
                    last_seq = line.seq;
                    let event = Event::default()
                        .event("log")
                        .json_data(&line)
                        .expect("serialisable");
                    if tx.send(event).await.is_err() {
                        return;
                    }
                }
            }
            if job.updated_ms != last_update {
                last_update = job.updated_ms;
                let event = Event::default()
                    .event("progress")
                    .json_data(&job)
                    .expect("serialisable");
                if tx.send(event).await.is_err() {
                    return;
                }
            }
            if job.state.finished() {
                let _ = tx
                    .send(Event::default().event("end").data(job.state.name()))
                    .await;
                return;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    });
    let stream = tokio_stream_of(rx);
    Ok(Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response())
}

fn tokio_stream_of(
    mut rx: tokio::sync::mpsc::Receiver<Event>,
) -> impl futures_util::Stream<Item = Result<Event, std::convert::Infallible>> {
    futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx).map(|e| e.map(Ok)))
}

/// `GET /api/jobs/{id}/artefacts/{name}`: a listed artefact, streamed from the store.
pub async fn artefact(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((id, name)): UrlPath<(String, String)>,
) -> ApiResult<Response> {
    visible_job(&state, &p, &id).await?;
    // Looked up among the job's rows: the name never becomes a path.
    let Some(row) = state
        .db
        .artefacts(&id)
        .await?
        .into_iter()
        .find(|a| a.name == name)
    else {
        return Err(ApiError::not_found("artefact", &format!("{id}/{name}")));
    };
    let stream = state.store.get_stream(&row.store_key).await?;
    let (mime, inline) = if name.ends_with(".html") {
        ("text/html; charset=utf-8", true)
    } else if name.ends_with(".md") {
        ("text/markdown; charset=utf-8", true)
    } else {
        ("application/x-tar", false)
    };
    let mut response = Body::from_stream(stream).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(mime));
    headers.insert(
        header::CONTENT_LENGTH,
        HeaderValue::from_str(&row.size.to_string()).expect("digits"),
    );
    if !inline {
        headers.insert(
            header::CONTENT_DISPOSITION,
            HeaderValue::from_str(&format!("attachment; filename=\"{id}-{name}\""))
                .expect("ids and artefact names are ASCII"),
        );
    }
    headers.insert("x-sha256", HeaderValue::from_str(&row.sha256).expect("hex"));
    Ok(response)
}

// ---- tokens ----

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenRequest {
    pub role: Role,
    pub name: String,
}

pub async fn create_token(
    State(state): State<Shared>,
    Auth(p): Auth,
    body: Result<Json<TokenRequest>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    admin_only(&p, "creating tokens")?;
    let Json(request) =
        body.map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.body_text()))?;
    let token = crate::auth::create_token(&state.db, request.role, &request.name)
        .await
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, format!("{e:#}")))?;
    Ok((
        StatusCode::CREATED,
        Json(serde_json::json!({ "token": token, "role": request.role, "name": request.name })),
    )
        .into_response())
}

fn admin_only(p: &Principal, what: &str) -> ApiResult<()> {
    if p.role != Role::Admin {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!("{what} needs an admin token"),
        ));
    }
    Ok(())
}

/// `GET /api/tokens` (admin): every token's id, role, name and creation time.
pub async fn list_tokens(
    State(state): State<Shared>,
    Auth(p): Auth,
) -> ApiResult<Json<Vec<crate::db::TokenInfo>>> {
    admin_only(&p, "listing tokens")?;
    Ok(Json(state.db.tokens().await?))
}

/// `DELETE /api/tokens/{id}` (admin): the token stops working on its next request.
pub async fn revoke_token(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath(id): UrlPath<String>,
) -> ApiResult<StatusCode> {
    admin_only(&p, "revoking tokens")?;
    let well_formed = id.len() == 12 && id.bytes().all(|b| b.is_ascii_hexdigit());
    if !well_formed || !state.db.delete_token(&id).await? {
        return Err(ApiError::not_found("token", &id));
    }
    Ok(StatusCode::NO_CONTENT)
}

pub async fn health(State(state): State<Shared>) -> ApiResult<Json<serde_json::Value>> {
    let recordings = state.db.count_recordings().await?;
    Ok(Json(serde_json::json!({
        "ok": true,
        "version": env!("CARGO_PKG_VERSION"),
        "recordings": recordings,
    })))
}

pub async fn openapi() -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        include_str!("../../../docs/service-openapi.json"),
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_file_names_are_only_shown_never_paths() {
        assert_eq!(display_name(Some("../../etc/passwd")), "passwd");
        assert_eq!(display_name(Some("C:\\x\\demo.bag")), "demo.bag");
        assert_eq!(display_name(Some("..")), "recording");
        assert_eq!(display_name(Some("a\nb")), "ab");
        assert_eq!(display_name(None), "recording");
    }
}
