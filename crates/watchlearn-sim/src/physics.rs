//! The rapier world of the workcell: fixed scenery, the effector (robot links posed from forward
//! kinematics, or the human hand's segments) as kinematic bodies, and the held object, which rides in the gripper until it first touches
//! something and then falls under real dynamics.
//!
//! The arm is kinematic (not a rapier multibody) because kinematic multibody joints with limits
//! crash rapier 0.36.1, and posing link bodies from our FK is also the fastest option measured.

use nalgebra::{Isometry3, Vector3};
use rapier3d::prelude::*;

use crate::convert::{from_pose, from_vector, to_pose};
use crate::robot::ShapeKind;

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
    part_bodies: Vec<Option<RigidBodyHandle>>,
    pub object_body: RigidBodyHandle,
    object_colliders: Vec<ColliderHandle>,
    release_on_contact: bool,
    pub held: bool,
    particles: Vec<RigidBodyHandle>,
    grasp: Isometry3<f64>,
}

impl std::fmt::Debug for Workcell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workcell")
            .field("held", &self.held)
            .finish_non_exhaustive()
    }
}

/// The table: a 2 m × 2 m slab whose top is z = 0, shared by every task's physics and renders.
pub fn table() -> (ShapeKind, Isometry3<f64>) {
    (
        ShapeKind::Cuboid {
            half_extents: [1.0, 1.0, 0.02],
        },
        Isometry3::translation(0.3, 0.0, -0.02),
    )
}

/// Shapes of one rigid kinematic part (a robot link, a hand segment), in the part's frame.
pub type PartShapes = Vec<(ShapeKind, Isometry3<f64>)>;

impl Workcell {
    /// Builds the world: `scenery` is fixed; the effector's kinematic `parts` start at
    /// `part_poses` and hold the object at `tcp · object.grasp`.
    pub fn new(
        parts: &[PartShapes],
        part_poses: &[Isometry3<f64>],
        tcp: &Isometry3<f64>,
        scenery: &[(ShapeKind, Isometry3<f64>)],
        object: &HeldObjectSpec,
        particles: Option<&ParticleSpec>,
    ) -> Self {
        assert_eq!(parts.len(), part_poses.len(), "one pose per kinematic part");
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
        let part_bodies = parts
            .iter()
            .zip(part_poses)
            .map(|(shapes, pose)| {
                if shapes.is_empty() {
                    return None;
                }
                let body = world
                    .insert_body(RigidBodyBuilder::kinematic_position_based().pose(to_pose(pose)));
                for (shape, origin) in shapes {
                    let builder = collider_for(shape);
                    let local = builder.position;
                    world.insert_collider(
                        builder.position(to_pose(origin) * local).friction(0.8),
                        Some(body),
                    );
                }
                Some(body)
            })
            .collect();
        let object_pose = tcp * object.grasp;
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
            part_bodies,
            object_body,
            object_colliders,
            release_on_contact: object.release_on_contact,
            held: true,
            particles,
            grasp: object.grasp,
        }
    }

    /// Advances one physics substep with the effector's parts moving to `part_poses` and its
    /// TCP to `tcp`. While held, the object follows the TCP; the first contact releases it,
    /// with the velocity the effector gave it.
    pub fn substep(&mut self, part_poses: &[Isometry3<f64>], tcp: &Isometry3<f64>) {
        for (body, pose) in self.part_bodies.iter().zip(part_poses) {
            if let Some(handle) = body {
                self.world.bodies[*handle].set_next_kinematic_position(to_pose(pose));
            }
        }
        if self.held {
            let next = to_pose(&(tcp * self.grasp));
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
    /// Moves the effector's parts and, if held, the object (and any particles, rigidly with it)
    /// to a new pose instantly, with no dynamics. For rendering posed scenes (labelled images),
    /// not for episodes.
    pub fn teleport(&mut self, part_poses: &[Isometry3<f64>], tcp: &Isometry3<f64>) {
        for (body, pose) in self.part_bodies.iter().zip(part_poses) {
            if let Some(handle) = body {
                self.world.bodies[*handle].set_position(to_pose(pose), true);
            }
        }
        if self.held {
            let old = self.object_pose();
            let new = tcp * self.grasp;
            let delta = new * old.inverse();
            self.world.bodies[self.object_body].set_position(to_pose(&new), true);
            for h in &self.particles {
                let body = &mut self.world.bodies[*h];
                let p = delta * nalgebra::Point3::from(from_vector(body.translation()));
                body.set_position(to_pose(&Isometry3::translation(p.x, p.y, p.z)), true);
            }
        }
    }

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
