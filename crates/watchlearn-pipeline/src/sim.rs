//! `watchlearn sim render|gif|images|pairs`: looking at the simulator, labelled images for
//! training perception, and hand/robot image pairs for translation.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, GrayImage, ImageBuffer, Luma, RgbImage, RgbaImage};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use watchlearn_data::Episode;
use watchlearn_sim::arm::ArmController;
use watchlearn_sim::demonstrator::{Demonstrator, HumanMotionConfig};
use watchlearn_sim::embodiment::{Embodiment, KEYPOINT_NAMES};
use watchlearn_sim::env::{CameraView, Env, EnvConfig};
use watchlearn_sim::pour::pour_orientation;
use watchlearn_sim::task::TaskKind;

use super::demos::default_demonstrator;
use crate::progress::Progress;

fn rgb_of(view: &CameraView) -> RgbImage {
    RgbImage::from_raw(view.width as u32, view.height as u32, view.rgb.clone())
        .expect("view buffers match their size")
}

/// Depth as a grey image for people: near is bright, no reading is black.
fn depth_preview(depth_mm: &[u16], width: u32, height: u32) -> GrayImage {
    let valid = depth_mm.iter().copied().filter(|&d| d > 0);
    let (lo, hi) = valid.fold((u16::MAX, 0), |(lo, hi), d| (lo.min(d), hi.max(d)));
    let span = f32::from(hi.saturating_sub(lo)).max(1.0);
    GrayImage::from_fn(width, height, |x, y| {
        let d = depth_mm[(y * width + x) as usize];
        if d == 0 {
            Luma([0])
        } else {
            Luma([(255.0 - 215.0 * f32::from(d - lo) / span) as u8])
        }
    })
}

fn save(path: &Path, write: impl FnOnce(&Path) -> image::ImageResult<()>) -> anyhow::Result<()> {
    write(path).with_context(|| format!("cannot write {}", path.display()))
}

/// `watchlearn sim render`: PNGs of each task in both embodiments from both cameras, after
/// `steps` demonstrator steps (RGB and a depth preview), into `out`.
pub fn render(
    base: &EnvConfig,
    tasks: &[TaskKind],
    steps: usize,
    seed: u64,
    out: &Path,
) -> anyhow::Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::new();
    for &task in tasks {
        for embodiment in [Embodiment::Robot, Embodiment::Human] {
            let mut env = Env::new(EnvConfig {
                task,
                embodiment,
                ..base.clone()
            })?;
            let mut obs = env.reset(seed);
            let mut demo = Demonstrator::new(
                default_demonstrator(embodiment),
                env.task(),
                HumanMotionConfig::default(),
                seed,
            );
            for _ in 0..steps {
                if obs.state.done {
                    break;
                }
                let action = demo.act(env.task());
                obs = env.step(&action)?.obs;
            }
            for view in &obs.views {
                let stem = format!("{}-{}-{}", task.name(), embodiment.name(), view.name.name());
                let rgb_path = out.join(format!("{stem}.png"));
                save(&rgb_path, |p| rgb_of(view).save(p))?;
                let depth_path = out.join(format!("{stem}-depth.png"));
                let preview = depth_preview(&view.depth_mm, view.width as u32, view.height as u32);
                save(&depth_path, |p| preview.save(p))?;
                written.push(rgb_path);
                written.push(depth_path);
            }
        }
    }
    Ok(format!(
        "wrote {} images to {}",
        written.len(),
        out.display()
    ))
}

/// An animated GIF of `frames`, looping, `delay_ms` per frame. Written to a temporary name
/// and renamed, so a failed run leaves no broken GIF.
pub(crate) fn write_gif(
    out: &Path,
    frames: impl Iterator<Item = anyhow::Result<image::RgbImage>>,
    delay_ms: u32,
) -> anyhow::Result<()> {
    let temp = out.with_extension("gif.partial");
    let file =
        std::fs::File::create(&temp).with_context(|| format!("cannot write {}", temp.display()))?;
    let result = (|| -> anyhow::Result<()> {
        let mut encoder = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        encoder.set_repeat(Repeat::Infinite)?;
        for rgb in frames {
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(rgb?).to_rgba8();
            encoder.encode_frame(Frame::from_parts(
                rgba,
                0,
                0,
                Delay::from_numer_denom_ms(delay_ms, 1),
            ))?;
        }
        Ok(())
    })();
    if let Err(err) = result {
        let _ = std::fs::remove_file(&temp);
        return Err(err.context(format!("writing {}", out.display())));
    }
    std::fs::rename(&temp, out).with_context(|| format!("cannot write {}", out.display()))
}

/// `watchlearn sim gif EPISODE_DIR`: an animated GIF of one camera of an episode.
pub fn gif(
    episode_dir: &Path,
    camera: Option<&str>,
    out: Option<&Path>,
    every: usize,
) -> anyhow::Result<String> {
    let episode = Episode::open(episode_dir)?;
    let camera = match camera {
        Some(c) => c.to_string(),
        None => match episode.meta.cameras.first() {
            Some(c) => c.name.clone(),
            None => bail!("{}: the episode has no cameras", episode_dir.display()),
        },
    };
    let out: PathBuf = out.map_or_else(
        || episode_dir.join(format!("{camera}.gif")),
        Path::to_path_buf,
    );
    let every = every.max(1);
    let delay_ms = (1000.0 * every as f64 / episode.meta.fps).round() as u32;
    let frames = (0..episode.len())
        .step_by(every)
        .map(|i| episode.rgb(&camera, i).map_err(anyhow::Error::from));
    write_gif(&out, frames, delay_ms)?;
    Ok(format!(
        "wrote {} ({} frames of camera {camera})",
        out.display(),
        episode.len().div_ceil(every)
    ))
}

/// A random TCP pose around the task area, beyond the poses the task itself visits: anywhere
/// in a box over the table, rolled, yawed and tilted.
fn random_tcp_pose(task: TaskKind, rng: &mut impl Rng) -> Isometry3<f64> {
    let position = Vector3::new(
        rng.random_range(0.32..0.68),
        rng.random_range(-0.2..0.2),
        rng.random_range(0.14..0.40),
    );
    let base = match task {
        TaskKind::Place => ArmController::downward_orientation(),
        TaskKind::Pour => pour_orientation(rng.random_range(-2.3..0.2)),
    };
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-0.6..0.6));
    let tilt = UnitQuaternion::from_scaled_axis(Vector3::new(
        rng.random_range(-0.3..0.3),
        rng.random_range(-0.3..0.3),
        0.0,
    ));
    Isometry3::from_parts(Translation3::from(position), yaw * tilt * base)
}

/// `watchlearn sim images`: `count` labelled images per camera with scene variety on and
/// random wrist poses: `rgb/`, `depth/`, `labels/` and `labels.jsonl` (keypoints per image);
/// with `clean_plates`, also each view's clean plate (the scenery alone) in `plate/` and its
/// label image in `plate_labels/`, for a segmenter that sees the plate.
pub fn images(
    base: &EnvConfig,
    count: usize,
    seed: u64,
    clean_plates: bool,
    out: &Path,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let subs: &[&str] = if clean_plates {
        &["rgb", "depth", "labels", "plate", "plate_labels"]
    } else {
        &["rgb", "depth", "labels"]
    };
    for sub in subs {
        let dir = out.join(sub);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let labels_path = out.join("labels.jsonl");
    let temp = out.join("labels.jsonl.partial");
    let mut labels = std::io::BufWriter::new(
        std::fs::File::create(&temp).with_context(|| format!("cannot write {}", temp.display()))?,
    );
    let mut env = Env::new(EnvConfig {
        variety: true,
        ..base.clone()
    })?;
    let mut rng = StdRng::seed_from_u64(seed ^ 0x1abe_11ed);
    let bar = progress.bar(count as u64, "images");
    for i in 0..count {
        env.reset(seed.wrapping_add(i as u64));
        let pose = random_tcp_pose(base.task, &mut rng);
        let obs = env.pose_effector(pose);
        // Rendered after the posed views, from its own noise stream: the images are the same
        // with or without plates.
        let plates = if clean_plates {
            env.observe_clean_plate()
        } else {
            Vec::new()
        };
        for (c, (view, rig)) in obs.views.iter().zip(env.cameras()).enumerate() {
            let name = format!("{i:06}_{}.png", view.name.name());
            let rgb_path = out.join("rgb").join(&name);
            save(&rgb_path, |p| rgb_of(view).save(p))?;
            let depth: ImageBuffer<Luma<u16>, Vec<u16>> =
                ImageBuffer::from_raw(view.width as u32, view.height as u32, view.depth_mm.clone())
                    .expect("depth matches size");
            let depth_path = out.join("depth").join(&name);
            save(&depth_path, |p| depth.save(p))?;
            let mask = label_image(view);
            let mask_path = out.join("labels").join(&name);
            save(&mask_path, |p| mask.save(p))?;
            if let Some(plate) = plates.get(c) {
                save(&out.join("plate").join(&name), |p| rgb_of(plate).save(p))?;
                save(&out.join("plate_labels").join(&name), |p| {
                    label_image(plate).save(p)
                })?;
            }
            let mut record = serde_json::json!({
                "rgb": format!("rgb/{name}"),
                "depth": format!("depth/{name}"),
                "mask": format!("labels/{name}"),
                "camera": view.name.name(),
                "scene": i,
                "embodiment": base.embodiment.name(),
                "task": base.task.name(),
                "intrinsics": rig.camera.intrinsics,
                "camera_to_world": watchlearn_data::PoseRecord::from_isometry(&rig.camera.pose.0),
                "keypoint_names": KEYPOINT_NAMES,
                "keypoints": view.keypoints.iter().map(|k| serde_json::json!({
                    "uv": k.uv, "depth_m": k.depth_m, "visible": k.visible
                })).collect::<Vec<_>>(),
                "keypoints_world": obs.keypoints_world.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
            });
            if clean_plates {
                record["plate"] = format!("plate/{name}").into();
                record["plate_mask"] = format!("plate_labels/{name}").into();
            }
            writeln!(labels, "{record}")
                .with_context(|| format!("cannot write {}", temp.display()))?;
        }
        bar.inc(1);
    }
    bar.finish();
    labels
        .flush()
        .with_context(|| format!("cannot write {}", temp.display()))?;
    drop(labels);
    std::fs::rename(&temp, &labels_path)
        .with_context(|| format!("cannot write {}", labels_path.display()))?;
    Ok(format!(
        "wrote {} labelled images ({} per camera) to {}",
        count * env.cameras().len(),
        count,
        out.display()
    ))
}

/// A view's object ids as an 8-bit image.
fn label_image(view: &CameraView) -> GrayImage {
    GrayImage::from_raw(
        view.width as u32,
        view.height as u32,
        view.labels.iter().map(|&l| l.min(255) as u8).collect(),
    )
    .expect("labels match size")
}

/// `watchlearn sim pairs`: `count` random states (scene, cameras, effector pose), each rendered
/// with the human hand into `out/hand/` and with the robot into `out/robot/` under the same
/// file name. Written into `*.partial` folders renamed at the end, so an interrupted run leaves
/// no half set.
pub fn pairs(
    base: &EnvConfig,
    count: usize,
    seed: u64,
    out: &Path,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let mut envs = Vec::new();
    let mut dirs = Vec::new();
    for (embodiment, name) in [(Embodiment::Human, "hand"), (Embodiment::Robot, "robot")] {
        envs.push(Env::new(EnvConfig {
            embodiment,
            ..base.clone()
        })?);
        let (done, temp) = (out.join(name), out.join(format!("{name}.partial")));
        if done.exists() {
            bail!("{}: exists; choose another folder", done.display());
        }
        std::fs::create_dir_all(&temp)
            .with_context(|| format!("cannot create {}", temp.display()))?;
        dirs.push((temp, done));
    }
    let mut rng = StdRng::seed_from_u64(seed ^ 0x9a12_5e75);
    let bar = progress.bar(count as u64, "pairs");
    for i in 0..count {
        let pose = random_tcp_pose(base.task, &mut rng);
        for (env, (temp, _)) in envs.iter_mut().zip(&dirs) {
            env.reset(seed.wrapping_add(i as u64));
            let obs = env.pose_effector(pose);
            for view in &obs.views {
                let path = temp.join(format!("{i:06}_{}.png", view.name.name()));
                save(&path, |p| rgb_of(view).save(p))?;
            }
        }
        bar.inc(1);
    }
    bar.finish();
    for (temp, done) in &dirs {
        std::fs::rename(temp, done).with_context(|| format!("cannot write {}", done.display()))?;
    }
    Ok(format!(
        "wrote {count} states × {} cameras as hand/ and robot/ images in {}",
        envs[0].cameras().len(),
        out.display()
    ))
}
