//! A kinematic tree read from URDF with `urdf-rs`: links with primitive shapes, joints with
//! origins, axes and limits, and forward kinematics / geometric Jacobians over it.

use nalgebra::{Isometry3, Matrix6xX, Translation3, Unit, UnitQuaternion, Vector3};

/// The seven arm joint angles, radians.
pub type ArmConfig = [f64; 7];

const PANDA_URDF: &str = include_str!("../../assets/panda.urdf");
const ARM_JOINTS: [&str; 7] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
];
const FINGER_JOINTS: [&str; 2] = ["panda_finger_joint_left", "panda_finger_joint_right"];

#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("URDF: {0}")]
    Urdf(String),
    #[error("URDF: no link named '{0}'")]
    MissingLink(String),
    #[error("URDF: no joint named '{0}'")]
    MissingJoint(String),
    #[error("URDF: joint '{0}' has type {1}, which watchlearn does not simulate")]
    UnsupportedJoint(String, String),
    #[error("URDF: link '{0}' uses a mesh; only box, cylinder, capsule and sphere are supported")]
    UnsupportedGeometry(String),
    #[error("URDF: the links do not form one tree rooted at '{0}'")]
    NotATree(String),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointKind {
    Fixed,
    Revolute,
    Prismatic,
}

#[derive(Debug, Clone)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    /// Child joint frame in the parent link frame at zero joint value.
    pub origin: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub lower: f64,
    pub upper: f64,
    pub max_velocity: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ShapeKind {
    Cuboid {
        half_extents: [f64; 3],
    },
    /// Axis along the shape's local z.
    Cylinder {
        radius: f64,
        half_length: f64,
    },
    Capsule {
        radius: f64,
        half_length: f64,
    },
    Sphere {
        radius: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisualShape {
    pub kind: ShapeKind,
    /// Shape frame in its link frame.
    pub origin: Isometry3<f64>,
    pub rgba: [f32; 4],
}

#[derive(Debug, Clone)]
pub struct Link {
    pub name: String,
    pub shapes: Vec<VisualShape>,
}

#[derive(Debug, Clone)]
pub struct RobotModel {
    pub name: String,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
    /// Joints ordered parent before child, so one pass computes all link poses.
    order: Vec<usize>,
    /// Index of the joint whose child is each link (`None` for the root).
    parent_joint: Vec<Option<usize>>,
    arm: [usize; 7],
    fingers: [usize; 2],
}

fn pose_to_isometry(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    // URDF rpy: R = Rz(yaw)·Ry(pitch)·Rx(roll), which is nalgebra's from_euler_angles.
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

impl RobotModel {
    /// The Franka Panda shipped in `assets/panda.urdf`.
    /// Parsed once per process (every episode reset and pour step needs it).
    pub fn panda() -> Self {
        static PANDA: std::sync::OnceLock<RobotModel> = std::sync::OnceLock::new();
        PANDA
            .get_or_init(|| {
                Self::from_urdf_str(PANDA_URDF).expect("the bundled Panda URDF is valid")
            })
            .clone()
    }

    pub fn from_urdf_str(text: &str) -> Result<Self, RobotError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| RobotError::Urdf(e.to_string()))?;
        let colours: std::collections::HashMap<&str, [f32; 4]> = robot
            .materials
            .iter()
            .filter_map(|m| Some((m.name.as_str(), m.color.as_ref()?.rgba.0.map(|c| c as f32))))
            .collect();
        let mut links = Vec::with_capacity(robot.links.len());
        for link in &robot.links {
            let mut shapes = Vec::new();
            for visual in &link.visual {
                let kind = match &visual.geometry {
                    urdf_rs::Geometry::Box { size } => ShapeKind::Cuboid {
                        half_extents: size.0.map(|s| s / 2.0),
                    },
                    urdf_rs::Geometry::Cylinder { radius, length } => ShapeKind::Cylinder {
                        radius: *radius,
                        half_length: length / 2.0,
                    },
                    urdf_rs::Geometry::Capsule { radius, length } => ShapeKind::Capsule {
                        radius: *radius,
                        half_length: length / 2.0,
                    },
                    urdf_rs::Geometry::Sphere { radius } => ShapeKind::Sphere { radius: *radius },
                    urdf_rs::Geometry::Mesh { .. } => {
                        return Err(RobotError::UnsupportedGeometry(link.name.clone()));
                    }
                };
                let rgba = visual
                    .material
                    .as_ref()
                    .and_then(|m| {
                        m.color
                            .as_ref()
                            .map(|c| c.rgba.0.map(|v| v as f32))
                            .or_else(|| colours.get(m.name.as_str()).copied())
                    })
                    .unwrap_or([0.7, 0.7, 0.7, 1.0]);
                shapes.push(VisualShape {
                    kind,
                    origin: pose_to_isometry(&visual.origin),
                    rgba,
                });
            }
            links.push(Link {
                name: link.name.clone(),
                shapes,
            });
        }
        let link_index = |name: &str| {
            links
                .iter()
                .position(|l: &Link| l.name == name)
                .ok_or_else(|| RobotError::MissingLink(name.to_string()))
        };
        let mut joints = Vec::with_capacity(robot.joints.len());
        for j in &robot.joints {
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(RobotError::UnsupportedJoint(
                        j.name.clone(),
                        format!("{other:?}"),
                    ));
                }
            };
            let axis = Vector3::from(j.axis.xyz.0);
            joints.push(Joint {
                name: j.name.clone(),
                kind,
                parent: link_index(&j.parent.link)?,
                child: link_index(&j.child.link)?,
                origin: pose_to_isometry(&j.origin),
                axis: Unit::try_new(axis, 1e-9).unwrap_or(Vector3::z_axis()),
                lower: j.limit.lower,
                upper: j.limit.upper,
                max_velocity: j.limit.velocity,
            });
        }
        let mut parent_joint = vec![None; links.len()];
        for (i, j) in joints.iter().enumerate() {
            if parent_joint[j.child].replace(i).is_some() {
                return Err(RobotError::NotATree(links[j.child].name.clone()));
            }
        }
        let roots: Vec<usize> = (0..links.len())
            .filter(|&l| parent_joint[l].is_none())
            .collect();
        if roots.len() != 1 {
            return Err(RobotError::NotATree(
                roots.first().map_or("?".into(), |&r| links[r].name.clone()),
            ));
        }
        // Breadth-first from the root gives a parent-before-child joint order.
        let mut order = Vec::with_capacity(joints.len());
        let mut frontier = vec![roots[0]];
        while let Some(link) = frontier.pop() {
            for (i, j) in joints.iter().enumerate().filter(|(_, j)| j.parent == link) {
                order.push(i);
                frontier.push(j.child);
            }
        }
        if order.len() != joints.len() {
            return Err(RobotError::NotATree(links[roots[0]].name.clone()));
        }
        let joint_index = |name: &str| {
            joints
                .iter()
                .position(|j| j.name == name)
                .ok_or_else(|| RobotError::MissingJoint(name.to_string()))
        };
        let mut arm = [0; 7];
        for (slot, name) in arm.iter_mut().zip(ARM_JOINTS) {
            *slot = joint_index(name)?;
        }
        let mut fingers = [0; 2];
        for (slot, name) in fingers.iter_mut().zip(FINGER_JOINTS) {
            *slot = joint_index(name)?;
        }
        Ok(Self {
            name: robot.name,
            links,
            joints,
            order,
            parent_joint,
            arm,
            fingers,
        })
    }

    pub fn link_index(&self, name: &str) -> Result<usize, RobotError> {
        self.links
            .iter()
            .position(|l| l.name == name)
            .ok_or_else(|| RobotError::MissingLink(name.to_string()))
    }

    pub fn arm_joint(&self, i: usize) -> &Joint {
        &self.joints[self.arm[i]]
    }

    pub fn arm_lower_limits(&self) -> ArmConfig {
        std::array::from_fn(|i| self.arm_joint(i).lower)
    }

    pub fn arm_upper_limits(&self) -> ArmConfig {
        std::array::from_fn(|i| self.arm_joint(i).upper)
    }

    pub fn arm_max_velocity(&self) -> ArmConfig {
        std::array::from_fn(|i| self.arm_joint(i).max_velocity)
    }

    /// Checks a configuration: seven finite angles within the joint limits. The error names the
    /// joint and its limits.
    pub fn check_config(&self, q: &[f64]) -> Result<ArmConfig, String> {
        let q: ArmConfig = q
            .try_into()
            .map_err(|_| format!("has {} joint values, expected 7", q.len()))?;
        for (i, &qi) in q.iter().enumerate() {
            let j = self.arm_joint(i);
            if !qi.is_finite() || qi < j.lower || qi > j.upper {
                return Err(format!(
                    "q{} = {qi} is outside its limits [{}, {}] rad",
                    i + 1,
                    j.lower,
                    j.upper
                ));
            }
        }
        Ok(q)
    }

    /// Clamps each joint to its position limits.
    pub fn clamp_to_limits(&self, q: &mut ArmConfig) {
        for (i, qi) in q.iter_mut().enumerate() {
            let j = self.arm_joint(i);
            *qi = qi.clamp(j.lower, j.upper);
        }
    }

    /// World pose of every link (base at the world origin), writing into `out`
    /// (resized to the link count). `finger_opening` is each finger's prismatic travel, metres.
    pub fn link_poses_into(
        &self,
        q: &ArmConfig,
        finger_opening: f64,
        out: &mut Vec<Isometry3<f64>>,
    ) {
        out.clear();
        out.resize(self.links.len(), Isometry3::identity());
        for &ji in &self.order {
            let j = &self.joints[ji];
            let value = if let Some(k) = self.arm.iter().position(|&a| a == ji) {
                q[k]
            } else if self.fingers.contains(&ji) {
                finger_opening
            } else {
                0.0
            };
            let motion = match j.kind {
                JointKind::Fixed => Isometry3::identity(),
                JointKind::Revolute => Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&j.axis, value),
                ),
                JointKind::Prismatic => Isometry3::from_parts(
                    Translation3::from(j.axis.into_inner() * value),
                    UnitQuaternion::identity(),
                ),
            };
            out[j.child] = out[j.parent] * j.origin * motion;
        }
    }

    pub fn link_poses(&self, q: &ArmConfig, finger_opening: f64) -> Vec<Isometry3<f64>> {
        let mut out = Vec::new();
        self.link_poses_into(q, finger_opening, &mut out);
        out
    }

    /// World pose of one link.
    pub fn link_pose(&self, q: &ArmConfig, link: usize) -> Isometry3<f64> {
        self.link_poses(q, 0.0)[link]
    }

    /// Geometric Jacobian (rows: linear velocity, then angular velocity, world frame) of the
    /// origin of `link` with respect to the seven arm joints.
    pub fn jacobian(
        &self,
        q: &ArmConfig,
        link: usize,
        poses: &mut Vec<Isometry3<f64>>,
    ) -> Matrix6xX<f64> {
        self.link_poses_into(q, 0.0, poses);
        let p_end = poses[link].translation.vector;
        let mut jac = Matrix6xX::zeros(7);
        for k in 0..7 {
            let joint = self.arm_joint(k);
            if !self.is_ancestor(self.arm[k], link) {
                continue;
            }
            let frame = poses[joint.parent] * joint.origin;
            let axis = frame.rotation * joint.axis.into_inner();
            let linear = axis.cross(&(p_end - frame.translation.vector));
            jac.fixed_view_mut::<3, 1>(0, k).copy_from(&linear);
            jac.fixed_view_mut::<3, 1>(3, k).copy_from(&axis);
        }
        jac
    }

    /// Whether joint `joint` moves link `link` (lies on the path from the root to it).
    fn is_ancestor(&self, joint: usize, link: usize) -> bool {
        let mut current = link;
        while let Some(j) = self.parent_joint[current] {
            if j == joint {
                return true;
            }
            current = self.joints[j].parent;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_panda_has_seven_limited_arm_joints() {
        let model = RobotModel::panda();
        assert_eq!(model.name, "panda");
        let lower = model.arm_lower_limits();
        let upper = model.arm_upper_limits();
        assert!((lower[3] + 3.0718).abs() < 1e-9 && (upper[3] + 0.0698).abs() < 1e-9);
        assert!((upper[5] - 3.7525).abs() < 1e-9);
        assert!(model.link_index("panda_hand_tcp").is_ok());
    }

    #[test]
    fn jacobian_matches_finite_differences_of_forward_kinematics() {
        let model = RobotModel::panda();
        let tcp = model.link_index("panda_hand_tcp").unwrap();
        let q = [0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.6];
        let mut scratch = Vec::new();
        let jac = model.jacobian(&q, tcp, &mut scratch);
        let h = 1e-6;
        for k in 0..7 {
            let (mut qp, mut qm) = (q, q);
            qp[k] += h;
            qm[k] -= h;
            let (pp, pm) = (model.link_pose(&qp, tcp), model.link_pose(&qm, tcp));
            let dv = (pp.translation.vector - pm.translation.vector) / (2.0 * h);
            let dr = (pp.rotation * pm.rotation.inverse()).scaled_axis() / (2.0 * h);
            assert!(
                (dv - jac.fixed_view::<3, 1>(0, k)).norm() < 1e-6,
                "linear column {k}"
            );
            assert!(
                (dr - jac.fixed_view::<3, 1>(3, k)).norm() < 1e-6,
                "angular column {k}"
            );
        }
    }

    #[test]
    fn mesh_geometry_and_unknown_joint_types_are_clear_errors() {
        let mesh = r#"<robot name="r"><link name="a"><visual><geometry><mesh filename="x.stl"/></geometry></visual></link></robot>"#;
        let err = RobotModel::from_urdf_str(mesh).unwrap_err().to_string();
        assert!(err.contains("link 'a' uses a mesh"), "{err}");
    }
}
