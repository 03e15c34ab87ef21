//! The keypoint path for real hands: MediaPipe's hand landmark model (`hand_landmark_full`,
//! 21 points, Apache-2.0; the tflite inside the PyPI wheel `mediapipe==0.10.21`, converted to
//! ONNX by `scripts/setup-handlandmark`) run through ONNX Runtime. The paper's heat-map model
//! has only seen the simulator's hand; this one was trained by its makers on real hands.
//!
//! `ort` loads onnxruntime's own C library at run time (`load-dynamic`, the library of the
//! PyPI wheel `onnxruntime==1.31.1`), so nothing is downloaded while building and the same
//! binary runs where no such library is installed until this path is asked for.
//!
//! MediaPipe finds the hand with a palm detector, which does not convert to ONNX; here the
//! window comes from a hand box (a label's, or a search over the frame) and the model's own
//! presence score: the box's square is tried at four orientations and the most present kept,
//! then the window is made again from the landmarks twice, as MediaPipe's tracking does from
//! one frame to the next (`HandLandmarksToRectCalculator`, scale 2.0, shift −0.1).
//!
//! Owns the session, the oriented windows and their sampling. Must not read frames from
//! files: callers give images.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use image::RgbImage;

/// The model's input side, pixels.
pub const INPUT: usize = 224;
/// MediaPipe's landmarks of our three keypoints: wrist, thumb tip, index tip.
pub const KEYPOINTS: [usize; 3] = [0, 4, 8];
/// MediaPipe keeps a hand whose presence is above this.
pub const PRESENT: f64 = 0.5;
/// A hand box's square window: 1.4 × its longer side. MediaPipe tracks with a window 2.0 × the
/// box of the palm landmarks, which on an open hand reach about 0.7 of the hand's length
/// (chosen so, not fitted to any labelled image).
pub const BOX_SCALE: f64 = 1.4;
/// Landmark windows made from landmarks after the first (MediaPipe does one per frame).
pub const RECROPS: usize = 2;
/// A frame search's window sides, fractions of the frame's shorter side: a hand at arm's
/// length (a 640×480 frame's ≈ 150 px hand in a 1.4× window is 0.44 of its height) to close.
pub const SEARCH_SIDES: [f64; 3] = [0.9, 0.6, 0.4];
/// `HandLandmarksToRectCalculator`'s landmarks: wrist, thumb CMC–IP, the MCPs and PIPs.
const PALM: [usize; 12] = [0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18];

#[derive(Debug, thiserror::Error)]
pub enum LandmarkError {
    #[error(
        "{0}: missing (run `bash scripts/setup-handlandmark`, which converts MediaPipe's model from the PyPI wheel)"
    )]
    MissingModel(PathBuf),
    #[error(
        "{0}: onnxruntime's library is missing (run `bash scripts/setup-handlandmark`, or set ORT_DYLIB_PATH)"
    )]
    MissingRuntime(PathBuf),
    #[error("{path}: cannot load onnxruntime: {reason}")]
    Runtime { path: PathBuf, reason: String },
    #[error("{path}: not a hand landmark model: {reason}")]
    BadModel { path: PathBuf, reason: String },
    #[error("hand landmark model: {0}")]
    Inference(String),
}

/// A square window of an image turned by `angle` (radians; its x axis is (cos, sin) in the
/// image, y down), in continuous pixels (a pixel's centre at index + 0.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedWindow {
    pub centre: [f64; 2],
    pub side: f64,
    pub angle: f64,
}

impl OrientedWindow {
    /// The upright square of [`BOX_SCALE`] × a hand box (x, y, w, h), turned by `angle`.
    pub fn around_box(hand_box: [f64; 4], angle: f64) -> Self {
        Self {
            centre: [
                hand_box[0] + hand_box[2] / 2.0,
                hand_box[1] + hand_box[3] / 2.0,
            ],
            side: BOX_SCALE * hand_box[2].max(hand_box[3]),
            angle,
        }
    }

    /// MediaPipe's next window from 21 landmarks (image pixels): the box of the palm
    /// landmarks in the hand's own frame (wrist towards the middle MCP is up), its centre
    /// shifted by −0.1 of its height, its longer side doubled.
    pub fn from_landmarks(points: &[[f64; 2]; 21]) -> Self {
        let p: Vec<[f64; 2]> = PALM.iter().map(|&i| points[i]).collect();
        let [x0, y0] = p[0];
        // Indices into the palm subset, as the calculator has them: MCPs of index (4),
        // middle (6) and ring (8).
        let x1 = ((p[4][0] + p[8][0]) / 2.0 + p[6][0]) / 2.0;
        let y1 = ((p[4][1] + p[8][1]) / 2.0 + p[6][1]) / 2.0;
        let mut angle = std::f64::consts::FRAC_PI_2 - (-(y1 - y0)).atan2(x1 - x0);
        angle -= std::f64::consts::TAU
            * ((angle + std::f64::consts::PI) / std::f64::consts::TAU).floor();
        let (lo0, hi0) = bounds(&p);
        let c0 = [(lo0[0] + hi0[0]) / 2.0, (lo0[1] + hi0[1]) / 2.0];
        let upright: Vec<[f64; 2]> = p
            .iter()
            .map(|q| rotate([q[0] - c0[0], q[1] - c0[1]], -angle))
            .collect();
        let (lo, hi) = bounds(&upright);
        let (w, h) = (hi[0] - lo[0], hi[1] - lo[1]);
        let mid = rotate(
            [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0 - 0.1 * h],
            angle,
        );
        Self {
            centre: [c0[0] + mid[0], c0[1] + mid[1]],
            side: 2.0 * w.max(h),
            angle,
        }
    }

    /// The window as the model's input: 1×3×224×224 RGB in [0, 1], each pixel the bilinear
    /// sample at its centre, the image's edge repeated beyond it (as MediaPipe's CPU
    /// `ImageToTensor` does). Written here because no crate at hand samples a rotated window
    /// into a planar float tensor.
    pub fn sample(&self, image: &RgbImage) -> Vec<f32> {
        let (w, h) = (image.width() as i64, image.height() as i64);
        let raw = image.as_raw();
        let scale = self.side / INPUT as f64;
        let (sin, cos) = self.angle.sin_cos();
        let plane = INPUT * INPUT;
        let mut out = vec![0f32; 3 * plane];
        for i in 0..INPUT {
            for j in 0..INPUT {
                let cx = (j as f64 + 0.5 - INPUT as f64 / 2.0) * scale;
                let cy = (i as f64 + 0.5 - INPUT as f64 / 2.0) * scale;
                // Continuous image point, then pixel-index space for the bilinear weights.
                let x = self.centre[0] + cos * cx - sin * cy - 0.5;
                let y = self.centre[1] + sin * cx + cos * cy - 0.5;
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let at = |xi: i64, yi: i64, c: usize| {
                    let xi = xi.clamp(0, w - 1) as usize;
                    let yi = yi.clamp(0, h - 1) as usize;
                    f64::from(raw[(yi * w as usize + xi) * 3 + c])
                };
                let (x0, y0) = (x0 as i64, y0 as i64);
                for c in 0..3 {
                    let top = at(x0, y0, c) * (1.0 - fx) + at(x0 + 1, y0, c) * fx;
                    let bottom = at(x0, y0 + 1, c) * (1.0 - fx) + at(x0 + 1, y0 + 1, c) * fx;
                    out[c * plane + i * INPUT + j] =
                        ((top * (1.0 - fy) + bottom * fy) / 255.0) as f32;
                }
            }
        }
        out
    }

    /// A point of the model's input (0–224 px), in the image's pixels.
    pub fn to_image(&self, uv: [f64; 2]) -> [f64; 2] {
        let c = [
            (uv[0] / INPUT as f64 - 0.5) * self.side,
            (uv[1] / INPUT as f64 - 0.5) * self.side,
        ];
        let r = rotate(c, self.angle);
        [self.centre[0] + r[0], self.centre[1] + r[1]]
    }
}

fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn rotate(v: [f64; 2], angle: f64) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

fn bounds(points: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in points {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// One hand's landmarks as the model found them in a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandLandmarks {
    /// The 21 landmarks, image pixels (continuous).
    pub points: [[f64; 2]; 21],
    /// The model's hand presence, 0–1.
    pub presence: f64,
    /// The window they were found in.
    pub window: OrientedWindow,
}

impl HandLandmarks {
    /// Our three keypoints (wrist, thumb tip, index tip), each with the presence as its
    /// confidence.
    pub fn keypoints(&self) -> [([f64; 2], f64); 3] {
        KEYPOINTS.map(|i| (self.points[i], self.presence))
    }
}

/// The landmark model, loaded.
pub struct HandLandmarker {
    session: Mutex<ort::session::Session>,
    model: PathBuf,
}

impl std::fmt::Debug for HandLandmarker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HandLandmarker({})", self.model.display())
    }
}

/// Where onnxruntime's library is: `ORT_DYLIB_PATH` if set, else what
/// `scripts/setup-handlandmark` links at `build/handlandmark/libonnxruntime.so` in the working
/// directory or in the repository the executable was built in.
pub fn runtime_library() -> PathBuf {
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH") {
        return PathBuf::from(path);
    }
    let relative = Path::new("build/handlandmark/libonnxruntime.so");
    if relative.exists() {
        return relative.to_path_buf();
    }
    // target/{debug,release}/watchlearn (or target/*/deps/… for tests) → the repository.
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(1).take(4) {
            let candidate = dir.join(relative);
            if candidate.exists() {
                return candidate;
            }
        }
    }
    relative.to_path_buf()
}

/// onnxruntime is loaded once per process, from the first library asked for; its environment
/// lives as long as the process (sessions hold only a weak reference to it).
static RUNTIME: std::sync::OnceLock<Result<ort::environment::Environment, String>> =
    std::sync::OnceLock::new();

fn init_runtime(library: &Path) -> Result<&'static ort::environment::Environment, LandmarkError> {
    if !library.exists() {
        return Err(LandmarkError::MissingRuntime(library.to_path_buf()));
    }
    let loaded = RUNTIME.get_or_init(|| {
        ort::init_from(library)
            .map_err(|e| one_line(&e.to_string()))
            .and_then(|b| {
                b.with_name("watchlearn")
                    .build()
                    .map_err(|e| one_line(&e.to_string()))
            })
    });
    match loaded {
        Ok(environment) => Ok(environment),
        Err(reason) => Err(LandmarkError::Runtime {
            path: library.to_path_buf(),
            reason: reason.clone(),
        }),
    }
}

impl HandLandmarker {
    /// Loads `model` (the ONNX file) with `threads` intra-op threads.
    pub fn load(model: &Path, threads: usize) -> Result<Self, LandmarkError> {
        if !model.is_file() {
            return Err(LandmarkError::MissingModel(model.to_path_buf()));
        }
        let environment = init_runtime(&runtime_library())?;
        // ONNX Runtime's messages may span lines; an error here is one.
        let bad = |reason: String| LandmarkError::BadModel {
            path: model.to_path_buf(),
            reason: one_line(&reason),
        };
        let session = ort::session::Session::builder(environment)
            .and_then(|b| b.with_intra_threads(threads.max(1)).map_err(Into::into))
            .and_then(|mut b| b.commit_from_file(model))
            .map_err(|e| bad(e.to_string()))?;
        let input = session.inputs().first().map(|i| i.name().to_string());
        if input.as_deref() != Some("input_1") || session.outputs().len() < 2 {
            return Err(bad(format!(
                "inputs {:?}, {} outputs (expected input_1 and the landmarks and presence)",
                session
                    .inputs()
                    .iter()
                    .map(|i| i.name().to_string())
                    .collect::<Vec<_>>(),
                session.outputs().len()
            )));
        }
        Ok(Self {
            session: Mutex::new(session),
            model: model.to_path_buf(),
        })
    }

    /// The model's raw outputs for one input (1×3×224×224): 21 × (x, y, z) in input pixels,
    /// and the presence.
    pub fn infer(&self, input: Vec<f32>) -> Result<([[f64; 3]; 21], f64), LandmarkError> {
        let fail = |e: ort::Error| LandmarkError::Inference(one_line(&e.to_string()));
        let tensor =
            ort::value::Tensor::from_array(([1usize, 3, INPUT, INPUT], input)).map_err(fail)?;
        let mut session = self.session.lock().expect("no panic while inferring");
        let outputs = session
            .run(ort::inputs!["input_1" => tensor])
            .map_err(fail)?;
        let (_, landmarks) = outputs["Identity"]
            .try_extract_tensor::<f32>()
            .map_err(fail)?;
        let (_, presence) = outputs["Identity_1"]
            .try_extract_tensor::<f32>()
            .map_err(fail)?;
        if landmarks.len() != 63 || presence.is_empty() {
            return Err(LandmarkError::Inference(format!(
                "{} landmark values and {} presence values (expected 63 and 1)",
                landmarks.len(),
                presence.len()
            )));
        }
        let points = std::array::from_fn(|k| {
            [
                f64::from(landmarks[3 * k]),
                f64::from(landmarks[3 * k + 1]),
                f64::from(landmarks[3 * k + 2]),
            ]
        });
        Ok((points, f64::from(presence[0])))
    }

    /// The landmarks in `window` of `image`.
    pub fn in_window(
        &self,
        image: &RgbImage,
        window: OrientedWindow,
    ) -> Result<HandLandmarks, LandmarkError> {
        let (raw, presence) = self.infer(window.sample(image))?;
        Ok(HandLandmarks {
            points: raw.map(|p| window.to_image([p[0], p[1]])),
            presence,
            window,
        })
    }

    /// Top-down from a hand box: its square at four orientations, the most present kept, then
    /// [`RECROPS`] windows made from the landmarks.
    pub fn from_box(
        &self,
        image: &RgbImage,
        hand_box: [f64; 4],
    ) -> Result<HandLandmarks, LandmarkError> {
        let mut best: Option<HandLandmarks> = None;
        for k in 0..4 {
            let window =
                OrientedWindow::around_box(hand_box, k as f64 * std::f64::consts::FRAC_PI_2);
            let found = self.in_window(image, window)?;
            if best.is_none_or(|b| found.presence > b.presence) {
                best = Some(found);
            }
        }
        self.follow(image, best.expect("four tries"), RECROPS)
    }

    /// A search of a whole frame for a hand (MediaPipe's palm detector does not convert):
    /// upright windows of [`SEARCH_SIDES`] of the frame's shorter side, half a window apart,
    /// the most present one then tried at four orientations and followed as [`from_box`]
    /// does. `None` when no window shows a hand ([`PRESENT`]).
    ///
    /// [`from_box`]: HandLandmarker::from_box
    pub fn search(&self, image: &RgbImage) -> Result<Option<HandLandmarks>, LandmarkError> {
        let (w, h) = (f64::from(image.width()), f64::from(image.height()));
        let mut best: Option<HandLandmarks> = None;
        for fraction in SEARCH_SIDES {
            let side = fraction * w.min(h);
            let steps = |extent: f64| ((extent - side) / (side / 2.0)).ceil().max(0.0) as usize + 1;
            let (nx, ny) = (steps(w), steps(h));
            for iy in 0..ny {
                for ix in 0..nx {
                    // Spread evenly so that the last window touches the far edge.
                    let at = |i: usize, n: usize, extent: f64| {
                        if n == 1 {
                            extent / 2.0
                        } else {
                            side / 2.0 + (extent - side) * i as f64 / (n - 1) as f64
                        }
                    };
                    let window = OrientedWindow {
                        centre: [at(ix, nx, w), at(iy, ny, h)],
                        side,
                        angle: 0.0,
                    };
                    let found = self.in_window(image, window)?;
                    if best.is_none_or(|b| found.presence > b.presence) {
                        best = Some(found);
                    }
                }
            }
        }
        let Some(best) = best else {
            return Ok(None);
        };
        // The best window as a hand box (its side is BOX_SCALE boxes).
        let b = best.window;
        let side = b.side / BOX_SCALE;
        let found = self.from_box(
            image,
            [
                b.centre[0] - side / 2.0,
                b.centre[1] - side / 2.0,
                side,
                side,
            ],
        )?;
        Ok((found.presence > PRESENT).then_some(found))
    }

    /// One frame of a recording, as MediaPipe tracks: the window from the previous frame's
    /// landmarks while that hand was present, else (or when it is lost) a search of the
    /// frame. `None` when no hand is found; pass the result on as the next frame's previous.
    pub fn next_frame(
        &self,
        image: &RgbImage,
        previous: Option<HandLandmarks>,
    ) -> Result<Option<HandLandmarks>, LandmarkError> {
        if let Some(p) = previous.filter(|p| p.presence > PRESENT) {
            let followed = self.follow(image, p, 1)?;
            if followed.presence > PRESENT {
                return Ok(Some(followed));
            }
        }
        self.search(image)
    }

    /// `times` windows made one after another from the landmarks (MediaPipe's tracking).
    pub fn follow(
        &self,
        image: &RgbImage,
        mut landmarks: HandLandmarks,
        times: usize,
    ) -> Result<HandLandmarks, LandmarkError> {
        for _ in 0..times {
            landmarks = self.in_window(image, OrientedWindow::from_landmarks(&landmarks.points))?;
        }
        Ok(landmarks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_maps_its_input_pixels_to_the_image_and_back() {
        let window = OrientedWindow {
            centre: [100.0, 80.0],
            side: 112.0,
            angle: std::f64::consts::FRAC_PI_2,
        };
        // The input's centre is the window's centre; its x axis points down the image.
        assert_eq!(window.to_image([112.0, 112.0]), [100.0, 80.0]);
        let p = window.to_image([224.0, 112.0]);
        assert!(
            (p[0] - 100.0).abs() < 1e-9 && (p[1] - 136.0).abs() < 1e-9,
            "{p:?}"
        );
    }

    #[test]
    fn sampling_reads_the_pixel_under_each_input_pixel() {
        // A 224² image sampled by the upright window that covers it exactly is itself.
        let image = RgbImage::from_fn(224, 224, |x, y| image::Rgb([x as u8, y as u8, 7]));
        let window = OrientedWindow {
            centre: [112.0, 112.0],
            side: 224.0,
            angle: 0.0,
        };
        let input = window.sample(&image);
        let plane = INPUT * INPUT;
        for (i, j) in [(0, 0), (10, 200), (223, 5)] {
            assert!((input[i * INPUT + j] * 255.0 - j as f32).abs() < 1e-3);
            assert!((input[plane + i * INPUT + j] * 255.0 - i as f32).abs() < 1e-3);
            assert!((input[2 * plane + i * INPUT + j] * 255.0 - 7.0).abs() < 1e-3);
        }
    }

    #[test]
    fn a_window_from_landmarks_follows_the_hand_s_direction() {
        // An upright hand (fingers up the image): the window is not turned; the same hand
        // turned a quarter clockwise turns the window with it.
        let mut points = [[0.0; 2]; 21];
        for (i, p) in points.iter_mut().enumerate() {
            // A rough hand: wrist at the bottom, joints spread up to 80 px above it.
            let finger = (i.saturating_sub(1) / 4) as f64;
            let along = ((i.saturating_sub(1)) % 4 + 1) as f64;
            *p = if i == 0 {
                [100.0, 200.0]
            } else {
                [70.0 + 15.0 * finger, 200.0 - 20.0 * along]
            };
        }
        let upright = OrientedWindow::from_landmarks(&points);
        assert!(upright.angle.abs() < 0.2, "{upright:?}");
        let turned: [[f64; 2]; 21] = points.map(|p| {
            let r = rotate([p[0] - 100.0, p[1] - 200.0], std::f64::consts::FRAC_PI_2);
            [100.0 + r[0], 200.0 + r[1]]
        });
        let window = OrientedWindow::from_landmarks(&turned);
        assert!(
            (window.angle - upright.angle - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
            "{window:?}"
        );
        assert!((window.side - upright.side).abs() < 1e-9);
    }
}
