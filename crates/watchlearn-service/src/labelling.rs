//! The labelling page under the service's UI: `/label/{recording}/{module}/` is the page of
//! `watchlearn label` over an uploaded recording, guessed by a module's keypoint model, for
//! the user who opens it. The recording is imported once (as a job's convert stage imports
//! it) into the server's work folder; every saved change is also written to the store, so
//! the labels outlive the work folder and follow the user to another server of the same
//! database and store. `labels.json` and `labels.held-out.json` are downloaded from the
//! same folder of URLs, for `keypoints train --data` and `module pack --keypoints`.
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
use tokio::sync::OnceCell;
use watchlearn_pipeline::import::{CleanPlateSource, Recording};

use crate::api::{ApiError, Auth, Shared};
use crate::archive::RecordingKind;
use crate::label::{LabelSession, LabelSetup, Point};

/// How many frames the page proposes for training and holds out (as `watchlearn label`).
const PROPOSE: usize = 40;
const HELD_OUT: usize = 10;
/// The camera an imported recording's frames are under.
const CAMERA: &str = "front";

/// The open labelling sessions, one per user, recording and module, made when first asked.
#[derive(Debug)]
pub struct Labelling {
    sessions: Mutex<HashMap<String, Arc<OnceCell<Arc<LabelSession>>>>>,
    /// Where recordings are imported and labels kept while they are labelled.
    dir: PathBuf,
    device: tch::Device,
}

impl Labelling {
    pub fn new(dir: PathBuf, device: tch::Device) -> Self {
        Self {
            sessions: Mutex::new(HashMap::new()),
            dir,
            device,
        }
    }
}

/// A session's place: its folder here and its labels' keys in the store.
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

/// The session of `p` on recording `rec` with `module`, made (imported, guessed on, labels
/// fetched from the store) on first use.
async fn session(
    state: &Shared,
    p: &crate::auth::Principal,
    rec: &str,
    module: &str,
) -> Result<(Arc<LabelSession>, Place), ApiError> {
    let recording = crate::api::visible_recording(state, p, rec).await?;
    let found = {
        let path = state.module_path.clone();
        let name = module.to_string();
        tokio::task::spawn_blocking(move || module_guessers(&name, &path))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    }
    .map_err(|e| ApiError::new(StatusCode::NOT_FOUND, crate::error_line(&e)))?;
    // Token names are letters, digits, '-', '_' and '.'; ids and module names were checked.
    let place = Place {
        dir: state.labelling.dir.join(&p.name).join(rec).join(module),
        key: format!("labels/{}/{rec}/{module}", p.name),
    };
    let cell = state
        .labelling
        .sessions
        .lock()
        .expect("not poisoned")
        .entry(format!("{}/{rec}/{module}", p.name))
        .or_default()
        .clone();
    let session = cell
        .get_or_try_init(|| async {
            let frames = place.dir.join("recording");
            if !frames.is_dir() {
                import(state, &recording, &place.dir, &found.0).await?;
            }
            for (path, key) in place.labels() {
                if !path.is_file() && state.store.exists(&key).await? {
                    state.store.get_to_file(&key, &path).await?;
                }
            }
            let setup = LabelSetup {
                data: frames,
                camera: CAMERA.into(),
                model: found.1,
                before: found.2,
                out: place.labels()[0].0.clone(),
                propose: PROPOSE,
                held_out: HELD_OUT,
                device: state.labelling.device,
            };
            let session = tokio::task::spawn_blocking(move || LabelSession::open(&setup))
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))??;
            anyhow::Ok(Arc::new(session))
        })
        .await
        .map_err(|e| {
            tracing::error!("labelling {rec} with {module}: {e:#}");
            let line = crate::jobs::failure_message(&e, &state.labelling.dir, &state.store);
            ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("recording {rec}: cannot be labelled: {line}"),
            )
        })?
        .clone();
    Ok((session, place))
}

/// The module's task (the first it is for) and its guessers, or why it cannot guess.
#[allow(clippy::type_complexity)]
fn module_guessers(
    name: &str,
    path: &[PathBuf],
) -> anyhow::Result<(String, crate::label::Guesser, Option<crate::label::Guesser>)> {
    let module = watchlearn_pipeline::modules::Module::find(name, path)?;
    let task = module
        .manifest
        .tasks
        .first()
        .map_or("place", |t| t.name())
        .to_string();
    let (model, before) = crate::label::guessers(Some(name), None, path)?;
    Ok((task, model, before))
}

/// Imports the recording into `dir/recording` (staged beside it, moved in when whole).
async fn import(
    state: &Shared,
    recording: &crate::db::RecordingRow,
    dir: &std::path::Path,
    task: &str,
) -> anyhow::Result<()> {
    let kind = RecordingKind::parse(&recording.kind)?;
    let staging = dir.join(".importing");
    if staging.exists() {
        std::fs::remove_dir_all(&staging)?;
    }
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
pub async fn redirect(UrlPath((rec, module)): UrlPath<(String, String)>) -> Redirect {
    Redirect::permanent(&format!("/label/{rec}/{module}/"))
}

/// `GET /label/{rec}/{module}/`: the page, once the recording and module are known to exist
/// for the caller (the frames are made when the page asks for them).
pub async fn page(
    State(state): State<Shared>,
    Auth(p): Auth,
    UrlPath((rec, module)): UrlPath<(String, String)>,
) -> Result<Response, ApiError> {
    crate::api::visible_recording(&state, &p, &rec).await?;
    let path = state.module_path.clone();
    let name = module.clone();
    tokio::task::spawn_blocking(move || watchlearn_pipeline::modules::Module::find(&name, &path))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .map_err(|e| ApiError::new(StatusCode::NOT_FOUND, crate::error_line(&e)))?;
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
