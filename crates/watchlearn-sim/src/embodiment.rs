//! The two embodiments that act in the same scene: the Panda (links posed by FK, driven by IK)
//! and a human forearm and hand holding the object with the robot's grasp. Both expose the same
//! things to the tasks — kinematic parts for physics, coloured shapes for rendering, the TCP and
//! the three keypoints — so a task never needs to know which one it is running.
//!
//! The human hand is defined in the TCP frame (z: approach direction, y: the direction in which
//! the gripper opens): the thumb tip sits where the +y finger pad is and the index tip where the
//! −y pad is, so wrist motion equals end-effector motion up to a fixed offset, and the
//! thumb→index angle is the gripper's rotation about the approach axis.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::arm::ArmController;
use crate::physics::{HeldObjectSpec, PartShapes, ParticleSpec, SUBSTEPS, Workcell};
use crate::robot::ShapeKind;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Embodiment {
    Robot,
    Human,
}

impl Embodiment {
    pub fn name(self) -> &'static str {
        match self {
            Self::Robot => "robot",
            Self::Human => "human",
        }
    }
}

impl std::str::FromStr for Embodiment {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "robot" => Ok(Self::Robot),
            "human" => Ok(Self::Human),
            _ => Err(format!(
                "unknown embodiment '{s}' (expected robot or human)"
            )),
        }
    }
}

/// Names of the tracked keypoints, in the order every keypoint array uses.
pub const KEYPOINT_NAMES: [&str; 3] = ["wrist", "thumb_tip", "index_tip"];

/// Distance from the TCP back to the wrist along the approach axis: the Panda's hand frame
/// (flange side of the gripper) is 0.1034 m behind its TCP; the human wrist is put there too.
pub const WRIST_BEHIND_TCP_M: f64 = 0.1034;

/// How the human looks; drawn per demonstration for variety. Nothing here moves a keypoint:
/// the wrist and the fingertips stay where the grasp puts them, so labels stay true.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanAppearance {
    /// The hand's and the bare forearm's colour (a glove's, for a gloved hand).
    pub skin_rgb: [f32; 3],
    pub sleeve_rgb: [f32; 3],
    /// Where the sleeve begins, along the forearm from the wrist (m): 0.08 a long sleeve,
    /// 0.2 a short one, from [`BARE_FOREARM_M`] on none in view.
    pub sleeve_from_wrist_m: f64,
    /// The hand's size against the default's: the palm, the wrist, the forearm and the
    /// knuckle segments scaled about the pinch (the fingertips, which hold the object, not).
    pub hand_scale: f64,
}

/// A sleeve starting this far up the forearm is out of every camera's view.
pub const BARE_FOREARM_M: f64 = 0.42;

impl Default for HumanAppearance {
    fn default() -> Self {
        Self {
            skin_rgb: SKIN_TONES[1],
            sleeve_rgb: [0.2, 0.3, 0.55],
            sleeve_from_wrist_m: 0.08,
            hand_scale: 1.0,
        }
    }
}

/// The named appearances (`--appearance NAME`), for recordings of a look chosen on purpose.
pub const APPEARANCE_NAMES: [&str; 7] = [
    "default",
    "light",
    "dark",
    "bare-forearm",
    "blue-glove",
    "large-hand",
    "small-hand",
];

impl HumanAppearance {
    /// A named appearance (see [`APPEARANCE_NAMES`]).
    pub fn named(name: &str) -> Option<Self> {
        let base = Self::default();
        Some(match name {
            "default" => base,
            "light" => Self {
                skin_rgb: SKIN_TONES[0],
                ..base
            },
            "dark" => Self {
                skin_rgb: SKIN_TONES[5],
                ..base
            },
            "bare-forearm" => Self {
                skin_rgb: SKIN_TONES[3],
                sleeve_from_wrist_m: BARE_FOREARM_M,
                ..base
            },
            // A nitrile glove to the wrist, a grey sleeve: no skin tone at all.
            "blue-glove" => Self {
                skin_rgb: [0.25, 0.45, 0.9],
                sleeve_rgb: [0.5, 0.5, 0.5],
                ..base
            },
            "large-hand" => Self {
                hand_scale: 1.25,
                ..base
            },
            "small-hand" => Self {
                hand_scale: 0.8,
                ..base
            },
            _ => return None,
        })
    }

    /// A person drawn at random: any skin tone or a glove of any colour, any sleeve colour and
    /// length (or none), a hand from small to large.
    pub fn random(rng: &mut impl rand::Rng) -> Self {
        let skin = if rng.random_bool(0.25) {
            [rng.random(), rng.random(), rng.random()]
        } else {
            let tone = SKIN_TONES[rng.random_range(0..SKIN_TONES.len())];
            tone.map(|c| (c + rng.random_range(-0.04..=0.04f32)).clamp(0.0, 1.0))
        };
        Self {
            skin_rgb: skin,
            sleeve_rgb: [rng.random(), rng.random(), rng.random()],
            sleeve_from_wrist_m: rng.random_range(0.06..=BARE_FOREARM_M),
            hand_scale: rng.random_range(0.8..=1.25),
        }
    }

    /// Why it cannot be drawn, if it cannot.
    pub fn check(&self) -> Result<(), String> {
        let rgb_ok = |c: &[f32; 3]| c.iter().all(|v| (0.0..=1.0).contains(v));
        if !rgb_ok(&self.skin_rgb) || !rgb_ok(&self.sleeve_rgb) {
            return Err("skin_rgb and sleeve_rgb: each channel in [0, 1]".into());
        }
        if !(0.0..=1.0).contains(&self.sleeve_from_wrist_m) {
            return Err(format!(
                "sleeve_from_wrist_m = {}: must be in [0, 1] m",
                self.sleeve_from_wrist_m
            ));
        }
        if !(0.5..=1.5).contains(&self.hand_scale) {
            return Err(format!(
                "hand_scale = {}: must be in [0.5, 1.5]",
                self.hand_scale
            ));
        }
        Ok(())
    }
}

/// What `--appearance` takes: a name, `random` (drawn per episode) or a JSON object of
/// [`HumanAppearance`]'s fields.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AppearanceChoice {
    Fixed(HumanAppearance),
    Random,
}

impl std::str::FromStr for AppearanceChoice {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let text = text.trim();
        let choice = if text == "random" {
            Self::Random
        } else if text.starts_with('{') {
            Self::Fixed(serde_json::from_str(text).map_err(|e| format!("appearance {text}: {e}"))?)
        } else {
            Self::Fixed(HumanAppearance::named(text).ok_or_else(|| {
                format!(
                    "appearance {text:?}: expected random, a JSON object or one of {}",
                    APPEARANCE_NAMES.join(", ")
                )
            })?)
        };
        if let Self::Fixed(a) = &choice {
            a.check().map_err(|e| format!("appearance: {e}"))?;
        }
        Ok(choice)
    }
}

/// A spread of skin tones from light to dark (linear-ish RGB in [0, 1]).
pub const SKIN_TONES: [[f32; 3]; 6] = [
    [0.96, 0.80, 0.69],
    [0.90, 0.72, 0.58],
    [0.78, 0.58, 0.44],
    [0.63, 0.45, 0.32],
    [0.45, 0.31, 0.21],
    [0.31, 0.21, 0.14],
];

/// One coloured primitive of an embodiment, attached to one of its kinematic parts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisualPart {
    pub part: usize,
    pub shape: ShapeKind,
    /// Shape frame in the part frame.
    pub origin: Isometry3<f64>,
    pub rgb: [f32; 3],
}

/// A capsule whose segment runs from `a` to `b` (radius `r`), as a shape and its pose.
fn capsule_between(a: Point3<f64>, b: Point3<f64>, r: f64) -> (ShapeKind, Isometry3<f64>) {
    let d = b - a;
    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &d).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    (
        ShapeKind::Capsule {
            radius: r,
            half_length: d.norm() / 2.0,
        },
        Isometry3::from_parts(
            Translation3::from(nalgebra::center(&a, &b).coords),
            rotation,
        ),
    )
}

/// The human forearm and hand in the TCP frame. Three rigid parts: the hand body (forearm,
/// sleeve, palm, curled fingers), the thumb and the index finger; thumb and index slide apart
/// along y with the grip opening like the robot's fingers do.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanHand {
    pub appearance: HumanAppearance,
    /// Forearm direction in the TCP frame (from the wrist towards the elbow).
    forearm_axis: Vector3<f64>,
}

const THUMB_RADIUS_M: f64 = 0.0095;
const INDEX_RADIUS_M: f64 = 0.0085;

impl HumanHand {
    pub fn new(appearance: HumanAppearance) -> Self {
        // The person stands behind the robot's base: the forearm runs from the wrist back
        // towards −x and up, so rolling the wrist about world x (pouring) is a forearm twist.
        let world_axis = Vector3::new(-1.0, 0.0, 0.7).normalize();
        let forearm_axis = ArmController::downward_orientation().inverse() * world_axis;
        Self {
            appearance,
            forearm_axis,
        }
    }

    /// Pose of each part in the TCP frame for a half-opening `opening` (distance from the pinch
    /// centre to each finger pad). The body is fixed; the fingertips move along ±y.
    pub fn part_offsets(&self, opening: f64) -> [Isometry3<f64>; 3] {
        [
            Isometry3::identity(),
            Isometry3::translation(0.0, opening, 0.0),
            Isometry3::translation(0.0, -opening, 0.0),
        ]
    }

    /// Keypoints in the TCP frame: wrist, thumb tip, index tip (the centres of the fingertips'
    /// end caps, i.e. just behind the pads that touch the object).
    pub fn keypoints_in_tcp(&self, opening: f64) -> [Point3<f64>; 3] {
        [
            Point3::new(0.0, 0.0, -WRIST_BEHIND_TCP_M),
            Point3::new(0.0, opening + THUMB_RADIUS_M, 0.0),
            Point3::new(0.0, -(opening + INDEX_RADIUS_M), 0.0),
        ]
    }

    /// The coloured shapes of each part, in that part's frame (see `part_offsets`).
    pub fn visual_parts(&self) -> Vec<VisualPart> {
        let skin = self.appearance.skin_rgb;
        let sleeve = self.appearance.sleeve_rgb;
        let k = self.appearance.hand_scale;
        // Scaled about the pinch (the TCP): the palm reaches further back on a larger hand.
        let p = |x: f64, y: f64, z: f64| Point3::new(x * k, y * k, z * k);
        // The wrist keypoint stays at the robot's hand frame, whatever the hand's size.
        let wrist = Point3::new(0.0, 0.0, -WRIST_BEHIND_TCP_M);
        let mut parts = Vec::new();
        let mut add = |part, (shape, origin): (ShapeKind, Isometry3<f64>), rgb| {
            parts.push(VisualPart {
                part,
                shape,
                origin,
                rgb,
            })
        };
        // Hand body: palm above the pinch, wrist, forearm, sleeve.
        add(
            0,
            (
                ShapeKind::Cuboid {
                    half_extents: [0.040 * k, 0.014 * k, 0.036 * k],
                },
                Isometry3::translation(0.014 * k, 0.0, -0.068 * k),
            ),
            skin,
        );
        add(
            0,
            (
                ShapeKind::Sphere { radius: 0.026 * k },
                Isometry3::translation(wrist.x, wrist.y, wrist.z),
            ),
            skin,
        );
        let elbow = wrist + self.forearm_axis * 0.26;
        add(0, capsule_between(wrist, elbow, 0.027 * k), skin);
        let cuff = self.appearance.sleeve_from_wrist_m;
        if cuff < BARE_FOREARM_M {
            add(
                0,
                capsule_between(
                    wrist + self.forearm_axis * cuff,
                    wrist + self.forearm_axis * 0.42,
                    0.037 * k,
                ),
                sleeve,
            );
        } else {
            // No sleeve in view: the bare forearm runs on to the edge of the view.
            add(
                0,
                capsule_between(elbow, wrist + self.forearm_axis * 0.42, 0.03 * k),
                skin,
            );
        }
        // Middle, ring and little fingers curled under the palm, clear of the object.
        for x in [0.004, 0.022, 0.040] {
            add(
                0,
                capsule_between(p(x, -0.004, -0.034), p(x, -0.016, -0.020), 0.0078 * k),
                skin,
            );
        }
        // Thumb (part 1) and index (part 2): tips at the pads, knuckles on the palm. Their
        // frames are the TCP shifted by ±opening, so the knuckle ends ride with them: a few mm
        // of slide inside the palm, invisible at these sizes.
        // The tips (their keypoints) keep their size and place; the segments behind them scale.
        let thumb_tip = Point3::new(0.0, THUMB_RADIUS_M, 0.0);
        let thumb_mid = p(-0.010, THUMB_RADIUS_M + 0.010, -0.030);
        let thumb_base = p(-0.006, 0.006, -0.062);
        add(
            1,
            capsule_between(thumb_tip, thumb_mid, THUMB_RADIUS_M),
            skin,
        );
        add(1, capsule_between(thumb_mid, thumb_base, 0.011 * k), skin);
        let index_tip = Point3::new(0.0, -INDEX_RADIUS_M, 0.0);
        let index_mid = p(-0.016, -INDEX_RADIUS_M - 0.006, -0.022);
        let index_base = p(-0.020, -0.006, -0.040);
        add(
            2,
            capsule_between(index_tip, index_mid, INDEX_RADIUS_M),
            skin,
        );
        add(2, capsule_between(index_mid, index_base, 0.009 * k), skin);
        parts
    }
}

/// Drives an embodiment's TCP: the robot through IK and its joint limits, the human hand
/// directly (a person has no joint-space bottleneck at these speeds).
#[derive(Debug, Clone)]
pub enum Effector {
    Robot(Box<ArmController>),
    Human {
        hand: HumanHand,
        pose: Isometry3<f64>,
        target: Isometry3<f64>,
    },
}

impl Effector {
    pub fn new(embodiment: Embodiment, start: Isometry3<f64>, appearance: HumanAppearance) -> Self {
        match embodiment {
            Embodiment::Robot => Self::Robot(Box::new(ArmController::new(start))),
            Embodiment::Human => Self::Human {
                hand: HumanHand::new(appearance),
                pose: start,
                target: start,
            },
        }
    }

    /// Changes how the human looks (no effect on the robot, none on physics).
    pub fn set_appearance(&mut self, appearance: HumanAppearance) {
        if let Self::Human { hand, .. } = self {
            hand.appearance = appearance;
        }
    }

    pub fn embodiment(&self) -> Embodiment {
        match self {
            Self::Robot(_) => Embodiment::Robot,
            Self::Human { .. } => Embodiment::Human,
        }
    }

    /// Where the TCP is being taken.
    pub fn target(&self) -> Isometry3<f64> {
        match self {
            Self::Robot(arm) => arm.target,
            Self::Human { target, .. } => *target,
        }
    }

    pub fn tcp_pose(&self) -> Isometry3<f64> {
        match self {
            Self::Robot(arm) => arm.tcp_pose(),
            Self::Human { pose, .. } => *pose,
        }
    }

    /// Joint angles (robot only).
    pub fn joints(&self) -> Option<[f64; 7]> {
        match self {
            Self::Robot(arm) => Some(arm.q),
            Self::Human { .. } => None,
        }
    }

    /// Collision shapes per kinematic part.
    pub fn collision_parts(&self) -> Vec<PartShapes> {
        match self {
            Self::Robot(arm) => arm
                .model
                .links
                .iter()
                .map(|link| link.shapes.iter().map(|s| (s.kind, s.origin)).collect())
                .collect(),
            Self::Human { hand, .. } => {
                let mut parts = vec![Vec::new(); 3];
                for v in hand.visual_parts() {
                    parts[v.part].push((v.shape, v.origin));
                }
                parts
            }
        }
    }

    /// Coloured shapes per kinematic part, for rendering.
    pub fn visual_parts(&self) -> Vec<VisualPart> {
        match self {
            Self::Robot(arm) => arm
                .model
                .links
                .iter()
                .enumerate()
                .flat_map(|(part, link)| {
                    link.shapes.iter().map(move |s| VisualPart {
                        part,
                        shape: s.kind,
                        origin: s.origin,
                        rgb: [s.rgba[0], s.rgba[1], s.rgba[2]],
                    })
                })
                .collect(),
            Self::Human { hand, .. } => hand.visual_parts(),
        }
    }

    /// World poses of the parts at the current state.
    pub fn part_poses_into(&self, opening: f64, out: &mut Vec<Isometry3<f64>>) {
        match self {
            Self::Robot(arm) => arm.model.link_poses_into(&arm.q, opening, out),
            Self::Human { hand, pose, .. } => {
                out.clear();
                out.extend(hand.part_offsets(opening).iter().map(|o| pose * o));
            }
        }
    }

    /// World positions of wrist, thumb tip and index tip.
    pub fn keypoints(&self, opening: f64) -> [Point3<f64>; 3] {
        let tcp = self.tcp_pose();
        let local = match self {
            // The robot's "thumb" and "index" are the +y and −y finger pads' centres.
            Self::Robot(_) => [
                Point3::new(0.0, 0.0, -WRIST_BEHIND_TCP_M),
                Point3::new(0.0, opening + 0.009, 0.0),
                Point3::new(0.0, -(opening + 0.009), 0.0),
            ],
            Self::Human { hand, .. } => hand.keypoints_in_tcp(opening),
        };
        local.map(|p| tcp * p)
    }

    /// Puts the TCP at `pose` at once (the robot by IK from its current joints, keeping the
    /// closest it gets). For posed renders, not for episodes.
    pub fn teleport(&mut self, pose: Isometry3<f64>) {
        match self {
            Self::Robot(arm) => {
                let solution = crate::robot::solve_ik(
                    &arm.model,
                    arm.tcp_link,
                    &pose,
                    &arm.q,
                    &crate::robot::PANDA_READY,
                    &crate::robot::IkConfig {
                        max_iterations: 300,
                        ..Default::default()
                    },
                );
                arm.q = solution.q;
                arm.target = pose;
            }
            Self::Human {
                pose: p, target, ..
            } => {
                *p = pose;
                *target = pose;
            }
        }
    }

    /// The rapier workcell with this effector's parts at their current poses, holding `object`;
    /// also returns the part poses (a buffer for `command`).
    pub fn workcell(
        &self,
        opening: f64,
        scenery: &[(ShapeKind, Isometry3<f64>)],
        object: &HeldObjectSpec,
        particles: Option<&ParticleSpec>,
    ) -> (Workcell, Vec<Isometry3<f64>>) {
        let mut poses = Vec::new();
        self.part_poses_into(opening, &mut poses);
        let workcell = Workcell::new(
            &self.collision_parts(),
            &poses,
            &self.tcp_pose(),
            scenery,
            object,
            particles,
        );
        (workcell, poses)
    }

    /// Sets a new TCP target and calls `substep(part_poses, tcp)` for each of the `SUBSTEPS`
    /// physics substeps of one control step while the effector moves there.
    pub fn command(
        &mut self,
        target: Isometry3<f64>,
        opening: f64,
        poses: &mut Vec<Isometry3<f64>>,
        mut substep: impl FnMut(&[Isometry3<f64>], &Isometry3<f64>),
    ) {
        match self {
            Self::Robot(arm) => {
                for q in arm.command(target) {
                    arm.model.link_poses_into(&q, opening, poses);
                    let tcp = poses[arm.tcp_link];
                    substep(poses, &tcp);
                }
            }
            Self::Human {
                hand,
                pose,
                target: goal,
            } => {
                *goal = target;
                let start = *pose;
                let offsets = hand.part_offsets(opening);
                for s in 1..=SUBSTEPS {
                    let t = s as f64 / SUBSTEPS as f64;
                    let tcp = start.lerp_slerp(&target, t);
                    poses.clear();
                    poses.extend(offsets.iter().map(|o| tcp * o));
                    substep(poses, &tcp);
                }
                *pose = target;
            }
        }
    }
}
