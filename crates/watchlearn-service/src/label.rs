//! The labelling page (`watchlearn label`, and `/label/…` of the service): a person corrects
//! a keypoint model's guesses on frames of their own recording, and the labels are saved as
//! COCO keypoint JSON as they go, so that the module can be fine-tuned on that person's hand
//! (`keypoints train --data labels.json --init-model MODULE`, then `module pack MODULE
//! --keypoints RUN --as NEW`).
//!
//! The frames come from episodes (one camera's colour frames) or an image folder. The model's
//! guesses are placed as draggable points; the frames it is least sure of, spread over the
//! recording, come first, and some of them are held out: their labels go to a file of their
//! own (`labels.held-out.json`), never trained on, and give the page's before / after error
//! of a fine-tuned model against the model it started from. Every change is written at once
//! (temporary file, then rename), and labels files already there are read back on start, so
//! closing the browser loses nothing.
//!
//! It owns the page and its little API; the guesses come from `watchlearn_pipeline` and the
//! file format from `watchlearn_data`. No request value names a file: frames are numbered
//! from the list made at start.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::{Context, bail};
use axum::Json;
use axum::Router;
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path as UrlPath, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde::{Deserialize, Serialize};
use watchlearn_data::{KEYPOINT_NAMES, LabelledImage, LabelledKeypoint};
use watchlearn_pipeline::keypoints::{
    held_out_labels_path, held_out_of_proposed, predict_frames, propose_frames, run_origin,
};
use watchlearn_pipeline::modules::{ComponentKind, Module};

/// A keypoint model that guesses: a `keypoints train` run folder, and what the page calls it.
#[derive(Debug, Clone, PartialEq)]
pub struct Guesser {
    pub name: String,
    pub dir: PathBuf,
}

/// The model of `--module NAME` (its keypoint model, the module verified) or `--model RUN`,
/// and the model it was fine-tuned from where that can be found: the module it names as
/// `tuned_from` (the same version, by its manifest's SHA-256), or the run's `--init-model`.
pub fn guessers(
    module: Option<&str>,
    run: Option<&Path>,
    path: &[PathBuf],
) -> anyhow::Result<(Guesser, Option<Guesser>)> {
    let keypoints_of = |module: &Module| -> anyhow::Result<PathBuf> {
        module.verify()?;
        let Some(keypoints) = module.component(ComponentKind::Keypoints) else {
            bail!(
                "module {}: it has no keypoint model to guess with",
                module.manifest.name
            );
        };
        Ok(module.dir.join(&keypoints.path))
    };
    let folder_name = |dir: &Path| {
        dir.file_name().map_or_else(
            || dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    };
    match (module, run) {
        (_, Some(run)) => {
            let guesser = Guesser {
                name: folder_name(run),
                dir: run.to_path_buf(),
            };
            let before = run_origin(run)?
                .init_model
                .filter(|init| init.join("state.json").is_file())
                .map(|init| Guesser {
                    name: folder_name(&init),
                    dir: init,
                });
            Ok((guesser, before))
        }
        (Some(name), None) => {
            let found = Module::find(name, path)?;
            let guesser = Guesser {
                name: format!("{} version {}", found.manifest.name, found.manifest.version),
                dir: keypoints_of(&found)?,
            };
            let from = found
                .manifest
                .keypoints
                .as_ref()
                .and_then(|k| k.made.tuned_from.clone());
            let before = match from {
                None => None,
                Some(from) => match Module::find(&from.module, path) {
                    Ok(base)
                        if std::fs::read(base.dir.join("module.toml")).is_ok_and(|bytes| {
                            watchlearn_pipeline::stages::sha256_hex(&bytes) == from.manifest_sha256
                        }) =>
                    {
                        Some(Guesser {
                            name: format!("{} version {}", from.module, from.version),
                            dir: keypoints_of(&base)?,
                        })
                    }
                    _ => {
                        tracing::warn!(
                            "module {name} was fine-tuned from {} version {}, which is not in the \
                             module path as it was: no before / after",
                            from.module,
                            from.version
                        );
                        None
                    }
                },
            };
            Ok((guesser, before))
        }
        (None, None) => bail!("give --module NAME or --model RUN"),
    }
}

/// What a labelling session is over.
#[derive(Debug, Clone)]
pub struct LabelSetup {
    /// Episodes (or a folder of them), or a folder of images.
    pub data: PathBuf,
    /// The episodes' camera.
    pub camera: String,
    /// The model whose guesses are placed.
    pub model: Guesser,
    /// The model it was fine-tuned from: the page's before / after compares the two.
    pub before: Option<Guesser>,
    /// The COCO keypoint file written (and read back, if there); the held-out labels go to
    /// [`held_out_labels_path`] of it.
    pub out: PathBuf,
    /// How many frames to propose first for training.
    pub propose: usize,
    /// How many more to propose and hold out.
    pub held_out: usize,
    pub device: tch::Device,
    /// Errors the page is told name no file (the service's: its log has them whole).
    pub private_paths: bool,
}

/// What `watchlearn label` was asked for.
#[derive(Debug, Clone)]
pub struct LabelOptions {
    pub setup: LabelSetup,
    pub listen: SocketAddr,
    /// Print `listening on http://ADDR` once bound.
    pub announce: bool,
}

/// One frame to label.
#[derive(Debug, Clone, Serialize)]
struct Frame {
    #[serde(skip)]
    rgb: PathBuf,
    /// What the page shows as its name: the path below the data folder.
    name: String,
    group: String,
    width: u32,
    height: u32,
    guess: [[f64; 2]; 3],
    uncertainty: f64,
    proposed: bool,
    /// Its label goes to the held-out file.
    held_out: bool,
}

/// A keypoint as the page sends it: where, and whether it is seen.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub visible: bool,
}

/// A frame's label as saved: its points, and which file it is in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Label {
    pub points: [Point; 3],
    pub held_out: bool,
}

/// The labels of one set of frames, by frame: shared by every session over them (one per
/// guessing model), so that none of them writes a file without another's changes.
pub type SharedLabels = Arc<Mutex<BTreeMap<usize, Label>>>;

/// A labelling session: the frames, one model's guesses and the labels so far.
#[derive(Debug)]
pub struct LabelSession {
    /// Each frame; its `held_out` is this session's proposal, a label's own role wins.
    frames: Vec<Frame>,
    /// The page's order: the proposed frames (in recording order), then the rest.
    order: Vec<usize>,
    labels: SharedLabels,
    out: PathBuf,
    held_out_out: PathBuf,
    camera: String,
    model: Guesser,
    before: Option<Guesser>,
    /// The before model's guesses on held-out frames, made when first asked for.
    before_guesses: Mutex<BTreeMap<usize, [[f64; 2]; 3]>>,
    device: tch::Device,
    private_paths: bool,
}

/// The frames of `data`: one camera of each episode, or the images of a folder.
fn list_frames(data: &Path, camera: &str) -> anyhow::Result<Vec<(PathBuf, String)>> {
    if !data.is_dir() {
        bail!("{}: no such folder", data.display());
    }
    let episodes = if data.join("meta.json").is_file() {
        vec![data.to_path_buf()]
    } else {
        watchlearn_data::list_episodes(data)?
    };
    let mut frames = Vec::new();
    if !episodes.is_empty() {
        for dir in &episodes {
            let episode = watchlearn_data::Episode::open(dir)?;
            if episode.meta.camera(camera).is_none() {
                bail!("{}: no camera {camera}", dir.display());
            }
            let group = dir
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
            for t in 0..episode.len() {
                frames.push((episode.frame_path(camera, "rgb", t), group.clone()));
            }
        }
    } else {
        let mut images: Vec<PathBuf> = std::fs::read_dir(data)
            .with_context(|| format!("cannot list {}", data.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .is_some_and(|x| matches!(x.to_str(), Some("png" | "jpg" | "jpeg")))
            })
            .collect();
        images.sort();
        frames = images.into_iter().map(|p| (p, "images".into())).collect();
    }
    if frames.is_empty() {
        bail!(
            "{}: no frames (expected episodes with camera {camera}, or .png/.jpg images)",
            data.display()
        );
    }
    Ok(frames)
}

impl LabelSession {
    /// Lists the frames of `setup.data`, guesses on every one, proposes which to label and
    /// reads back labels files already there.
    pub fn open(setup: &LabelSetup) -> anyhow::Result<Self> {
        Self::open_sharing(setup, None)
    }

    /// [`LabelSession::open`], with the labels of another session over the same frames (and
    /// files) instead of reading them back.
    pub fn open_sharing(setup: &LabelSetup, shared: Option<SharedLabels>) -> anyhow::Result<Self> {
        let listed = list_frames(&setup.data, &setup.camera)?;
        let paths: Vec<PathBuf> = listed.iter().map(|(p, _)| p.clone()).collect();
        let guesses = predict_frames(&setup.model.dir, &paths, setup.device)?;
        let mut frames = Vec::with_capacity(listed.len());
        for ((rgb, group), guess) in listed.into_iter().zip(guesses) {
            let (width, height) = image::image_dimensions(&rgb)
                .with_context(|| format!("cannot read image {}", rgb.display()))?;
            frames.push(Frame {
                name: rgb
                    .strip_prefix(&setup.data)
                    .unwrap_or(&rgb)
                    .display()
                    .to_string(),
                rgb,
                group,
                width,
                height,
                guess: guess.uv,
                uncertainty: guess.uncertainty(f64::from(width.max(height))),
                proposed: false,
                held_out: false,
            });
        }
        let uncertainty: Vec<f64> = frames.iter().map(|f| f.uncertainty).collect();
        let proposed = propose_frames(&uncertainty, setup.propose + setup.held_out);
        let held_out = held_out_of_proposed(proposed.len(), setup.propose, setup.held_out);
        for (&i, &held) in proposed.iter().zip(&held_out) {
            frames[i].proposed = true;
            frames[i].held_out = held;
        }
        let held_out_out = held_out_labels_path(&setup.out);
        // Labels already made keep the role they were made in, whatever is proposed now (a
        // fine-tuned model proposes other frames).
        let labels = match shared {
            Some(shared) => shared,
            None => {
                let mut labels = BTreeMap::new();
                for (file, held_out) in [(&setup.out, false), (&held_out_out, true)] {
                    if file.is_file() {
                        for (i, points) in read_back(file, &frames)? {
                            if labels.insert(i, Label { points, held_out }).is_some() {
                                bail!(
                                    "{}: labels {} which {} labels too: a frame is either \
                                     trained on or held out",
                                    held_out_out.display(),
                                    frames[i].rgb.display(),
                                    setup.out.display()
                                );
                            }
                        }
                    }
                }
                Arc::new(Mutex::new(labels))
            }
        };
        let order = proposed
            .iter()
            .copied()
            .chain((0..frames.len()).filter(|i| !frames[*i].proposed))
            .collect();
        Ok(Self {
            frames,
            order,
            labels,
            out: setup.out.clone(),
            held_out_out,
            camera: setup.camera.clone(),
            model: setup.model.clone(),
            before: setup.before.clone(),
            before_guesses: Mutex::new(BTreeMap::new()),
            device: setup.device,
            private_paths: setup.private_paths,
        })
    }

    /// `GET labels.json` (the labels file's own name) or its held-out file: as saved.
    pub async fn labels_file(&self, name: &str) -> Response {
        let Some(path) = [&self.out, &self.held_out_out]
            .into_iter()
            .find(|p| p.file_name().is_some_and(|n| n == name))
        else {
            return error(StatusCode::NOT_FOUND, format!("{name}: not found"));
        };
        match tokio::fs::read(path).await {
            Ok(bytes) => (
                [
                    (header::CONTENT_TYPE, "application/json".to_string()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"{name}\""),
                    ),
                ],
                bytes,
            )
                .into_response(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => error(
                StatusCode::NOT_FOUND,
                format!("{name}: nothing labelled yet"),
            ),
            Err(e) => error(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("cannot read {name}: {e}"),
            ),
        }
    }

    /// The labels, shared with any other session over the same frames.
    pub fn labels(&self) -> SharedLabels {
        self.labels.clone()
    }

    /// Whether frame `i` is held out: its label's role, else this session's proposal.
    fn held_out(&self, labels: &BTreeMap<usize, Label>, i: usize) -> bool {
        labels
            .get(&i)
            .map_or(self.frames[i].held_out, |l| l.held_out)
    }

    /// Writes the labels of one role (trained on, or held out) whole: temporary file, then
    /// rename.
    fn save(&self, labels: &BTreeMap<usize, Label>, held_out: bool) -> anyhow::Result<()> {
        let mut images = Vec::new();
        let mut sizes = Vec::new();
        for (&i, label) in labels {
            let frame = &self.frames[i];
            if label.held_out != held_out {
                continue;
            }
            let points = &label.points;
            images.push(LabelledImage {
                rgb: std::path::absolute(&frame.rgb)?,
                depth: None,
                mask: None,
                plate: None,
                plate_mask: None,
                camera: self.camera.clone(),
                group: frame.group.clone(),
                keypoint_names: KEYPOINT_NAMES.iter().map(|n| n.to_string()).collect(),
                keypoints: points
                    .iter()
                    .map(|p| LabelledKeypoint {
                        uv: [p.x, p.y],
                        depth_m: 0.0,
                        visible: p.visible,
                    })
                    .collect(),
                hand_box: None,
            });
            sizes.push((frame.width, frame.height));
        }
        let file = if held_out {
            &self.held_out_out
        } else {
            &self.out
        };
        let dir = std::path::absolute(file.parent().unwrap_or(Path::new(".")))?;
        let coco = watchlearn_data::to_coco_keypoints(&images, &sizes, &dir);
        watchlearn_data::write_coco_keypoints(&coco, file)?;
        Ok(())
    }

    /// `GET api/frames`: every frame in the page's order, with its guesses and label.
    pub fn frames_json(&self) -> serde_json::Value {
        let labels = self.labels.lock().expect("not poisoned").clone();
        let list: Vec<serde_json::Value> = self
            .order
            .iter()
            .map(|&i| {
                let f = &self.frames[i];
                serde_json::json!({
                    "index": i,
                    "name": f.name,
                    "width": f.width,
                    "height": f.height,
                    "guess": f.guess,
                    "uncertainty": f.uncertainty,
                    "proposed": f.proposed,
                    "held_out": self.held_out(&labels, i),
                    "label": labels.get(&i).map(|l| l.points),
                })
            })
            .collect();
        serde_json::json!({
            "keypoints": KEYPOINT_NAMES,
            "model": self.model.name,
            "before": self.before.as_ref().map(|b| &b.name),
            "out": self.out.display().to_string(),
            "held_out_out": self.held_out_out.display().to_string(),
            "frames": list,
        })
    }

    fn frame_at(&self, index: &str) -> Result<usize, Response> {
        index
            .parse::<usize>()
            .ok()
            .filter(|&i| i < self.frames.len())
            .ok_or_else(|| error(StatusCode::NOT_FOUND, format!("frame {index}: not found")))
    }

    /// `GET frames/{index}`: the frame's image.
    pub async fn image(&self, index: &str) -> Response {
        let i = match self.frame_at(index) {
            Ok(i) => i,
            Err(r) => return r,
        };
        let path = &self.frames[i].rgb;
        match tokio::fs::read(path).await {
            Ok(bytes) => {
                let kind = match path.extension().and_then(|x| x.to_str()) {
                    Some("jpg" | "jpeg") => "image/jpeg",
                    _ => "image/png",
                };
                ([(header::CONTENT_TYPE, kind)], bytes).into_response()
            }
            Err(e) => self.failed(
                &format!("cannot read frame {}", self.frames[i].name),
                &anyhow::Error::from(e),
            ),
        }
    }

    /// `PUT api/labels/{index}`: the frame's three points, saved at once.
    pub fn put(&self, index: &str, body: Result<Json<[Point; 3]>, JsonRejection>) -> Response {
        let i = match self.frame_at(index) {
            Ok(i) => i,
            Err(r) => return r,
        };
        let Ok(Json(points)) = body else {
            return error(
                StatusCode::UNPROCESSABLE_ENTITY,
                "expected [wrist, thumb_tip, index_tip] as {\"x\", \"y\", \"visible\"}".into(),
            );
        };
        let frame = &self.frames[i];
        let inside = |p: &Point| {
            p.x.is_finite()
                && p.y.is_finite()
                && (0.0..=f64::from(frame.width)).contains(&p.x)
                && (0.0..=f64::from(frame.height)).contains(&p.y)
        };
        if !points.iter().all(inside) {
            return error(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!(
                    "frame {i}: a point outside the {}×{} image",
                    frame.width, frame.height
                ),
            );
        }
        self.update(i, |labels| {
            // A frame labelled before keeps its file; a new one goes where it was proposed.
            let held_out = labels
                .get(&i)
                .map_or(self.frames[i].held_out, |l| l.held_out);
            labels.insert(i, Label { points, held_out });
        })
    }

    /// `DELETE api/labels/{index}`: the frame is not labelled after all.
    pub fn delete(&self, index: &str) -> Response {
        let i = match self.frame_at(index) {
            Ok(i) => i,
            Err(r) => return r,
        };
        self.update(i, |labels| {
            labels.remove(&i);
        })
    }

    /// Changes frame `i`'s label and saves the file it belongs in whole; on a failed save the
    /// change is undone, so what the page is told matches the file.
    fn update(&self, i: usize, change: impl FnOnce(&mut BTreeMap<usize, Label>)) -> Response {
        let mut labels = self.labels.lock().expect("not poisoned");
        let before = labels.clone();
        let role = self.held_out(&labels, i);
        change(&mut labels);
        match self.save(&labels, role) {
            Ok(()) => Json(serde_json::json!({
                "labelled": labels.len(),
                "held_out": labels.values().filter(|l| l.held_out).count(),
            }))
            .into_response(),
            Err(e) => {
                *labels = before;
                tracing::error!("cannot save the labels: {e:#}");
                self.failed("cannot save the labels", &e)
            }
        }
    }

    /// The page's answer to a failure: the error whole, or for a service one line that
    /// names no file (507 when the disk is full).
    fn failed(&self, what: &str, e: &anyhow::Error) -> Response {
        if !self.private_paths {
            return error(StatusCode::INTERNAL_SERVER_ERROR, format!("{what}: {e:#}"));
        }
        if crate::store::is_storage_full(e) {
            error(
                StatusCode::INSUFFICIENT_STORAGE,
                format!("{what}: the server's storage is full (nothing was kept)"),
            )
        } else {
            error(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("{what} (the server's log says why)"),
            )
        }
    }

    /// The 2D error of each model on the labelled held-out frames: the page's model, and the
    /// one it was fine-tuned from (guessing on them when first asked).
    pub fn check(&self) -> anyhow::Result<serde_json::Value> {
        let (held, held_out_frames) = {
            let labels = self.labels.lock().expect("not poisoned");
            let held: Vec<(usize, [Point; 3])> = labels
                .iter()
                .filter(|(_, l)| l.held_out)
                .map(|(i, l)| (*i, l.points))
                .collect();
            let frames = (0..self.frames.len())
                .filter(|&i| self.held_out(&labels, i))
                .count();
            (held, frames)
        };
        let mut rows = Vec::new();
        if let Some(before) = &self.before {
            let mut cache = self.before_guesses.lock().expect("not poisoned");
            let missing: Vec<usize> = held
                .iter()
                .map(|(i, _)| *i)
                .filter(|i| !cache.contains_key(i))
                .collect();
            if !missing.is_empty() {
                let paths: Vec<PathBuf> = missing
                    .iter()
                    .map(|&i| self.frames[i].rgb.clone())
                    .collect();
                let guesses = predict_frames(&before.dir, &paths, self.device)
                    .with_context(|| format!("the model before, {}", before.name))?;
                for (i, g) in missing.into_iter().zip(guesses) {
                    cache.insert(i, g.uv);
                }
            }
            rows.push(errors_row("before", &before.name, &held, |i| cache[&i]));
        }
        rows.push(errors_row("now", &self.model.name, &held, |i| {
            self.frames[i].guess
        }));
        Ok(serde_json::json!({
            "held_out_labelled": held.len(),
            "held_out_frames": held_out_frames,
            "rows": rows,
        }))
    }
}

/// One model's row of the held-out check: each keypoint's mean and median distance from the
/// label, over the frames where it is visible.
fn errors_row(
    role: &str,
    model: &str,
    held: &[(usize, [Point; 3])],
    guess: impl Fn(usize) -> [[f64; 2]; 3],
) -> serde_json::Value {
    let keypoints: Vec<serde_json::Value> = (0..3)
        .map(|k| {
            let mut d: Vec<f64> = held
                .iter()
                .filter(|(_, p)| p[k].visible)
                .map(|(i, p)| {
                    let [u, v] = guess(*i)[k];
                    (u - p[k].x).hypot(v - p[k].y)
                })
                .collect();
            d.sort_by(f64::total_cmp);
            let mean = (!d.is_empty()).then(|| d.iter().sum::<f64>() / d.len() as f64);
            let median = (!d.is_empty()).then(|| {
                let n = d.len();
                if n % 2 == 1 {
                    d[n / 2]
                } else {
                    (d[n / 2 - 1] + d[n / 2]) / 2.0
                }
            });
            serde_json::json!({
                "name": KEYPOINT_NAMES[k],
                "count": d.len(),
                "mean_px": mean,
                "median_px": median,
            })
        })
        .collect();
    serde_json::json!({ "role": role, "model": model, "keypoints": keypoints })
}

/// The labels of an earlier session in `file`, matched to this session's frames by file.
fn read_back(file: &Path, frames: &[Frame]) -> anyhow::Result<BTreeMap<usize, [Point; 3]>> {
    let by_file: BTreeMap<PathBuf, usize> = frames
        .iter()
        .enumerate()
        .filter_map(|(i, f)| std::path::absolute(&f.rgb).ok().map(|p| (p, i)))
        .collect();
    let mut labels = BTreeMap::new();
    for image in watchlearn_data::read_coco_keypoints(file)? {
        let Some(&i) = std::path::absolute(&image.rgb)
            .ok()
            .and_then(|p| by_file.get(&p))
        else {
            bail!(
                "{}: labels {} which is not among the frames given; label into another file",
                file.display(),
                image.rgb.display()
            );
        };
        if image.keypoints.len() != 3 {
            bail!(
                "{}: {} keypoints per image, expected 3",
                file.display(),
                image.keypoints.len()
            );
        }
        let point = |k: &LabelledKeypoint| Point {
            x: k.uv[0],
            y: k.uv[1],
            visible: k.visible,
        };
        labels.insert(
            i,
            [
                point(&image.keypoints[0]),
                point(&image.keypoints[1]),
                point(&image.keypoints[2]),
            ],
        );
    }
    Ok(labels)
}

type Shared = Arc<LabelSession>;

/// The page and its API over a session (the service nests the same under `/label/…/`).
pub fn session_router(session: Shared) -> Router {
    Router::new()
        .route("/", get(index))
        .route(
            "/api/frames",
            get(|State(s): State<Shared>| async move { Json(s.frames_json()) }),
        )
        .route(
            "/frames/{index}",
            get(
                |State(s): State<Shared>, UrlPath(i): UrlPath<String>| async move {
                    s.image(&i).await
                },
            ),
        )
        .route(
            "/api/labels/{index}",
            axum::routing::put(
                |State(s): State<Shared>,
                 UrlPath(i): UrlPath<String>,
                 body: Result<Json<[Point; 3]>, JsonRejection>| async move { s.put(&i, body) },
            )
            .delete(
                |State(s): State<Shared>, UrlPath(i): UrlPath<String>| async move { s.delete(&i) },
            ),
        )
        .route(
            "/api/check",
            get(|State(s): State<Shared>| async move { check(s).await }),
        )
        .route(
            "/{file}",
            get(
                |State(s): State<Shared>, UrlPath(file): UrlPath<String>| async move {
                    s.labels_file(&file).await
                },
            ),
        )
        .with_state(session)
}

/// `GET api/check`, off the async threads (the before model guesses on first asking).
pub async fn check(session: Shared) -> Response {
    let checked = session.clone();
    match tokio::task::spawn_blocking(move || checked.check()).await {
        Ok(Ok(value)) => Json(value).into_response(),
        Ok(Err(e)) => {
            tracing::error!("cannot check the held-out frames: {e:#}");
            session.failed("cannot check the held-out frames", &e)
        }
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, format!("{e}")),
    }
}

/// The page and its API over the frames of `setup`.
pub fn router(setup: &LabelSetup) -> anyhow::Result<Router> {
    Ok(session_router(Arc::new(LabelSession::open(setup)?)))
}

/// Serves the labelling page until SIGINT or SIGTERM.
pub async fn serve(options: LabelOptions) -> anyhow::Result<()> {
    let setup = options.setup.clone();
    let app = tokio::task::spawn_blocking(move || router(&setup)).await??;
    let listener = tokio::net::TcpListener::bind(options.listen)
        .await
        .with_context(|| format!("cannot listen on {}", options.listen))?;
    let address = listener.local_addr()?;
    if options.announce {
        println!("listening on http://{address}");
    }
    tracing::info!(
        "labelling page on http://{address}, labels in {} (held out: {})",
        options.setup.out.display(),
        held_out_labels_path(&options.setup.out).display()
    );
    axum::serve(listener, app)
        .with_graceful_shutdown(crate::shutdown_signal())
        .await?;
    Ok(())
}

fn error(status: StatusCode, message: String) -> Response {
    (status, Json(serde_json::json!({ "error": message }))).into_response()
}

/// The page (its URLs are relative, so that it works wherever it is nested).
pub async fn index() -> Html<&'static str> {
    Html(include_str!("label.html"))
}
