//! Where the robot is drawn, corrected against what the camera measured of the person. The
//! tracked grasp is good for *motion* (the actions are its differences) but can sit a couple of
//! centimetres off in absolute position: at 64² a keypoint's 2D error and the depth read at the
//! hand's surface bias it (seen on simulated placement: 1.5–1.8 cm towards the tracking camera,
//! 0.6–1.3 cm up). The overlay draws the robot at an absolute position, so that bias would put
//! the gripper beside the held object. Phantom refines its hand pose against the depth image;
//! this is the translation-only form of that: the hand model (the simulator's human hand, which
//! holds the object with the robot's grasp) is rendered at the tracked pose, and the offset is the
//! difference of the centroids of the person's measured surface points and the model's rendered
//! ones near the grasp. One offset per recording (the median over frames and cameras) moves the
//! whole track, so the drawn motion stays the tracked motion the policy learns.

use nalgebra::{Isometry3, Point3, Vector3};
use watchlearn_sim::embodiment::{Effector, Embodiment};
use watchlearn_sim::render::{BACKGROUND_LABEL, Camera, Frame, Rasterizer, Scene, SceneItem};
use watchlearn_sim::scene::labels;

use crate::PersonFrame;

/// Points farther than this from the tracked grasp are not the hand (forearms differ more
/// between people than hands do), m.
pub const HAND_RADIUS_M: f64 = 0.12;
/// A measured surface nearer than the model by more than this hides the model's pixel, m.
const OCCLUSION_M: f64 = 0.015;
/// Fewest points on each side for a frame's estimate to count.
const MIN_POINTS: usize = 12;

/// Renders the hand model and measures its offset from the person in a frame.
#[derive(Debug)]
pub struct HandAligner {
    hand: Effector,
    rasterizer: Rasterizer,
    scene: Scene,
    frame: Frame,
    poses: Vec<Isometry3<f64>>,
}

impl Default for HandAligner {
    fn default() -> Self {
        Self::new()
    }
}

/// The centroid of points within `HAND_RADIUS_M` of `centre`, if there are enough.
fn centroid_near(
    points: impl Iterator<Item = Point3<f64>>,
    centre: &Point3<f64>,
) -> Option<Point3<f64>> {
    let (mut sum, mut n) = (Vector3::zeros(), 0usize);
    for p in points {
        if (p - centre).norm() <= HAND_RADIUS_M {
            sum += p.coords;
            n += 1;
        }
    }
    (n >= MIN_POINTS).then(|| Point3::from(sum / n as f64))
}

impl HandAligner {
    pub fn new() -> Self {
        Self {
            hand: Effector::new(Embodiment::Human, Isometry3::identity(), Default::default()),
            rasterizer: Rasterizer::new(),
            scene: Scene::default(),
            frame: Frame::default(),
            poses: Vec::new(),
        }
    }

    /// The translation (world) that carries the hand model posed at `tcp` (grip half-opening
    /// `opening`) onto the person's surface measured in `frame`; none where too little of
    /// either is seen near the grasp.
    pub fn offset(
        &mut self,
        frame: &PersonFrame,
        camera: &Camera,
        tcp: &Isometry3<f64>,
        opening: f64,
    ) -> Option<Vector3<f64>> {
        let k = &camera.intrinsics;
        let (w, h) = (frame.width, frame.height);
        let lift = |i: usize, z_m: f64| {
            let (u, v) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            camera.pose.camera_to_world(&k.back_project(u, v, z_m))
        };
        let measured: Vec<Point3<f64>> = (0..w * h)
            .filter(|&i| frame.person[i] && frame.depth_mm[i] > 0)
            .map(|i| lift(i, f64::from(frame.depth_mm[i]) / 1000.0))
            .collect();
        // Iterated like ICP's translation step: each pass renders the model where the last one
        // moved it and compares the two clouds in the same sphere around it, so that the sphere
        // and the visibility below cut both alike.
        let mut offset = Vector3::zeros();
        for _ in 0..ALIGN_ITERATIONS {
            let mut posed = *tcp;
            posed.translation.vector += offset;
            self.render(&posed, opening, camera);
            if (self.frame.width, self.frame.height) != (w, h) {
                return None;
            }
            // The model's pixels that the camera could have measured: not where it has no
            // reading (a stereo camera loses the edges on one side, which would pull one
            // centroid only), nor where something measured is nearer (the held object): the
            // hand is hidden there too.
            let model = (0..w * h)
                .filter(|&i| {
                    let seen_m = f64::from(frame.depth_mm[i]) / 1000.0;
                    self.frame.labels[i] != BACKGROUND_LABEL
                        && seen_m > 0.0
                        && seen_m > f64::from(self.frame.depth_m[i]) - OCCLUSION_M
                })
                .map(|i| lift(i, f64::from(self.frame.depth_m[i])));
            let centre = Point3::from(posed.translation.vector);
            let drawn = centroid_near(model, &centre)?;
            let seen = centroid_near(measured.iter().copied(), &centre)?;
            let step = seen - drawn;
            offset += step;
            if step.norm() < 2e-4 {
                break;
            }
        }
        Some(offset)
    }

    /// The hand model at `tcp` as `camera` sees it, into `self.frame`.
    fn render(&mut self, tcp: &Isometry3<f64>, opening: f64, camera: &Camera) {
        self.hand.teleport(*tcp);
        self.hand.part_poses_into(opening, &mut self.poses);
        self.scene.items.clear();
        for part in self.hand.visual_parts() {
            self.scene.items.push(SceneItem {
                shape: part.shape,
                pose: self.poses[part.part] * part.origin,
                rgb: part.rgb,
                label: labels::EFFECTOR,
            });
        }
        self.rasterizer.render(&self.scene, camera, &mut self.frame);
    }
}

/// Most passes of [`HandAligner::offset`] (it stops once a pass moves less than 0.2 mm).
const ALIGN_ITERATIONS: usize = 10;

/// The per-axis median of the estimates (none without any).
pub fn median_offset(offsets: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    if offsets.is_empty() {
        return None;
    }
    let axis = |i: usize| {
        let mut v: Vec<f64> = offsets.iter().map(|o| o[i]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Some(Vector3::new(axis(0), axis(1), axis(2)))
}
