//! What the cameras see: turns a task's state into a render `Scene` (scenery, held object,
//! particles, the acting embodiment), with the colours, lighting, background and distractors
//! of a `SceneStyle`. `SceneStyle::random` is the "complex scenes" variety used to train
//! perception; the plain style is the task as the policy sees it.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::embodiment::{Effector, HumanAppearance, SKIN_TONES};
use crate::render::{Frame, Scene, SceneItem};
use crate::robot::ShapeKind;
use crate::task::{SceneryRole, Task};

/// Object ids written into the label images (masks). 0 is the background.
pub mod labels {
    pub const BACKGROUND: u16 = crate::render::BACKGROUND_LABEL;
    pub const TABLE: u16 = 1;
    pub const FIXTURE: u16 = 2;
    pub const TARGET: u16 = 3;
    pub const OBJECT: u16 = 4;
    pub const PARTICLES: u16 = 5;
    /// The robot or the human hand and forearm.
    pub const EFFECTOR: u16 = 6;
    pub const DISTRACTOR: u16 = 7;
    /// The calibration board (only in the frames before a recording).
    pub const BOARD: u16 = 8;
    /// Names by id, for metadata.
    pub const NAMES: [(u16, &str); 9] = [
        (BACKGROUND, "background"),
        (TABLE, "table"),
        (FIXTURE, "fixture"),
        (TARGET, "target"),
        (OBJECT, "object"),
        (PARTICLES, "particles"),
        (EFFECTOR, "effector"),
        (DISTRACTOR, "distractor"),
        (BOARD, "board"),
    ];
}

/// A pattern painted where no object is hit (the wall behind the workcell).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Background {
    Solid {
        rgb: [f32; 3],
    },
    Checker {
        a: [f32; 3],
        b: [f32; 3],
        cell_px: f32,
    },
    Stripes {
        a: [f32; 3],
        b: [f32; 3],
        period_px: f32,
        angle_rad: f32,
    },
    /// Smooth value noise between two colours.
    Noise {
        a: [f32; 3],
        b: [f32; 3],
        scale_px: f32,
        seed: u32,
    },
}

/// Colours and lighting of a scene, and any distractor objects.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneStyle {
    pub background: Background,
    pub table_rgb: [f32; 3],
    pub fixture_rgb: [f32; 3],
    pub target_rgb: [f32; 3],
    pub object_rgb: [f32; 3],
    pub particle_rgb: [f32; 3],
    pub light_direction: [f64; 3],
    pub ambient: f32,
    pub diffuse: f32,
    pub human: HumanAppearance,
    pub distractors: Vec<SceneItem>,
}

impl Default for SceneStyle {
    fn default() -> Self {
        Self {
            background: Background::Solid {
                rgb: [0.55, 0.6, 0.65],
            },
            table_rgb: [0.72, 0.66, 0.56],
            fixture_rgb: [0.35, 0.45, 0.6],
            target_rgb: [0.85, 0.2, 0.2],
            // The USB stick is dark; the cup a light grey.
            object_rgb: [0.12, 0.12, 0.14],
            particle_rgb: [0.95, 0.75, 0.1],
            light_direction: [0.4, 0.3, 1.0],
            ambient: 0.45,
            diffuse: 0.6,
            human: HumanAppearance::default(),
            distractors: Vec::new(),
        }
    }
}

fn random_rgb(rng: &mut impl Rng) -> [f32; 3] {
    [rng.random(), rng.random(), rng.random()]
}

/// `base` with each channel moved by up to ±`amount`.
fn jitter_rgb(rng: &mut impl Rng, base: [f32; 3], amount: f32) -> [f32; 3] {
    base.map(|c| (c + rng.random_range(-amount..=amount)).clamp(0.0, 1.0))
}

impl SceneStyle {
    /// The task's own look for `task` (the cup is light, the USB stick dark).
    pub fn plain(task: &Task) -> Self {
        let mut style = Self::default();
        if matches!(task, Task::Pour(_)) {
            style.object_rgb = [0.85, 0.85, 0.88];
        }
        style
    }

    /// Random variety: background pattern, colours of table and fixtures, lighting, skin and
    /// sleeve, and up to four distractor objects on the table away from the task's area.
    pub fn random(task: &Task, rng: &mut impl Rng) -> Self {
        let mut style = Self::plain(task);
        let (a, b) = (random_rgb(rng), random_rgb(rng));
        style.background = match rng.random_range(0..4) {
            0 => Background::Solid { rgb: a },
            1 => Background::Checker {
                a,
                b,
                cell_px: rng.random_range(4.0..32.0),
            },
            2 => Background::Stripes {
                a,
                b,
                period_px: rng.random_range(6.0..40.0),
                angle_rad: rng.random_range(0.0..std::f32::consts::PI),
            },
            _ => Background::Noise {
                a,
                b,
                scale_px: rng.random_range(8.0..48.0),
                seed: rng.random(),
            },
        };
        style.table_rgb = jitter_rgb(rng, style.table_rgb, 0.25);
        style.fixture_rgb = random_rgb(rng);
        style.target_rgb = jitter_rgb(rng, style.target_rgb, 0.15);
        style.light_direction = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(0.4..1.5),
        ];
        style.ambient = rng.random_range(0.3..0.6);
        style.diffuse = rng.random_range(0.35..0.75);
        let skin = SKIN_TONES[rng.random_range(0..SKIN_TONES.len())];
        style.human = HumanAppearance {
            skin_rgb: jitter_rgb(rng, skin, 0.04),
            sleeve_rgb: random_rgb(rng),
            ..HumanAppearance::default()
        };
        let count = rng.random_range(0..=4);
        for _ in 0..count {
            let shape = match rng.random_range(0..3) {
                0 => ShapeKind::Cuboid {
                    half_extents: [
                        rng.random_range(0.015..0.05),
                        rng.random_range(0.015..0.05),
                        rng.random_range(0.01..0.05),
                    ],
                },
                1 => ShapeKind::Cylinder {
                    radius: rng.random_range(0.015..0.04),
                    half_length: rng.random_range(0.02..0.07),
                },
                _ => ShapeKind::Sphere {
                    radius: rng.random_range(0.015..0.04),
                },
            };
            let half_height = match shape {
                ShapeKind::Cuboid { half_extents } => half_extents[2],
                ShapeKind::Cylinder { half_length, .. } => half_length,
                ShapeKind::Sphere { radius } => radius,
                ShapeKind::Capsule {
                    radius,
                    half_length,
                } => radius + half_length,
            };
            // On the table, left or right of the task area (|y| ≥ 0.3 m) so it never blocks it.
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let pose = Isometry3::from_parts(
                Translation3::new(
                    rng.random_range(0.25..0.85),
                    side * rng.random_range(0.3..0.5),
                    half_height,
                ),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(0.0..6.3)),
            );
            style.distractors.push(SceneItem {
                shape,
                pose,
                rgb: random_rgb(rng),
                label: labels::DISTRACTOR,
            });
        }
        style
    }
}

/// Who is in a composed scene besides the scenery.
#[derive(Debug, Clone, Copy)]
pub enum Cast<'a> {
    /// The task's own effector with the held object and particles: what the cameras see.
    Everything,
    /// The scenery alone, as before the person walks in with the object: the clean plate.
    SceneryOnly,
    /// The held object and particles where they are, held by `effector` instead of the task's
    /// own (the robot standing in for the person, for paired ground truth).
    HeldBy(&'a Effector),
}

/// Fills `scene` with everything visible in `task` now, styled by `style`. The human's colours
/// are the effector's own (`Effector::set_appearance`), so that a style is applied once per
/// episode, not per frame.
pub fn compose(task: &Task, style: &SceneStyle, scene: &mut Scene) {
    compose_cast(task, style, Cast::Everything, scene);
}

/// [`compose`] with another cast (see [`Cast`]).
pub fn compose_cast(task: &Task, style: &SceneStyle, cast: Cast, scene: &mut Scene) {
    scene.items.clear();
    scene.background_rgb = match style.background {
        Background::Solid { rgb } => rgb,
        Background::Checker { a, .. }
        | Background::Stripes { a, .. }
        | Background::Noise { a, .. } => a,
    };
    scene.light_direction = style.light_direction;
    scene.ambient = style.ambient;
    scene.diffuse = style.diffuse;
    for (role, shape, pose) in task.scenery() {
        let (rgb, label) = match role {
            SceneryRole::Table => (style.table_rgb, labels::TABLE),
            SceneryRole::Fixture => (style.fixture_rgb, labels::FIXTURE),
            SceneryRole::Target => (style.target_rgb, labels::TARGET),
        };
        scene.items.push(SceneItem {
            shape,
            pose,
            rgb,
            label,
        });
    }
    let effector = match cast {
        Cast::Everything => task.effector(),
        Cast::HeldBy(effector) => effector,
        Cast::SceneryOnly => {
            scene.items.extend(style.distractors.iter().copied());
            return;
        }
    };
    let state = task.state();
    for (shape, origin) in task.object_shapes() {
        scene.items.push(SceneItem {
            shape,
            pose: state.object * origin,
            rgb: style.object_rgb,
            label: labels::OBJECT,
        });
    }
    let (particles, radius) = task.particles();
    for p in particles {
        scene.items.push(SceneItem {
            shape: ShapeKind::Sphere { radius },
            pose: Isometry3::translation(p.x, p.y, p.z),
            rgb: style.particle_rgb,
            label: labels::PARTICLES,
        });
    }
    let mut poses = Vec::new();
    effector.part_poses_into(state.opening, &mut poses);
    for part in effector.visual_parts() {
        scene.items.push(SceneItem {
            shape: part.shape,
            pose: poses[part.part] * part.origin,
            rgb: part.rgb,
            label: labels::EFFECTOR,
        });
    }
    scene.items.extend(style.distractors.iter().copied());
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [u8; 3] {
    std::array::from_fn(|i| ((a[i] + (b[i] - a[i]) * t).clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
}

/// Hash of a lattice point to [0, 1).
fn lattice(seed: u32, x: i32, y: i32) -> f32 {
    let mut h = seed ^ (x as u32).wrapping_mul(0x85eb_ca6b) ^ (y as u32).wrapping_mul(0xc2b2_ae35);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    (h & 0xff_ffff) as f32 / 16_777_216.0
}

fn value_noise(seed: u32, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (ix, iy) = (x0 as i32, y0 as i32);
    let top = lattice(seed, ix, iy) * (1.0 - sx) + lattice(seed, ix + 1, iy) * sx;
    let bottom = lattice(seed, ix, iy + 1) * (1.0 - sx) + lattice(seed, ix + 1, iy + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// Paints the background pattern into the pixels where nothing was hit. Written here (not a
/// texture crate) because it is a few lines on buffers the rasterizer already owns.
pub fn paint_background(frame: &mut Frame, background: &Background) {
    if let Background::Solid { .. } = background {
        return; // the rasterizer already cleared to it
    }
    for py in 0..frame.height {
        for px in 0..frame.width {
            let i = py * frame.width + px;
            if frame.labels[i] != 0 {
                continue;
            }
            let (x, y) = (px as f32, py as f32);
            let rgb = match *background {
                Background::Solid { rgb } => mix(rgb, rgb, 0.0),
                Background::Checker { a, b, cell_px } => {
                    let odd = ((x / cell_px).floor() as i64 + (y / cell_px).floor() as i64) & 1;
                    mix(a, b, odd as f32)
                }
                Background::Stripes {
                    a,
                    b,
                    period_px,
                    angle_rad,
                } => {
                    let t = (x * angle_rad.cos() + y * angle_rad.sin()) / period_px;
                    mix(a, b, (t * std::f32::consts::TAU).sin() * 0.5 + 0.5)
                }
                Background::Noise {
                    a,
                    b,
                    scale_px,
                    seed,
                } => mix(a, b, value_noise(seed, x / scale_px, y / scale_px)),
            };
            frame.rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
        }
    }
}
