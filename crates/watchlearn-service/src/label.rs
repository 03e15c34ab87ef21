//! The labelling page (`watchlearn label`): a person corrects a keypoint model's guesses on
//! frames of their own recording, and the labels are saved as COCO keypoint JSON as they go,
//! so that the module can be fine-tuned on that person's hand (`keypoints train --data
//! labels.json --init-model MODULE`).
//!
//! The frames come from episodes (one camera's colour frames) or an image folder. The model's
//! guesses are placed as draggable points; the frames it is least sure of, spread over the
//! recording, come first. Every change is written at once (temporary file, then rename), and
//! a labels file already there is read back on start, so closing the browser loses nothing.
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
use axum::extract::{Path as UrlPath, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde::{Deserialize, Serialize};
use watchlearn_data::{KEYPOINT_NAMES, LabelledImage, LabelledKeypoint};

/// What `watchlearn label` was asked for.
#[derive(Debug, Clone)]
pub struct LabelOptions {
    /// Episodes (or a folder of them), or a folder of images.
    pub data: PathBuf,
    /// The episodes' camera.
    pub camera: String,
    /// A `keypoints train` run or a module's keypoint model, whose guesses are placed.
    pub model: PathBuf,
    /// The COCO keypoint file written (and read back, if there).
    pub out: PathBuf,
    /// How many frames to propose first.
    pub propose: usize,
    pub listen: SocketAddr,
    pub device: tch::Device,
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
}

/// A keypoint as the page sends it: where, and whether it is seen.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub visible: bool,
}

struct LabelState {
    frames: Vec<Frame>,
    /// The page's order: the proposed frames (in recording order), then the rest.
    order: Vec<usize>,
    labels: Mutex<BTreeMap<usize, [Point; 3]>>,
    out: PathBuf,
    camera: String,
}

type Shared = Arc<LabelState>;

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

impl LabelState {
    fn open(options: &LabelOptions) -> anyhow::Result<Self> {
        let listed = list_frames(&options.data, &options.camera)?;
        let paths: Vec<PathBuf> = listed.iter().map(|(p, _)| p.clone()).collect();
        let guesses =
            watchlearn_pipeline::keypoints::predict_frames(&options.model, &paths, options.device)?;
        let mut frames = Vec::with_capacity(listed.len());
        for ((rgb, group), guess) in listed.into_iter().zip(guesses) {
            let (width, height) = image::image_dimensions(&rgb)
                .with_context(|| format!("cannot read image {}", rgb.display()))?;
            frames.push(Frame {
                name: rgb
                    .strip_prefix(&options.data)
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
            });
        }
        let uncertainty: Vec<f64> = frames.iter().map(|f| f.uncertainty).collect();
        let proposed =
            watchlearn_pipeline::keypoints::propose_frames(&uncertainty, options.propose);
        for &i in &proposed {
            frames[i].proposed = true;
        }
        let order = proposed
            .iter()
            .copied()
            .chain((0..frames.len()).filter(|i| !frames[*i].proposed))
            .collect();
        let labels = if options.out.is_file() {
            read_back(&options.out, &frames)?
        } else {
            BTreeMap::new()
        };
        Ok(Self {
            frames,
            order,
            labels: Mutex::new(labels),
            out: options.out.clone(),
            camera: options.camera.clone(),
        })
    }

    /// Writes every label so far (temporary file, then rename).
    fn save(&self, labels: &BTreeMap<usize, [Point; 3]>) -> anyhow::Result<()> {
        let mut images = Vec::new();
        let mut sizes = Vec::new();
        for (&i, points) in labels {
            let frame = &self.frames[i];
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
            });
            sizes.push((frame.width, frame.height));
        }
        let dir = std::path::absolute(self.out.parent().unwrap_or(Path::new(".")))?;
        let coco = watchlearn_data::to_coco_keypoints(&images, &sizes, &dir);
        watchlearn_data::write_coco_keypoints(&coco, &self.out)?;
        Ok(())
    }
}

/// The labels of an earlier session, matched to this session's frames by file.
fn read_back(out: &Path, frames: &[Frame]) -> anyhow::Result<BTreeMap<usize, [Point; 3]>> {
    let by_file: BTreeMap<PathBuf, usize> = frames
        .iter()
        .enumerate()
        .filter_map(|(i, f)| std::path::absolute(&f.rgb).ok().map(|p| (p, i)))
        .collect();
    let mut labels = BTreeMap::new();
    for image in watchlearn_data::read_coco_keypoints(out)? {
        let Some(&i) = std::path::absolute(&image.rgb)
            .ok()
            .and_then(|p| by_file.get(&p))
        else {
            bail!(
                "{}: labels {} which is not among the frames given; label into another file",
                out.display(),
                image.rgb.display()
            );
        };
        if image.keypoints.len() != 3 {
            bail!(
                "{}: {} keypoints per image, expected 3",
                out.display(),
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

/// The page and its API over the frames of `options`.
pub fn router(options: &LabelOptions) -> anyhow::Result<Router> {
    let state: Shared = Arc::new(LabelState::open(options)?);
    Ok(Router::new()
        .route("/", get(index))
        .route("/api/frames", get(frames))
        .route("/frames/{index}", get(frame_image))
        .route(
            "/api/labels/{index}",
            axum::routing::put(put_label).delete(delete_label),
        )
        .with_state(state))
}

/// Serves the labelling page until SIGINT or SIGTERM.
pub async fn serve(options: LabelOptions) -> anyhow::Result<()> {
    let app = router(&options)?;
    let listener = tokio::net::TcpListener::bind(options.listen)
        .await
        .with_context(|| format!("cannot listen on {}", options.listen))?;
    let address = listener.local_addr()?;
    if options.announce {
        println!("listening on http://{address}");
    }
    tracing::info!(
        "labelling page on http://{address}, labels in {}",
        options.out.display()
    );
    axum::serve(listener, app)
        .with_graceful_shutdown(crate::shutdown_signal())
        .await?;
    Ok(())
}

fn error(status: StatusCode, message: String) -> Response {
    (status, Json(serde_json::json!({ "error": message }))).into_response()
}

fn frame_at(state: &LabelState, index: &str) -> Result<usize, Response> {
    index
        .parse::<usize>()
        .ok()
        .filter(|&i| i < state.frames.len())
        .ok_or_else(|| error(StatusCode::NOT_FOUND, format!("frame {index}: not found")))
}

async fn frames(State(state): State<Shared>) -> Response {
    let labels = state.labels.lock().expect("not poisoned").clone();
    let list: Vec<serde_json::Value> = state
        .order
        .iter()
        .map(|&i| {
            let f = &state.frames[i];
            serde_json::json!({
                "index": i,
                "name": f.name,
                "width": f.width,
                "height": f.height,
                "guess": f.guess,
                "uncertainty": f.uncertainty,
                "proposed": f.proposed,
                "label": labels.get(&i),
            })
        })
        .collect();
    Json(serde_json::json!({
        "keypoints": KEYPOINT_NAMES,
        "out": state.out.display().to_string(),
        "frames": list,
    }))
    .into_response()
}

async fn frame_image(State(state): State<Shared>, UrlPath(index): UrlPath<String>) -> Response {
    let i = match frame_at(&state, &index) {
        Ok(i) => i,
        Err(r) => return r,
    };
    let path = &state.frames[i].rgb;
    match tokio::fs::read(path).await {
        Ok(bytes) => {
            let kind = match path.extension().and_then(|x| x.to_str()) {
                Some("jpg" | "jpeg") => "image/jpeg",
                _ => "image/png",
            };
            ([(header::CONTENT_TYPE, kind)], bytes).into_response()
        }
        Err(e) => error(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("{}: {e}", state.frames[i].name),
        ),
    }
}

async fn put_label(
    State(state): State<Shared>,
    UrlPath(index): UrlPath<String>,
    body: Result<Json<[Point; 3]>, axum::extract::rejection::JsonRejection>,
) -> Response {
    let i = match frame_at(&state, &index) {
        Ok(i) => i,
        Err(r) => return r,
    };
    let Ok(Json(points)) = body else {
        return error(
            StatusCode::UNPROCESSABLE_ENTITY,
            "expected [wrist, thumb_tip, index_tip] as {\"x\", \"y\", \"visible\"}".into(),
        );
    };
    let frame = &state.frames[i];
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
    update(&state, |labels| {
        labels.insert(i, points);
    })
}

async fn delete_label(State(state): State<Shared>, UrlPath(index): UrlPath<String>) -> Response {
    let i = match frame_at(&state, &index) {
        Ok(i) => i,
        Err(r) => return r,
    };
    update(&state, |labels| {
        labels.remove(&i);
    })
}

/// Changes the labels and saves them whole; on a failed save the change is undone, so what
/// the page is told matches the file.
fn update(state: &LabelState, change: impl FnOnce(&mut BTreeMap<usize, [Point; 3]>)) -> Response {
    let mut labels = state.labels.lock().expect("not poisoned");
    let before = labels.clone();
    change(&mut labels);
    match state.save(&labels) {
        Ok(()) => Json(serde_json::json!({ "labelled": labels.len() })).into_response(),
        Err(e) => {
            *labels = before;
            tracing::error!("cannot save the labels: {e:#}");
            error(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("cannot save the labels: {e:#}"),
            )
        }
    }
}

async fn index() -> Html<&'static str> {
    Html(include_str!("label.html"))
}
