//! The robot-overlay translator, beside CycleGAN: a person's frame becomes the robot's by
//! removing the person's forearm and hand (filled from a clean plate of the same scene, with an
//! inpainting fallback where the plate has nothing) and drawing the Panda at the tracked grasp
//! pose (IK seeded from the previous frame, rendered in the recording's intrinsics), composited
//! by depth so that what stands in front of the robot (the held object) stays in front. The idea
//! is Phantom's (Lepert et al. 2025); the pieces are ours: the simulator's robot model, IK and
//! rasterizer.
//!
//! Owns arm removal ([`remove_person`], [`fill`]), posing and rendering the robot across a
//! recording ([`RobotPainter`]) and compositing ([`composite`]). Must not learn anything (the
//! person mask comes from `watchlearn-keypoints`' segmenter, the grasp from its tracker), read or
//! write files, or know episodes: the pipeline hands it pixels, a camera and a pose.

pub mod align;
pub mod fill;

use nalgebra::{Isometry3, Translation3, Vector3};
use watchlearn_sim::embodiment::{Effector, Embodiment};
use watchlearn_sim::render::{BACKGROUND_LABEL, Camera, Frame, Rasterizer, Scene, SceneItem};
use watchlearn_sim::scene::{SceneStyle, labels};
use watchlearn_sim::task::TaskKind;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum OverlayError {
    #[error("{what}: {got} values for a {width}×{height} image (expected {expected})")]
    Shape {
        what: &'static str,
        got: usize,
        expected: usize,
        width: usize,
        height: usize,
    },
}

/// A person's RGB-D frame with the person's pixels marked.
#[derive(Debug, Clone, Copy)]
pub struct PersonFrame<'a> {
    pub width: usize,
    pub height: usize,
    /// Row-major RGB8.
    pub rgb: &'a [u8],
    /// Millimetres, 0 = no reading.
    pub depth_mm: &'a [u16],
    /// True on the person (forearm, hand; not the held object).
    pub person: &'a [bool],
}

/// The scene without the person, seen by the same camera.
#[derive(Debug, Clone)]
pub struct CleanPlate {
    pub rgb: Vec<u8>,
    pub depth_mm: Vec<u16>,
    /// False where the plate shows nothing trustworthy (e.g. the person stood there in every
    /// frame the plate was made from): those pixels are inpainted instead.
    pub covered: Vec<bool>,
}

impl CleanPlate {
    /// A plate every pixel of which is trusted.
    pub fn full(rgb: Vec<u8>, depth_mm: Vec<u16>) -> Self {
        let covered = vec![true; depth_mm.len()];
        Self {
            rgb,
            depth_mm,
            covered,
        }
    }
}

fn check_len(
    what: &'static str,
    got: usize,
    per_pixel: usize,
    width: usize,
    height: usize,
) -> Result<(), OverlayError> {
    let expected = width * height * per_pixel;
    if got == expected {
        Ok(())
    } else {
        Err(OverlayError::Shape {
            what,
            got,
            expected,
            width,
            height,
        })
    }
}

/// A frame with the person taken out: colour and depth.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cleaned {
    pub rgb: Vec<u8>,
    pub depth_mm: Vec<u16>,
}

/// The person's pixels replaced by the clean plate's; where the plate covers nothing, colour
/// and depth are inpainted from the pixels around ([`fill`]). Pixels that are not the person
/// (the held object included) keep the frame's values.
pub fn remove_person(frame: &PersonFrame, plate: &CleanPlate) -> Result<Cleaned, OverlayError> {
    let (w, h) = (frame.width, frame.height);
    check_len("frame colour", frame.rgb.len(), 3, w, h)?;
    check_len("frame depth", frame.depth_mm.len(), 1, w, h)?;
    check_len("person mask", frame.person.len(), 1, w, h)?;
    check_len("clean plate colour", plate.rgb.len(), 3, w, h)?;
    check_len("clean plate depth", plate.depth_mm.len(), 1, w, h)?;
    check_len("clean plate coverage", plate.covered.len(), 1, w, h)?;
    let mut rgb = frame.rgb.to_vec();
    let mut depth_mm = frame.depth_mm.to_vec();
    let mut colour_unknown = vec![false; w * h];
    let mut depth_unknown = vec![false; w * h];
    for i in 0..w * h {
        if !frame.person[i] {
            continue;
        }
        if plate.covered[i] {
            rgb[3 * i..3 * i + 3].copy_from_slice(&plate.rgb[3 * i..3 * i + 3]);
            // A plate pixel without a reading stays without one (the wall beyond the sensor's
            // range): filling it from nearer neighbours would hide the robot behind nothing.
            depth_mm[i] = plate.depth_mm[i];
        } else {
            colour_unknown[i] = true;
            depth_unknown[i] = true;
        }
    }
    fill::fill_rgb(&mut rgb, &colour_unknown, w, h);
    fill::fill_depth(&mut depth_mm, &depth_unknown, w, h);
    Ok(Cleaned { rgb, depth_mm })
}

/// The robot's pixels over `cleaned` wherever the robot is nearer than what the frame shows
/// there (or the frame has no depth reading), written into `out` (RGB8).
pub fn composite(cleaned: &Cleaned, robot: &Frame, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&cleaned.rgb);
    for i in 0..robot.width * robot.height {
        if robot.labels[i] == BACKGROUND_LABEL {
            continue;
        }
        let robot_mm = robot.depth_m[i] * 1000.0;
        let scene_mm = f32::from(cleaned.depth_mm[i]);
        if cleaned.depth_mm[i] == 0 || robot_mm < scene_mm {
            out[3 * i..3 * i + 3].copy_from_slice(&robot.rgb[3 * i..3 * i + 3]);
        }
    }
}

/// The TCP pose the robot takes for a tracked grasp: at the grasp point, in the task's start
/// orientation turned by `roll` about the task's rotation axis (the quantities the actions are
/// made of, so the overlay shows the motion the policy learns).
pub fn tcp_pose(task: TaskKind, grasp_world: Vector3<f64>, roll: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(grasp_world), task.tcp_orientation(roll))
}

/// How well the robot reached one frame's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseReport {
    /// TCP position error of the IK solution, m.
    pub position_error_m: f64,
    /// Largest joint change from the previous frame, rad (0 on the first frame).
    pub largest_joint_step_rad: f64,
}

/// The Panda posed and rendered frame after frame of one recording: IK starts from the ready
/// posture on the first frame and from the previous frame's joints after, so that consecutive
/// frames never jump between configurations.
#[derive(Debug)]
pub struct RobotPainter {
    robot: Option<Effector>,
    rasterizer: Rasterizer,
    scene: Scene,
    frame: Frame,
    poses: Vec<Isometry3<f64>>,
    lighting: SceneStyle,
}

impl Default for RobotPainter {
    fn default() -> Self {
        Self::new()
    }
}

impl RobotPainter {
    /// Lit as the simulator's plain scenes are.
    pub fn new() -> Self {
        Self {
            robot: None,
            rasterizer: Rasterizer::new(),
            scene: Scene::default(),
            frame: Frame::default(),
            poses: Vec::new(),
            lighting: SceneStyle::default(),
        }
    }

    /// A new recording: the next pose is solved from the ready posture.
    pub fn reset(&mut self) {
        self.robot = None;
    }

    /// The joints now (none before the first pose).
    pub fn joints(&self) -> Option<[f64; 7]> {
        self.robot.as_ref().and_then(Effector::joints)
    }

    /// Moves the robot's TCP to `tcp` (world).
    pub fn pose(&mut self, tcp: &Isometry3<f64>) -> PoseReport {
        let before = self.joints();
        match &mut self.robot {
            Some(robot) => robot.teleport(*tcp),
            None => {
                self.robot = Some(Effector::new(Embodiment::Robot, *tcp, Default::default()));
            }
        }
        let robot = self.robot.as_ref().expect("set above");
        let after = robot.joints().expect("the robot has joints");
        PoseReport {
            position_error_m: (robot.tcp_pose().translation.vector - tcp.translation.vector).norm(),
            largest_joint_step_rad: before.map_or(0.0, |b| {
                b.iter()
                    .zip(&after)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            }),
        }
    }

    /// Puts the robot at joints `q` (measured on a real robot, for re-rendering it over its own
    /// images).
    pub fn set_joints(&mut self, q: [f64; 7]) {
        let robot = self.robot.get_or_insert_with(|| {
            Effector::new(Embodiment::Robot, Isometry3::identity(), Default::default())
        });
        if let Effector::Robot(arm) = robot {
            arm.q = q;
            arm.target = arm.tcp_pose();
        }
    }

    /// The robot alone (fingers at half-opening `opening`, m) as `camera` sees it: colour,
    /// metric depth and labels (`labels::EFFECTOR` on the robot, background elsewhere).
    pub fn render(&mut self, camera: &Camera, opening: f64) -> &Frame {
        self.scene.items.clear();
        self.scene.light_direction = self.lighting.light_direction;
        self.scene.ambient = self.lighting.ambient;
        self.scene.diffuse = self.lighting.diffuse;
        if let Some(robot) = &self.robot {
            robot.part_poses_into(opening, &mut self.poses);
            for part in robot.visual_parts() {
                self.scene.items.push(SceneItem {
                    shape: part.shape,
                    pose: self.poses[part.part] * part.origin,
                    rgb: part.rgb,
                    label: labels::EFFECTOR,
                });
            }
        }
        self.rasterizer.render(&self.scene, camera, &mut self.frame);
        &self.frame
    }
}

/// Everything one overlaid frame needs besides the painter.
#[derive(Debug, Clone, Copy)]
pub struct OverlayFrame<'a> {
    pub frame: PersonFrame<'a>,
    pub plate: &'a CleanPlate,
    pub camera: &'a Camera,
    /// The robot's TCP, world frame.
    pub tcp: Isometry3<f64>,
    /// Finger half-opening, m.
    pub opening: f64,
}

/// One frame translated: the person removed, the robot posed and composited. Returns the
/// RGB8 image and how well the pose was reached.
pub fn overlay(
    painter: &mut RobotPainter,
    input: &OverlayFrame,
) -> Result<(Vec<u8>, PoseReport), OverlayError> {
    let cleaned = remove_person(&input.frame, input.plate)?;
    let report = painter.pose(&input.tcp);
    let robot = painter.render(input.camera, input.opening);
    let mut out = Vec::with_capacity(cleaned.rgb.len());
    composite(&cleaned, robot, &mut out);
    Ok((out, report))
}

/// How much nearer than the drawn robot a measurement must be to count as something in front
/// of it (the depth noise of a D435 at a metre is a few millimetres), m.
const VISIBLE_MARGIN_M: f64 = 0.015;

/// The robot's own camera frame made to look like the overlay's training images (Phantom's
/// test-time step): the robot's pixels, where it is drawn at its measured joints `q` (grown by
/// `grow_px` pixels for edges a real robot's calibration misses), are replaced from the clean
/// plate, and the
/// robot is drawn again by the same renderer. A policy trained on overlaid frames then sees
/// the rendered robot it learnt from, not the camera's.
#[allow(clippy::too_many_arguments)]
pub fn rerender_robot(
    painter: &mut RobotPainter,
    rgb: &[u8],
    depth_mm: &[u16],
    plate: &CleanPlate,
    camera: &Camera,
    q: [f64; 7],
    opening: f64,
    grow_px: usize,
) -> Result<Vec<u8>, OverlayError> {
    let (w, h) = (
        camera.intrinsics.width as usize,
        camera.intrinsics.height as usize,
    );
    painter.set_joints(q);
    let robot = painter.render(camera, opening);
    let mut mask = vec![false; w * h];
    check_len("frame depth", depth_mm.len(), 1, w, h)?;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            // Only where the camera sees the robot: where it measured something nearer (the
            // held cup, particles), that stays.
            let seen_m = f64::from(depth_mm[i]) / 1000.0;
            let hidden = seen_m > 0.0 && seen_m < f64::from(robot.depth_m[i]) - VISIBLE_MARGIN_M;
            if robot.labels[i] == BACKGROUND_LABEL || hidden {
                continue;
            }
            let g = grow_px as i64;
            for dy in -g..=g {
                for dx in -g..=g {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if (0..w as i64).contains(&nx) && (0..h as i64).contains(&ny) {
                        mask[ny as usize * w + nx as usize] = true;
                    }
                }
            }
        }
    }
    let frame = PersonFrame {
        width: w,
        height: h,
        rgb,
        depth_mm,
        person: &mask,
    };
    let cleaned = remove_person(&frame, plate)?;
    let robot = painter.render(camera, opening);
    let mut out = Vec::with_capacity(cleaned.rgb.len());
    composite(&cleaned, robot, &mut out);
    Ok(out)
}
