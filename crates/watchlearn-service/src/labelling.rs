//! The labelling page under the service's UI: `/label/{recording}/{module}/` is the page of
//! `watchlearn label` over an uploaded recording, guessed by a module's keypoint model, for
//! the user who opens it. The recording is imported once (as a job's convert stage imports
//! it) into the server's work folder; the labels are the user's on that recording, whichever
//! module guesses (so that the page opened on a fine-tuned module finds the held-out labels
//! made with the module it came from, and gives the before / after); every saved change is
//! also written to the store, so the labels outlive the work folder and follow the user to
//! another server of the same database and store. `labels.json` and `labels.held-out.json`
//! are downloaded from the same folder of URLs, for `keypoints train --data` and `module pack
//! --keypoints`.
//!
//! It owns the sessions and their files; the page, its API and the labels files are
//! [`crate::label`]'s, the import `watchlearn_pipeline`'s.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path as UrlPath, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Redirect, Response};
use watchlearn_pipeline::import::{CleanPlateSource, Recording};

use crate::api::{ApiError, Auth, Shared};
use crate::archive::RecordingKind;
use crate::label::{LabelSession, LabelSetup, Point, SharedLabels};
use watchlearn_pipeline::modules::Module;

/// How many frames the page proposes for training and holds out (as `watchlearn label`).
const PROPOSE: usize = 40;
const HELD_OUT: usize = 10;
/// The camera an imported recording's frames are under.
const CAMERA: &str = "front";

/// The labelling sessions of each user's recording: one per module version that guesses,
/// made when first asked for, all sharing the recording's labels.
#[derive(Debug)]
pub struct Labelling {
    slots: Mutex<HashMap<String, Arc<tokio::sync::Mutex<Slot>>>>,
    /// Where recordings are imported and labels kept while they are labelled.
    dir: PathBuf,
    device: tch::Device,
}

/// The sessions open on a user's recording.
#[derive(Debug, Default)]
struct Slot {
    /// The recording's labels, once a session has read them.
    labels: Option<SharedLabels>,
    /// By module name and manifest SHA-256 (a module installed again is another version).
    sessions: HashMap<String, Arc<LabelSession>>,
}

impl Labelling {
    pub fn new(dir: PathBuf, device: tch::Device) -> Self {
        Self {
            slots: Mutex::new(HashMap::new()),
            dir,
            device,
        }
    }
}

/// A session's place: its folder here and its labels' keys in the store.
#[derive(Debug, Clone)]
struct Place {
    dir: PathBuf,
    key: String,
}

impl Place {
    fn labels(&self) -> [(PathBuf, String); 2] {
        let labels = self.dir.join("labels.json");
        let held_out = watchlearn_pipeline::keypoints::held_out_labels_path(&labels);
        [labels, held_out].map(|path| {
            let name = path.file_name().expect("a file").to_string_lossy();
            let key = format!("{}/{name}", self.key);
            (path, key)
        })
    }
}

/// Whether `name` can be a module's name (and so a URL's segment and a folder's name).
fn is_module_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 100
        && name.as_bytes()[0].is_ascii_alphanumeric()
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
}

/// The URL's recording and module, checked for their shape before they go anywhere.
fn checked<'a>(rec: &'a str, module: &'a str) -> Result<(&'a str, &'a str), ApiError> {
    if !crate::ids::is_id(rec, "rec") {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("recording {rec}: not found"),
        ));
    }
    if !is_module_name(module) {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("module {module}: not found"),
        ));
    }
    Ok((rec, module))
}

/// The session of `p` on recording `rec` guessed by `module`: made (the recording imported
/// once, the labels fetched from the store, the model guessing on every frame) when it is not
/// open with that module's installed version. The work is a task of its own, so that a
/// browser that goes away does not cut it off half-way; requests on the same recording wait
/// for it.
async fn session(
    state: &Shared,
    p: &crate::auth::Principal,
    rec: &str,
    module: &str,
) -> Result<(Arc<LabelSession>, Place), ApiError> {
    let (rec, module) = checked(rec, module)?;
    let recording = crate::api::visible_recording(state, p, rec).await?;
    // Token names are letters, digits, '-', '_' and '.', starting with a letter or digit
    // (`auth::create_token`; checked again for tokens made before that rule); the id and the
    // module name were checked above.
    if !is_module_name(&p.name) {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!(
                "token name {:?}: cannot label (make a token whose name starts with a letter or digit)",
                p.name
            ),
        ));
    }
    let place = Place {
        dir: state.labelling.dir.join(&p.name).join(rec),
        key: format!("labels/{}/{rec}", p.name),
    };
    let slot = state
        .labelling
        .slots
        .lock()
        .expect("not poisoned")
        .entry(format!("{}/{rec}", p.name))
        .or_default()
        .clone();
    let task = tokio::spawn(open(
        state.clone(),
        slot,
        recording,
        place.clone(),
        module.to_string(),
    ));
    let session = task.await.map_err(|e| anyhow::anyhow!("{e}"))??;
    Ok((session, place))
}

/// The module by name, as installed now, and its manifest's SHA-256 (which pins its files).
fn installed(name: &str, path: &[PathBuf]) -> Result<(Module, String), ApiError> {
    let not_found = |e: anyhow::Error| {
        tracing::warn!("module {name}: {e:#}");
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("module {name}: not found (GET /api/modules lists them)"),
        )
    };
    let module = Module::find(name, path).map_err(not_found)?;
    let sha = crate::jobs::manifest_sha256(&module).map_err(not_found)?;
    Ok((module, sha))
}

async fn open(
    state: Shared,
    slot: Arc<tokio::sync::Mutex<Slot>>,
    recording: crate::db::RecordingRow,
    place: Place,
    module: String,
) -> Result<Arc<LabelSession>, ApiError> {
    let path = state.module_path.clone();
    let name = module.clone();
    let (found, sha) = tokio::task::spawn_blocking(move || installed(&name, &path))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))??;
    let version = format!("{module} {sha}");
    let mut slot = slot.lock().await;
    if let Some(session) = slot.sessions.get(&version) {
        return Ok(session.clone());
    }
    let path = state.module_path.clone();
    let name = module.clone();
    let guessers =
        tokio::task::spawn_blocking(move || crate::label::guessers(Some(&name), None, &path))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .map_err(|e| {
                tracing::error!("module {module}: {e:#}");
                let why = if format!("{e:#}").contains("no keypoint model") {
                    "it has no keypoint model to guess with"
                } else {
                    "its files do not match its module.toml (the server's log says which)"
                };
                ApiError::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    format!("module {module}: {why}"),
                )
            })?;
    let rec = recording.id.clone();
    let made = async {
        let frames = place.dir.join("recording");
        if !frames.is_dir() {
            let task = found.manifest.tasks.first().map_or("place", |t| t.name());
            import(&state, &recording, &place.dir, task)
                .await
                .map_err(|e| {
                    Imported(crate::jobs::failure_message(
                        &e,
                        &state.labelling.dir,
                        &state.store,
                    ))
                })?;
        }
        for (path, key) in place.labels() {
            if !path.is_file() && state.store.exists(&key).await? {
                state.store.get_to_file(&key, &path).await?;
            }
        }
        let setup = LabelSetup {
            data: frames,
            camera: CAMERA.into(),
            model: guessers.0,
            before: guessers.1,
            out: place.labels()[0].0.clone(),
            propose: PROPOSE,
            held_out: HELD_OUT,
            device: state.labelling.device,
            private_paths: true,
        };
        let shared = slot.labels.clone();
        let session =
            tokio::task::spawn_blocking(move || LabelSession::open_sharing(&setup, shared))
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))??;
        anyhow::Ok(Arc::new(session))
    }
    .await
    .map_err(|e| {
        tracing::error!("labelling {rec} with {module}: {e:#}");
        // What is wrong with the recording is the user's to know; anything else names the
        // server's files, and its log has it.
        let why = match e.downcast_ref::<Imported>() {
            Some(Imported(line)) => line.clone(),
            None if crate::store::is_storage_full(&e) => "the server's storage is full".into(),
            None => "the server's log says why".into(),
        };
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("recording {rec}: cannot be labelled: {why}"),
        )
    })?;
    slot.labels.get_or_insert_with(|| made.labels());
    slot.sessions.insert(version, made.clone());
    Ok(made)
}

/// Why a recording did not import, as one line naming no server path.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Imported(String);

/// Imports the recording into `dir/recording` (staged beside it, moved in when whole).
async fn import(
    state: &Shared,
    recording: &crate::db::RecordingRow,
    dir: &std::path::Path,
    task: &str,
) -> anyhow::Result<()> {
    let kind = RecordingKind::parse(&recording.kind)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // A folder of this import's own: one cut off (its server stopped) leaves only that.
    let staging = dir.join(format!(".importing-{}", crate::ids::random_hex(6)));
    std::fs::create_dir_all(&staging)
        .with_context(|| format!("cannot create {}", staging.display()))?;
    let local = staging.join(format!("input.{}", kind.name()));
    state
        .store
        .get_to_file(&recording.store_key, &local)
        .await?;
    let (staging_in, dir_in, task, id) = (
        staging.clone(),
        dir.to_path_buf(),
        task.to_string(),
        recording.id.clone(),
    );
    let result = tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
        let source = if kind.is_archive() {
            let unpacked = staging_in.join("unpacked");
            crate::archive::extract(&local, kind, &unpacked)?;
            crate::archive::recording_root(&unpacked)?
        } else {
            local
        };
        let episode = staging_in.join("recording");
        let target = Recording {
            out: episode.clone(),
            camera: CAMERA.into(),
            task,
            embodiment: "human".into(),
            camera_pose: None,
            clean_plate: CleanPlateSource::None,
            // Only the frames are wanted here, not where the camera stood.
            board: watchlearn_pipeline::import::BoardChoice::Off,
            board_frames: 0,
        };
        let progress = watchlearn_pipeline::progress::NoProgress;
        if kind.is_archive() {
            watchlearn_pipeline::import::folder(&source, &target, 20.0, &progress)
        } else {
            watchlearn_pipeline::import::bag(&source, &target, &progress)
        }
        .with_context(|| format!("recording {id}"))?;
        std::fs::rename(&episode, dir_in.join("recording"))
            .with_context(|| format!("cannot move the import into {}", dir_in.display()))?;
        Ok(())
    })
    .await
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _ = std::fs::remove_dir_all(&staging);
    result
}

/// After a change: the labels files as they are now, into the store.
async fn store_labels(state: &Shared, place: &Place) -> Result<(), ApiError> {
    for (path, key) in place.labels() {
        if path.is_file() {
            state.store.put_file(&key, &path).await.map_err(|e| {
                tracing::error!("labels into the store: {e:#}");
                let line = crate::jobs::failure_message(&e, &state.labelling.dir, &state.store);
                ApiError::new(
                    StatusCode::INTERNAL_SERVER_ERROR,
                    format!("saved on this server but not in the store: {line}"),
                )
            })?;
        }
    }
    Ok(())
}

/// `GET /label/{rec}/{module}`: the page is at the folder's URL (its links are relative).
pub async fn redirect(
    UrlPath((rec, module)): UrlPath<(String, String)>,
) -> Result<Redirect, ApiError> {
    let (rec, module) = checked(&rec, &module)?;
    Ok(Redirect::permanent(&format!("/label/{rec}/{module}/")))
}

/// `GET /label/{rec}/{module}/`: the page, once the recording and module are known to exist
/// for the caller (the frames are made when the page asks for them).
pub async fn page(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module)): UrlPath<(String, String)>,
) -> Result<Response, ApiError> {
    let (rec, module) = checked(&rec, &module)?;
    crate::api::visible_recording(&state, &p, rec).await?;
    let path = state.module_path.clone();
    let name = module.to_string();
    tokio::task::spawn_blocking(move || installed(&name, &path))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))??;
    Ok(crate::label::index().await.into_response())
}

pub async fn frames(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module)): UrlPath<(String, String)>,
) -> Result<Response, ApiError> {
    let (session, place) = session(&state, &p, &rec, &module).await?;
    let mut listed = session.frames_json();
    // The files by the names they are downloaded as, not the server's paths.
    let [labels, held_out] = place.labels();
    for (field, (path, _)) in [("out", labels), ("held_out_out", held_out)] {
        listed[field] = path.file_name().map(|n| n.to_string_lossy()).into();
    }
    Ok(Json(listed).into_response())
}

pub async fn image(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module, index)): UrlPath<(String, String, String)>,
) -> Result<Response, ApiError> {
    let (session, _) = session(&state, &p, &rec, &module).await?;
    Ok(session.image(&index).await)
}

pub async fn put_label(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module, index)): UrlPath<(String, String, String)>,
    body: Result<Json<[Point; 3]>, JsonRejection>,
) -> Result<Response, ApiError> {
    let (session, place) = session(&state, &p, &rec, &module).await?;
    let answer = session.put(&index, body);
    if answer.status().is_success() {
        store_labels(&state, &place).await?;
    }
    Ok(answer)
}

pub async fn delete_label(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module, index)): UrlPath<(String, String, String)>,
) -> Result<Response, ApiError> {
    let (session, place) = session(&state, &p, &rec, &module).await?;
    let answer = session.delete(&index);
    if answer.status().is_success() {
        store_labels(&state, &place).await?;
    }
    Ok(answer)
}

pub async fn check(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module)): UrlPath<(String, String)>,
) -> Result<Response, ApiError> {
    let (session, _) = session(&state, &p, &rec, &module).await?;
    Ok(crate::label::check(session).await)
}

/// `GET /label/{rec}/{module}/{file}`: `labels.json` or `labels.held-out.json` as saved
/// (image paths relative to it: beside the imported recording's `recording/` folder).
pub async fn labels_file(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module, file)): UrlPath<(String, String, String)>,
) -> Result<Response, ApiError> {
    let (session, _) = session(&state, &p, &rec, &module).await?;
    Ok(session.labels_file(&file).await)
}
