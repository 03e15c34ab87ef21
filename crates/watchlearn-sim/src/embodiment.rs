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

/// How the human looks; drawn per demonstration for variety.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanAppearance {
    pub skin_rgb: [f32; 3],
    pub sleeve_rgb: [f32; 3],
}

impl Default for HumanAppearance {
    fn default() -> Self {
        Self {
            skin_rgb: SKIN_TONES[1],
            sleeve_rgb: [0.2, 0.3, 0.55],
        }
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
        let p = Point3::new;
        let wrist = p(0.0, 0.0, -WRIST_BEHIND_TCP_M);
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
                    half_extents: [0.040, 0.014, 0.036],
                },
                Isometry3::translation(0.014, 0.0, -0.068),
            ),
            skin,
        );
        add(
            0,
            (
                ShapeKind::Sphere { radius: 0.026 },
                Isometry3::translation(wrist.x, wrist.y, wrist.z),
            ),
            skin,
        );
        let elbow = wrist + self.forearm_axis * 0.26;
        add(0, capsule_between(wrist, elbow, 0.027), skin);
        let cuff = wrist + self.forearm_axis * 0.08;
        add(
            0,
            capsule_between(cuff, wrist + self.forearm_axis * 0.42, 0.037),
            sleeve,
        );
        // Middle, ring and little fingers curled under the palm, clear of the object.
        for x in [0.004, 0.022, 0.040] {
            add(
                0,
                capsule_between(p(x, -0.004, -0.034), p(x, -0.016, -0.020), 0.0078),
                skin,
            );
        }
        // Thumb (part 1) and index (part 2): tips at the pads, knuckles on the palm. Their
        // frames are the TCP shifted by ±opening, so the knuckle ends ride with them: a few mm
        // of slide inside the palm, invisible at these sizes.
        let thumb_tip = p(0.0, THUMB_RADIUS_M, 0.0);
        let thumb_mid = p(-0.010, THUMB_RADIUS_M + 0.010, -0.030);
        let thumb_base = p(-0.006, 0.006, -0.062);
        add(
            1,
            capsule_between(thumb_tip, thumb_mid, THUMB_RADIUS_M),
            skin,
        );
        add(1, capsule_between(thumb_mid, thumb_base, 0.011), skin);
        let index_tip = p(0.0, -INDEX_RADIUS_M, 0.0);
        let index_mid = p(-0.016, -INDEX_RADIUS_M - 0.006, -0.022);
        let index_base = p(-0.020, -0.006, -0.040);
        add(
            2,
            capsule_between(index_tip, index_mid, INDEX_RADIUS_M),
            skin,
        );
        add(2, capsule_between(index_mid, index_base, 0.009), skin);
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
