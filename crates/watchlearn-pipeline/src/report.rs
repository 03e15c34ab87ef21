//! The report of `watchlearn run`: `report.md` (figures linked), `report.html` (the same,
//! self-contained: figures embedded as data URIs) and `summary.json` (every number). It only
//! reads what the stages wrote; nothing here trains or evaluates.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use base64::Engine;
use watchlearn_eval::CellResult;
use watchlearn_nn::{LibtorchInfo, Runtime};
use watchlearn_sim::task::TaskKind;

use super::pipeline::TaskOutputs;
use super::stages::StageSummary;
use crate::policy::ImageStream;
use crate::summary::{Machine, Summary, TaskSummary, Versions};
use crate::tracking::TrackingReport;
use crate::translate::Selection;

/// Everything the report is made from.
#[derive(Debug)]
pub struct Report {
    pub out: PathBuf,
    pub profile: String,
    pub config_text: String,
    pub runtime: Runtime,
    pub threads: usize,
    pub tasks: Vec<TaskOutputs>,
    pub stages: Vec<StageSummary>,
    pub wall_s: f64,
}

/// A piece of the report, rendered both as Markdown and as HTML.
#[derive(Debug, Clone)]
pub enum Block {
    Heading(usize, String),
    Text(String),
    /// Header row, then rows.
    Table(Vec<String>, Vec<Vec<String>>),
    /// A figure, path relative to the run folder.
    Figure(String, String),
    Code(String),
}

/// The paper's Tables 3 and 4 (success %, start offsets 0 / 3 / 5 cm) and Table 5.
pub(crate) fn paper_rows(task: TaskKind) -> [(&'static str, [f64; 3]); 2] {
    match task {
        TaskKind::Place => [("BC", [99.0, 95.0, 88.0]), ("SQIL", [100.0, 98.0, 97.0])],
        TaskKind::Pour => [("BC", [99.0, 92.0, 88.0]), ("SQIL", [98.0, 95.0, 92.0])],
    }
}

fn paper_table5(task: TaskKind) -> (f64, f64) {
    match task {
        TaskKind::Place => (100.0, 70.0),
        TaskKind::Pour => (100.0, 0.0),
    }
}

/// The first `n` numbers of a vector, two decimals, joined by `separator` (NaN where one is
/// missing): how reports print x / y / z.
pub(crate) fn numbers(v: &[f64], n: usize, separator: &str) -> String {
    (0..n)
        .map(|i| format!("{:.2}", v.get(i).copied().unwrap_or(f64::NAN)))
        .collect::<Vec<_>>()
        .join(separator)
}

/// The paper's Table 1: mean total wrist motion recovered from 20 demonstrations, cm.
const PAPER_TABLE1: [f64; 3] = [21.385, 20.455, -1.114];

/// Table rows "label | a | b | …": each label and the first `columns` numbers of its vector,
/// two decimals (NaN where one is missing).
fn vector_rows(rows: &[(&str, &Vec<f64>)], columns: usize) -> Vec<Vec<String>> {
    rows.iter()
        .map(|(label, v)| {
            let mut row = vec![label.to_string()];
            row.extend(
                (0..columns).map(|i| format!("{:.2}", v.get(i).copied().unwrap_or(f64::NAN))),
            );
            row
        })
        .collect()
}

/// Whether a pooled cell of `runs` policies is one episode per policy (each seed's cell n = 1).
/// The evaluation row of the BC policy a task hands on.
fn handed_on_label(t: &TaskOutputs, ensemble_label: &str) -> String {
    match (t.bc_seeds.len() > 1, t.bc_choice.ensemble) {
        (false, _) => "BC".into(),
        (true, true) => ensemble_label.into(),
        (true, false) => format!("BC seed {}", t.bc_choice.best_seed),
    }
}

fn of_one_episode_each(c: &CellResult, runs: usize) -> bool {
    c.distinct_episodes == runs && c.trials > runs
}

pub(crate) fn cell_text(c: &CellResult) -> String {
    if c.single_episode() {
        return format!("{:.0} % (n = 1)", 100.0 * c.success_rate);
    }
    format!(
        "{:.0} % [{:.0}, {:.0}]",
        100.0 * c.success_rate,
        100.0 * c.wilson_95[0],
        100.0 * c.wilson_95[1]
    )
}

impl Report {
    fn rel(&self, path: &Path) -> String {
        path.strip_prefix(&self.out)
            .unwrap_or(path)
            .display()
            .to_string()
    }

    /// Writes the three files; returns the text to print (the tables and where they are).
    pub fn write(&self) -> anyhow::Result<String> {
        let libtorch = LibtorchInfo::collect();
        let machine = Machine::this();
        let mut blocks = vec![
            Block::Heading(1, "watchlearn run".into()),
            Block::Text(format!(
                "Tasks: {}. {}, seed {}, device {}, {} threads; watchlearn {}, libtorch {}; \
                 machine: {}. Wall time of this invocation: {:.0} s.",
                self.tasks
                    .iter()
                    .map(|t| t.task.name())
                    .collect::<Vec<_>>()
                    .join(", "),
                self.profile,
                self.runtime.seed,
                self.runtime.device_label(),
                self.threads,
                env!("CARGO_PKG_VERSION"),
                libtorch.version,
                machine.describe(),
                self.wall_s
            )),
        ];
        let mut tasks = BTreeMap::new();
        let mut printed = String::new();
        for t in &self.tasks {
            let (task_blocks, task_summary, text) = self.task_section(t)?;
            blocks.extend(task_blocks);
            tasks.insert(t.task.name().into(), task_summary);
            printed += &text;
        }
        blocks.push(Block::Heading(2, "Stages".into()));
        blocks.push(Block::Text(
            "Wall time per stage; a cached stage shows the time it took when it ran. Stages \
             are keyed by a hash of their inputs and config (`stages/*.json`)."
                .into(),
        ));
        let mut rows = Vec::new();
        let mut total = 0.0;
        for s in &self.stages {
            total += s.seconds;
            rows.push(vec![
                s.task.clone(),
                s.stage.clone(),
                format!("{:?}", s.outcome).to_lowercase(),
                format!("{:.1}", s.seconds),
                s.attempts.to_string(),
            ]);
        }
        rows.push(vec![
            "all".into(),
            "total".into(),
            String::new(),
            format!("{total:.1}"),
            String::new(),
        ]);
        blocks.push(Block::Table(
            ["task", "stage", "this run", "seconds", "attempts"]
                .map(String::from)
                .to_vec(),
            rows,
        ));
        blocks.push(Block::Heading(2, "Config".into()));
        blocks.push(Block::Code(self.config_text.clone()));

        let summary = Summary {
            profile: self.profile.clone(),
            seed: self.runtime.seed,
            device: self.runtime.device_label(),
            threads: self.threads,
            versions: Versions {
                watchlearn: env!("CARGO_PKG_VERSION").into(),
                libtorch: libtorch.version.clone(),
            },
            machine,
            wall_s: self.wall_s,
            stages: self.stages.clone(),
            tasks,
        };
        let md = markdown(&blocks);
        let html = html(&self.out, "watchlearn run", &blocks)?;
        let json = summary.to_json()?;
        for (name, text) in [
            ("summary.json", &json),
            ("report.md", &md),
            ("report.html", &html),
        ] {
            let path = self.out.join(name);
            crate::io::write_atomically(&path, |p| Ok(std::fs::write(p, text)?))?;
        }
        Ok(format!(
            "{printed}stages: {:.0} s in all, this invocation {:.0} s\nreport: {} ({}, {})\n",
            self.stages.iter().map(|s| s.seconds).sum::<f64>(),
            self.wall_s,
            self.out.join("report.md").display(),
            self.out.join("report.html").display(),
            self.out.join("summary.json").display()
        ))
    }

    /// One task's blocks, its summary and the text printed at the end.
    fn task_section(&self, t: &TaskOutputs) -> anyhow::Result<(Vec<Block>, TaskSummary, String)> {
        let task = t.task;
        let dir = &t.dir;
        let mut blocks = vec![Block::Heading(2, format!("Task: {}", task.name()))];
        let mut printed = String::new();
        // BC may also learn from the recorded frames (`[run] bc_images`); its run says which.
        let kept_bc = dir.join(super::pipeline::bc_dir_name(t.bc_choice.best_seed));
        let bc_images = crate::policy::trained_on_images(&kept_bc)?;
        let tr = dir.join("translate");
        let cyclegan = tr.join("selection.json").is_file();
        let translated = if cyclegan {
            "CycleGAN-translated images"
        } else {
            "robot-overlay images"
        };
        let images = if bc_images == ImageStream::TranslatedAndRgb {
            format!("{translated} (BC: each frame also as recorded)")
        } else {
            translated.to_string()
        };
        blocks.push(Block::Text(format!(
            "{} simulated human demonstrations; policies learn from {images} and \
             keypoint-tracked actions, and are evaluated on the simulated robot.",
            t.demos
        )));

        // Keypoints (and the paper's Table 1).
        let kp = dir.join("keypoints");
        let tracking: TrackingReport = crate::io::read_json(&kp.join("eval-demos.json"))?;
        blocks.push(Block::Heading(3, "Keypoint tracking".into()));
        blocks.push(Block::Text(format!(
            "Tracked on the {} demonstrations (camera {}) against the simulator's truth:",
            tracking.episodes, tracking.camera
        )));
        let mut rows = Vec::new();
        // Tracking reports written before the hidden-from-depth measurement lack its columns.
        let with_hidden = tracking
            .keypoints
            .iter()
            .all(|k| k.hidden_in_depth_fraction.is_some_and(|h| !h.is_nan()));
        for k in &tracking.keypoints {
            let mut row = vec![
                k.name.clone(),
                format!("{:.2} / {:.2}", k.error_2d_px_mean, k.error_2d_px_p95),
                format!("{:.2} / {:.2}", k.error_3d_cm_mean, k.error_3d_cm_p95),
            ];
            if with_hidden {
                row.push(format!(
                    "{:.0} %",
                    k.hidden_in_depth_fraction.unwrap_or(f64::NAN) * 100.0
                ));
                row.push(
                    k.error_3d_cm_mean_seen
                        .map_or_else(|| "no frame".to_string(), |e| format!("{e:.2}")),
                );
            }
            rows.push(row);
        }
        let mut header = vec![
            "keypoint",
            "2D error px (mean / p95)",
            "3D error cm (mean / p95)",
        ];
        if with_hidden {
            header.extend(["hidden from depth", "3D error cm where seen"]);
        }
        blocks.push(Block::Table(
            header.into_iter().map(String::from).collect(),
            rows,
        ));
        if with_hidden {
            blocks.push(Block::Text(
                "Hidden from depth: frames where something nearer covers the keypoint's true \
                 pixel in the depth image (it lies more than 1.5 cm behind where the depth \
                 image expects it), so no depth reading can place it; the 3D error is also \
                 given over the other frames."
                    .to_string(),
            ));
        }
        if let Some(g) = &tracking.grasp_motion_cm {
            let rows = vector_rows(
                &[
                    ("true TCP", &g.true_tcp),
                    ("tracked grasp (naive frame)", &g.tracked),
                    ("largest error of one demonstration", &g.max_abs_error),
                ],
                3,
            );
            let roll = |f: fn(&crate::tracking::TotalRoll) -> f64| {
                tracking.total_roll_deg.as_ref().map_or(f64::NAN, f)
            };
            blocks.push(Block::Text(format!(
                "The actions' point: the grasp (wrist plus the wrist→grasp offset, {:.1} cm, \
                 turned by the hand's roll about the task's axis), total motion per \
                 demonstration, mean, cm. Total roll: true {:.1}°, tracked {:.1}°.",
                g.wrist_to_grasp_cm_mean,
                roll(|r| r.truth),
                roll(|r| r.tracked),
            )));
            blocks.push(Block::Table(
                ["", "x", "y", "z"].map(String::from).to_vec(),
                rows,
            ));
        }
        if let Some(step) = &tracking.action_step {
            blocks.push(Block::Text(format!(
                "What BC learns from, per step ({} steps): the tracked action's error against \
                 the true TCP step, RMS, with the track smoothed by `{}` \
                 ([keypoints.actions.smoother], docs/architecture.md).",
                step.steps,
                step.smoother.method.name(),
            )));
            blocks.push(Block::Table(
                ["", "x mm", "y mm", "z mm", "roll °"]
                    .map(String::from)
                    .to_vec(),
                vector_rows(
                    &[
                        ("true TCP step, RMS", &step.rms_true_mm_deg),
                        ("tracked − true, RMS", &step.rms_error_mm_deg),
                    ],
                    4,
                ),
            ));
        }
        let table1_path = kp.join("eval-table1.json");
        let table1: Option<TrackingReport> = table1_path
            .is_file()
            .then(|| crate::io::read_json(&table1_path))
            .transpose()?;
        if let Some(table1) = &table1 {
            let m = &table1.total_motion_cm;
            let mut rows = vector_rows(
                &[
                    ("true", &m.truth),
                    ("recovered, naive frame", &m.naive),
                    ("recovered, calibrated frame", &m.calibrated),
                    ("recovered, levelled frame", &m.levelled),
                ],
                3,
            );
            let mut row = vec!["paper (Table 1, 20 demos)".to_string()];
            row.extend(PAPER_TABLE1.iter().map(|v| format!("{v:.3}")));
            rows.push(row);
            blocks.push(Block::Heading(3, "Table 1: hand motion recovered".into()));
            blocks.push(Block::Text(format!(
                "The human moves the held object by (20, 20, 0) cm, camera set up by eye; {} \
                 demonstrations; mean total motion of the hand (the grasp the actions track) from the \
                 tracked keypoints, cm:",
                table1.episodes
            )));
            blocks.push(Block::Table(
                ["", "x", "y", "z"].map(String::from).to_vec(),
                rows,
            ));
        }
        blocks.push(Block::Figure(
            self.rel(&kp.join("curves.png")),
            "keypoint model training curves".into(),
        ));
        if let Some(first) = watchlearn_data::list_episodes(&dir.join("demos"))?.first() {
            let path = first.join(format!("trajectory_{}.png", t.action_camera));
            if path.is_file() {
                blocks.push(Block::Figure(
                    self.rel(&path),
                    "tracked wrist motion against the truth, first demonstration".into(),
                ));
            }
        }

        // Translation.
        let selection = if cyclegan {
            Some(self.cyclegan_blocks(&tr, &mut blocks)?)
        } else {
            self.overlay_blocks(dir, &mut blocks)?;
            None
        };
        let paired_path = dir.join(super::pipeline::PAIRED_SCORES);
        let paired_scores: Option<Vec<crate::overlay::PairedScores>> = if paired_path.is_file() {
            Some(crate::io::read_json(&paired_path)?)
        } else {
            None
        };
        if let Some(scores) = &paired_scores {
            blocks.push(Block::Text(format!(
                "The demonstrations' translated frames against the robot's own frames of the \
                 same states ({translated}; recorded with `[run] robot_truth`):"
            )));
            blocks.push(Block::Table(
                ["camera", "frames", "SSIM", "PSNR"]
                    .map(String::from)
                    .to_vec(),
                scores
                    .iter()
                    .map(|s| {
                        vec![
                            s.camera.clone(),
                            s.frames.to_string(),
                            format!("{:.3}", s.ssim),
                            format!("{:.2} dB", s.psnr_db),
                        ]
                    })
                    .collect(),
            ));
        }
        if let Some(path) =
            translated_samples(&dir.join("demos"), &dir.join("translated-samples.png"))?
        {
            blocks.push(Block::Figure(
                self.rel(&path),
                "first demonstration: recorded, translated, and the robot's own frame".into(),
            ));
        }

        // Policies: Tables 3/4.
        let cells: Vec<CellResult> = crate::io::read_json(&dir.join("eval/table.json"))?;
        let offsets: Vec<f64> = {
            let mut o: Vec<f64> = Vec::new();
            for c in &cells {
                if !o.contains(&c.offset_cm) {
                    o.push(c.offset_cm);
                }
            }
            o
        };
        let several = t.bc_seeds.len() > 1;
        let mut labels = vec!["blind replay of the mean demo (floor)".to_string()];
        labels.extend(t.bc_seeds.iter().map(|s| {
            if several {
                format!("BC seed {s}")
            } else {
                "BC".to_string()
            }
        }));
        let ensemble_label = format!("BC ensemble of {} seeds (mean action)", t.bc_seeds.len());
        if several {
            labels.push(ensemble_label.clone());
        }
        if t.sqil {
            labels.push("SQIL".into());
        } else if t.sqil_steps > 0 {
            blocks.push(Block::Text(format!(
                "SQIL kept no agent in {} steps (no full success window yet): not evaluated.",
                t.sqil_steps
            )));
        }
        let table_number = if task == TaskKind::Place { 3 } else { 4 };
        blocks.push(Block::Heading(
            3,
            format!("Table {table_number}: success rate per start offset"),
        ));
        let trials = cells.first().map_or(0, |c| c.trials);
        let seeds = &t.seeds;
        blocks.push(Block::Text(format!(
            "{trials} trials per cell, trial i from seed {} + i (the protocol's test block, \
             docs/evaluation.md), the same for every policy; success % [95 % Wilson \
             interval], or (n = 1) where every trial was the same episode. Data seeds from: \
             demonstrations {}, keypoint images {}, keypoint episodes {}, Table 1 {}, \
             translation A {}, B {}, validation {}.",
            seeds.test,
            seeds.demos,
            seeds.keypoint_images,
            seeds.keypoint_episodes,
            seeds.table1,
            seeds.translate_a,
            seeds.translate_b,
            seeds.translate_validation,
        )));
        let mut header = vec!["policy".to_string()];
        header.extend(offsets.iter().map(|o| format!("±{o} cm")));
        let mut rows = Vec::new();
        let mut evaluation = BTreeMap::new();
        for (p, label) in labels.iter().enumerate() {
            let row_cells = &cells
                [(p * offsets.len()).min(cells.len())..((p + 1) * offsets.len()).min(cells.len())];
            let mut row = vec![label.to_string()];
            row.extend(row_cells.iter().map(cell_text));
            rows.push(row);
            evaluation.insert(label.to_string(), row_cells.to_vec());
        }
        if several {
            // Each seed's cells and, pooled, their mean: every seed ran the same trials.
            let per_seed = &cells[offsets.len()..offsets.len() * (1 + t.bc_seeds.len())];
            let mean: Vec<CellResult> = (0..offsets.len())
                .map(|o| {
                    let of_offset: Vec<&CellResult> =
                        per_seed.iter().skip(o).step_by(offsets.len()).collect();
                    let (successes, trials) = of_offset
                        .iter()
                        .fold((0, 0), |(s, n), c| (s + c.successes, n + c.trials));
                    let (lo, hi) = watchlearn_eval::wilson_interval(successes, trials, 1.96);
                    CellResult {
                        controller: "BC mean".into(),
                        offset_cm: offsets[o],
                        trials,
                        successes,
                        success_rate: successes as f64 / trials.max(1) as f64,
                        wilson_95: [lo, hi],
                        mean_steps_to_success: None,
                        distinct_episodes: of_offset.iter().map(|c| c.distinct_episodes).sum(),
                    }
                })
                .collect();
            let label = format!("BC, mean of {} seeds (pooled trials)", t.bc_seeds.len());
            let mut row = vec![label.clone()];
            row.extend(mean.iter().map(|c| {
                if of_one_episode_each(c, t.bc_seeds.len()) {
                    format!("{:.0} % (n = {})", 100.0 * c.success_rate, t.bc_seeds.len())
                } else {
                    cell_text(c)
                }
            }));
            rows.insert(1 + t.bc_seeds.len(), row);
            evaluation.insert(label, mean);
            blocks.push(Block::Text(format!(
                "BC from {} initialisations (seeds {:?}), and their ensemble (each step's \
                 action the mean of the seeds' actions); the policy handed on is {}, the one \
                 with the most successes on {} validation trials per offset \
                 (bc-select/validation.md), never chosen on these test trials.",
                t.bc_seeds.len(),
                t.bc_seeds,
                handed_on_label(t, &ensemble_label),
                t.validation_trials
            )));
        }
        if offsets == [0.0, 3.0, 5.0] {
            for (name, v) in paper_rows(task) {
                if name == "SQIL" && !t.sqil {
                    continue;
                }
                let mut row = vec![format!("paper, {name}")];
                row.extend(v.iter().map(|x| format!("{x:.0} %")));
                rows.push(row);
            }
        }
        printed += &format!("{} (Table {table_number} layout):\n", task.name());
        printed += &format!("| {} |\n", header.join(" | "));
        for r in &rows {
            printed += &format!("| {} |\n", r.join(" | "));
        }
        blocks.push(Block::Table(header.clone(), rows));
        for path in [kept_bc.join("losses.png"), dir.join("sqil/curve.png")] {
            if path.is_file() {
                let caption = if path.ends_with("curve.png") {
                    "SQIL: success of the last training episodes against interactions"
                } else {
                    "BC training loss"
                };
                blocks.push(Block::Figure(self.rel(&path), caption.into()));
            }
        }
        let gifs = dir.join("eval/table-gifs");
        if gifs.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(&gifs)
                .with_context(|| format!("cannot list {}", gifs.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "gif"))
                .collect();
            files.sort();
            for f in files {
                let name = f
                    .file_name()
                    .map_or(String::new(), |n| n.to_string_lossy().into_owned());
                blocks.push(Block::Figure(self.rel(&f), format!("rollout {name}")));
            }
        }
        let mut table5 = None;
        if t.raq {
            let cells: Vec<CellResult> = crate::io::read_json(&dir.join("compare/table5.json"))?;
            let (sqil_paper, raq_paper) = paper_table5(task);
            blocks.push(Block::Heading(
                3,
                "Table 5: SQIL and RAQ at the same budget".into(),
            ));
            let mut rows = Vec::new();
            for (p, (label, paper)) in [("SQIL", sqil_paper), ("RAQ", raq_paper)]
                .into_iter()
                .enumerate()
            {
                let c = &cells[(p * offsets.len()).min(cells.len())
                    ..((p + 1) * offsets.len()).min(cells.len())];
                let mut row = vec![label.to_string()];
                row.extend(c.iter().map(cell_text));
                row.push(format!("{paper:.0} %"));
                rows.push(row);
            }
            let mut header = header.clone();
            header.push("paper".into());
            blocks.push(Block::Table(header, rows));
            table5 = Some(cells);
        }
        let summary = TaskSummary {
            bc_images: bc_images.name().into(),
            keypoints: tracking,
            table1,
            translation: selection,
            translator: Some(if cyclegan { "cyclegan" } else { "overlay" }.into()),
            paired_scores,
            seeds: Some(*seeds),
            evaluation,
            bc_seeds: t.bc_seeds.clone(),
            bc_kept_seed: Some(t.bc_choice.best_seed),
            bc_handed_on: Some(handed_on_label(t, &ensemble_label)),
            table5,
        };
        Ok((blocks, summary, printed))
    }

    /// The CycleGAN run's checkpoint scores and figures; returns its selection.
    fn cyclegan_blocks(&self, tr: &Path, blocks: &mut Vec<Block>) -> anyhow::Result<Selection> {
        let selection: Selection = crate::io::read_json(&tr.join("selection.json"))?;
        blocks.push(Block::Heading(3, "Image translation (CycleGAN)".into()));
        blocks.push(Block::Text(format!(
            "Selected epoch {}: {}. Scores on paired validation images (the same states \
             rendered with the robot):",
            selection.selected_epoch, selection.reason
        )));
        let mut rows = Vec::new();
        for s in &selection.scores {
            // A NaN score is `null` in the file: shown as missing, as before it was typed.
            let f = |v: Option<f64>, unit: &str| {
                v.filter(|v| !v.is_nan())
                    .map_or("–".into(), |v| format!("{v:.3}{unit}"))
            };
            rows.push(vec![
                s.epoch.to_string(),
                f(Some(s.variation_ratio), ""),
                f(s.psnr_db, " dB"),
                f(s.ssim, ""),
            ]);
        }
        blocks.push(Block::Table(
            [
                "epoch",
                "variation ratio",
                "PSNR to the true robot image",
                "SSIM",
            ]
            .map(String::from)
            .to_vec(),
            rows,
        ));
        for (file, caption) in [
            (
                "grid-selected.png",
                "input hand image, translated to the robot, reconstructed (selected epoch)",
            ),
            ("losses.png", "CycleGAN losses per epoch"),
        ] {
            if tr.join(file).is_file() {
                blocks.push(Block::Figure(self.rel(&tr.join(file)), caption.into()));
            }
        }

        Ok(selection)
    }

    /// The overlay's segmenter and what posing the robot took.
    fn overlay_blocks(&self, dir: &Path, blocks: &mut Vec<Block>) -> anyhow::Result<()> {
        blocks.push(Block::Heading(
            3,
            "Image translation (robot overlay)".into(),
        ));
        let first = watchlearn_data::list_episodes(&dir.join("demos"))?;
        let Some(first) = first.first() else {
            return Ok(());
        };
        let episode = watchlearn_data::Episode::open(first)?;
        let mut rows = Vec::new();
        for view in episode.meta.views() {
            let path = first
                .join(&view.name)
                .join("translated")
                .join("translated.json");
            let info: crate::overlay::OverlayInfo = crate::io::read_json(&path)?;
            rows.push(vec![
                view.name.clone(),
                info.track_camera.clone(),
                format!("{:.1} mm", info.largest_ik_error_m * 1000.0),
                format!("{:.3} rad", info.largest_joint_step_rad),
                format!("{:.2} ms", info.overlay_ms_per_frame),
            ]);
        }
        blocks.push(Block::Text(
            "The person segmented and replaced by the clean plate, the Panda posed by IK at the \
             tracked grasp and drawn over it by depth (first demonstration):"
                .into(),
        ));
        blocks.push(Block::Table(
            [
                "camera",
                "posed from",
                "largest IK error",
                "largest joint step",
                "time per frame",
            ]
            .map(String::from)
            .to_vec(),
            rows,
        ));
        let seg_metrics = dir.join("segment").join("metrics.csv");
        if let Some(last) = std::fs::read_to_string(&seg_metrics)
            .ok()
            .and_then(|t| t.lines().last().map(str::to_string))
        {
            let cols: Vec<&str> = last.split(',').collect();
            if let (Some(epoch), Some(iou)) = (cols.first(), cols.get(4)) {
                blocks.push(Block::Text(format!(
                    "Person segmenter: test IoU {iou} after {epoch} epochs (held-out scenes of \
                     its training images)."
                )));
            }
        }
        Ok(())
    }
}

/// A strip of the first demonstration's frames (recorded | translated | robot truth) of
/// the action camera, written next to the demonstrations; none without translated frames.
pub(crate) fn translated_samples(demos: &Path, path: &Path) -> anyhow::Result<Option<PathBuf>> {
    let list = watchlearn_data::list_episodes(demos)?;
    let Some(first) = list.first() else {
        return Ok(None);
    };
    let episode = watchlearn_data::Episode::open(first)?;
    let Some(view) = episode.meta.views().next() else {
        return Ok(None);
    };
    let camera = view.name.clone();
    if !first.join(&camera).join("translated").is_dir() {
        return Ok(None);
    }
    let truth = episode.has_robot_truth(&camera);
    let n = episode.len();
    let picks: Vec<usize> = (0..4).map(|i| i * (n - 1) / 3).collect();
    let (w, h) = (view.intrinsics.width, view.intrinsics.height);
    let rows = if truth { 3 } else { 2 };
    let mut strip = image::RgbImage::new(w * picks.len() as u32, h * rows);
    for (c, &t) in picks.iter().enumerate() {
        let mut tiles = vec![
            episode.rgb(&camera, t)?,
            crate::images::load_image_rgb(&episode.frame_path(&camera, "translated", t))?,
        ];
        if truth {
            tiles.push(episode.robot_truth(&camera, t)?);
        }
        for (r, tile) in tiles.into_iter().enumerate() {
            let tile = if tile.dimensions() == (w, h) {
                tile
            } else {
                image::imageops::resize(&tile, w, h, image::imageops::FilterType::Triangle)
            };
            image::imageops::replace(
                &mut strip,
                &tile,
                (c as u32 * w).into(),
                (r as u32 * h).into(),
            );
        }
    }
    strip
        .save(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(Some(path.to_path_buf()))
}

pub fn markdown(blocks: &[Block]) -> String {
    let mut s = String::new();
    for b in blocks {
        match b {
            Block::Heading(level, text) => {
                let _ = writeln!(s, "{} {text}\n", "#".repeat(*level));
            }
            Block::Text(text) => {
                let _ = writeln!(s, "{text}\n");
            }
            Block::Table(header, rows) => {
                let _ = writeln!(s, "| {} |", header.join(" | "));
                let _ = writeln!(s, "|{}", "---|".repeat(header.len()));
                for r in rows {
                    let _ = writeln!(s, "| {} |", r.join(" | "));
                }
                s.push('\n');
            }
            Block::Figure(path, caption) => {
                let _ = writeln!(s, "![{caption}]({path})\n");
            }
            Block::Code(text) => {
                let _ = writeln!(s, "```toml\n{}\n```\n", text.trim_end());
            }
        }
    }
    s
}

/// Self-contained HTML: figures (paths relative to `out`) embedded as data URIs.
pub fn html(out: &Path, title: &str, blocks: &[Block]) -> anyhow::Result<String> {
    let mut s = format!(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{}</title>{STYLE}",
        escape(title)
    );
    const STYLE: &str = "\
         <style>body{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em}\
         table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;\
         padding:.25em .6em;text-align:right}td:first-child,th:first-child{text-align:left}\
         figure{display:inline-block;margin:.5em}figcaption{font-size:.85em;color:#444}\
         pre{background:#f4f4f4;padding:1em;overflow:auto}</style></head><body>\n";
    for b in blocks {
        match b {
            Block::Heading(level, text) => {
                let _ = writeln!(s, "<h{level}>{}</h{level}>", escape(text));
            }
            Block::Text(text) => {
                let _ = writeln!(s, "<p>{}</p>", escape(text));
            }
            Block::Table(header, rows) => {
                s += "<table><tr>";
                for h in header {
                    let _ = write!(s, "<th>{}</th>", escape(h));
                }
                s += "</tr>\n";
                for r in rows {
                    s += "<tr>";
                    for c in r {
                        let _ = write!(s, "<td>{}</td>", escape(c));
                    }
                    s += "</tr>\n";
                }
                s += "</table>\n";
            }
            Block::Figure(path, caption) => {
                let file = out.join(path);
                let bytes = std::fs::read(&file)
                    .with_context(|| format!("cannot read {}", file.display()))?;
                let mime = if path.ends_with(".gif") {
                    "image/gif"
                } else {
                    "image/png"
                };
                let _ = writeln!(
                    s,
                    "<figure><img src=\"data:{mime};base64,{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>",
                    base64::engine::general_purpose::STANDARD.encode(&bytes),
                    escape(caption),
                    escape(caption)
                );
            }
            Block::Code(text) => {
                let _ = writeln!(s, "<pre>{}</pre>", escape(text));
            }
        }
    }
    s += "</body></html>\n";
    Ok(s)
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}
