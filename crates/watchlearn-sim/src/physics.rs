//! The rapier world of the workcell: fixed scenery, the arm as kinematic link bodies posed from
//! forward kinematics, and the held object, which rides in the gripper until it first touches
//! something and then falls under real dynamics.
//!
//! The arm is kinematic (not a rapier multibody) because kinematic multibody joints with limits
//! crash rapier 0.36.1, and posing link bodies from our FK is also the fastest option measured.

use nalgebra::{Isometry3, Vector3};
use rapier3d::prelude::*;

use crate::convert::{from_pose, from_vector, to_pose};
use crate::robot::{ArmConfig, RobotModel, ShapeKind};

/// Physics step, seconds (240 Hz).
pub const PHYSICS_DT: f64 = 1.0 / 240.0;
/// Physics substeps per 20 Hz control step.
pub const SUBSTEPS: usize = 12;

pub(crate) fn collider_for(shape: &ShapeKind) -> ColliderBuilder {
    // rapier's cylinders and capsules run along y; URDF's along z.
    let z_to_y = Isometry3::rotation(Vector3::x() * std::f64::consts::FRAC_PI_2);
    match *shape {
        ShapeKind::Cuboid {
            half_extents: [x, y, z],
        } => ColliderBuilder::cuboid(x as f32, y as f32, z as f32),
        ShapeKind::Sphere { radius } => ColliderBuilder::ball(radius as f32),
        ShapeKind::Cylinder {
            radius,
            half_length,
        } => {
            ColliderBuilder::cylinder(half_length as f32, radius as f32).position(to_pose(&z_to_y))
        }
        ShapeKind::Capsule {
            radius,
            half_length,
        } => {
            ColliderBuilder::capsule_y(half_length as f32, radius as f32).position(to_pose(&z_to_y))
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct HeldObjectSpec {
    /// Shapes in the object's frame (one for a USB stick; a compound for a cup).
    pub shapes: Vec<(ShapeKind, Isometry3<f64>)>,
    pub mass_kg: f64,
    pub friction: f64,
    /// Object pose in the TCP frame while held.
    pub grasp: Isometry3<f64>,
    /// Let go at the first contact with anything (placement); otherwise held throughout.
    pub release_on_contact: bool,
}

/// Loose dynamic spheres (the pouring task's particles).
#[derive(Debug, Clone, PartialEq)]
pub struct ParticleSpec {
    pub radius_m: f64,
    pub mass_kg: f64,
    pub positions: Vec<Vector3<f64>>,
}

/// Rapier state of one workcell.
pub struct Workcell {
    pub world: PhysicsWorld,
    link_bodies: Vec<Option<RigidBodyHandle>>,
    pub object_body: RigidBodyHandle,
    object_colliders: Vec<ColliderHandle>,
    release_on_contact: bool,
    pub held: bool,
    particles: Vec<RigidBodyHandle>,
    tcp_link: usize,
    grasp: Isometry3<f64>,
    poses: Vec<Isometry3<f64>>,
}

impl std::fmt::Debug for Workcell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workcell")
            .field("held", &self.held)
            .finish_non_exhaustive()
    }
}

impl Workcell {
    /// Builds the world: `scenery` are fixed (shape, pose, friction) triples; the arm starts at
    /// `q` holding the object.
    pub fn new(
        model: &RobotModel,
        q: &ArmConfig,
        finger_opening: f64,
        scenery: &[(ShapeKind, Isometry3<f64>)],
        object: &HeldObjectSpec,
        particles: Option<&ParticleSpec>,
    ) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        let params = &mut world.integration_parameters;
        params.dt = PHYSICS_DT as f32;
        // Defaults assume metre-sized objects; ours are centimetres (3–4× faster, see issue).
        params.length_unit = 0.1;
        params.contact_softness.natural_frequency = 120.0;
        for (shape, pose) in scenery {
            world.insert_collider(
                collider_for(shape).position(to_pose(pose)).friction(0.8),
                None,
            );
        }
        let tcp_link = model
            .link_index("panda_hand_tcp")
            .expect("Panda has a TCP frame");
        let mut poses = Vec::new();
        model.link_poses_into(q, finger_opening, &mut poses);
        let mut link_bodies = vec![None; model.links.len()];
        for (i, link) in model.links.iter().enumerate() {
            if link.shapes.is_empty() {
                continue;
            }
            let body = world
                .insert_body(RigidBodyBuilder::kinematic_position_based().pose(to_pose(&poses[i])));
            for shape in &link.shapes {
                let relative = to_pose(&shape.origin);
                let builder = collider_for(&shape.kind);
                let local = builder.position;
                world.insert_collider(builder.position(relative * local).friction(0.8), Some(body));
            }
            link_bodies[i] = Some(body);
        }
        let object_pose = poses[tcp_link] * object.grasp;
        let object_body = world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .pose(to_pose(&object_pose))
                .ccd_enabled(true),
        );
        let part_mass = object.mass_kg / object.shapes.len() as f64;
        let object_colliders = object
            .shapes
            .iter()
            .map(|(shape, pose)| {
                let builder = collider_for(shape);
                let local = builder.position;
                world.insert_collider(
                    builder
                        .position(to_pose(pose) * local)
                        .mass(part_mass as f32)
                        .friction(object.friction as f32)
                        .active_collision_types(
                            ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_FIXED,
                        ),
                    Some(object_body),
                )
            })
            .collect();
        let particles = particles.map_or_else(Vec::new, |spec| {
            spec.positions
                .iter()
                .map(|p| {
                    let body = world.insert_body(
                        RigidBodyBuilder::dynamic()
                            .pose(to_pose(&Isometry3::translation(p.x, p.y, p.z)))
                            .ccd_enabled(true)
                            .angular_damping(1.0),
                        // rapier has no rolling friction; damping stands in for it.
                    );
                    world.insert_collider(
                        ColliderBuilder::ball(spec.radius_m as f32)
                            .mass(spec.mass_kg as f32)
                            .friction(0.2),
                        Some(body),
                    );
                    body
                })
                .collect()
        });
        Self {
            world,
            link_bodies,
            object_body,
            object_colliders,
            release_on_contact: object.release_on_contact,
            held: true,
            particles,
            tcp_link,
            grasp: object.grasp,
            poses,
        }
    }

    /// Advances one physics substep with the arm moving to `q` (and fingers to `finger_opening`).
    /// While held, the object follows the TCP; the first contact releases it, with the velocity
    /// the gripper gave it.
    pub fn substep(&mut self, model: &RobotModel, q: &ArmConfig, finger_opening: f64) {
        model.link_poses_into(q, finger_opening, &mut self.poses);
        for (i, body) in self.link_bodies.iter().enumerate() {
            if let Some(handle) = body {
                self.world.bodies[*handle].set_next_kinematic_position(to_pose(&self.poses[i]));
            }
        }
        if self.held {
            let next = to_pose(&(self.poses[self.tcp_link] * self.grasp));
            self.world.bodies[self.object_body].set_next_kinematic_position(next);
        }
        self.world.step();
        if self.held && self.release_on_contact && self.object_touches_something() {
            self.release();
        }
    }

    fn object_touches_something(&self) -> bool {
        self.object_colliders.iter().any(|&c| {
            self.world
                .narrow_phase
                .contact_pairs_with(c)
                .any(|pair| pair.has_any_active_contact())
        })
    }

    fn release(&mut self) {
        let body = &mut self.world.bodies[self.object_body];
        let linvel = body.linvel();
        body.set_body_type(RigidBodyType::Dynamic, true);
        body.set_linvel(linvel, true);
        self.held = false;
    }

    pub fn object_pose(&self) -> Isometry3<f64> {
        from_pose(self.world.bodies[self.object_body].position())
    }

    /// Linear and angular speed of the object, m/s and rad/s.
    pub fn object_speed(&self) -> (f64, f64) {
        let body = &self.world.bodies[self.object_body];
        (
            from_vector(body.linvel()).norm(),
            from_vector(body.angvel()).norm(),
        )
    }
}

impl Workcell {
    /// World positions of the particles.
    pub fn particle_positions(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        self.particles
            .iter()
            .map(|h| from_vector(self.world.bodies[*h].translation()))
    }

    /// Largest particle speed, m/s (0 without particles).
    pub fn max_particle_speed(&self) -> f64 {
        self.particles
            .iter()
            .map(|h| from_vector(self.world.bodies[*h].linvel()).norm())
            .fold(0.0, f64::max)
    }
}
