//! `watchlearn report RUN RUN…`: finished `watchlearn run` folders side by side in one report
//! (`report.md`, `report.html`): each run's translations beside the recorded and the robot's
//! own frames, paired scores, and every policy's success per start offset. Made for runs that
//! differ in one setting — `[run] translator = "cyclegan"` against `"overlay"` — on the same
//! demonstrations, which it checks before it writes anything. It reads run folders and
//! writes only into its own output folder: nothing here trains, translates or evaluates.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use watchlearn_data::Episode;

use crate::report::{Block, cell_text, html, markdown, translated_samples};
use crate::summary::Summary;

/// One run as the report names it.
struct Run {
    dir: PathBuf,
    label: String,
    summary: Summary,
}

fn translator_of(summary: &Summary, task: &str) -> String {
    summary.tasks[task]
        .translator
        .clone()
        .unwrap_or_else(|| "cyclegan".into())
}

/// The demonstration episodes of a run's task.
fn demos_of(run: &Run, task: &str) -> anyhow::Result<Vec<PathBuf>> {
    let dir = run.dir.join(task).join("demos");
    let list = watchlearn_data::list_episodes(&dir)?;
    if list.is_empty() {
        bail!("{}: no demonstrations", dir.display());
    }
    Ok(list)
}

/// Fails unless the two lists are the same demonstrations: as many, each with the same
/// recorded motion and the same first frame of every camera.
fn check_same_demos(a: (&Run, &[PathBuf]), b: (&Run, &[PathBuf])) -> anyhow::Result<()> {
    let differ = |what: String| -> anyhow::Result<()> {
        bail!(
            "{} and {} did not learn from the same demonstrations: {what}",
            a.0.dir.display(),
            b.0.dir.display()
        )
    };
    if a.1.len() != b.1.len() {
        return differ(format!("{} against {} episodes", a.1.len(), b.1.len()));
    }
    for (pa, pb) in a.1.iter().zip(b.1) {
        let (ea, eb) = (Episode::open(pa)?, Episode::open(pb)?);
        if ea.recorded_actions() != eb.recorded_actions() {
            return differ(format!(
                "{} and {} move differently",
                pa.display(),
                pb.display()
            ));
        }
        for view in ea.meta.views() {
            if ea.rgb(&view.name, 0)? != eb.rgb(&view.name, 0)? {
                return differ(format!(
                    "frame 0 of camera {} differs between {} and {}",
                    view.name,
                    pa.display(),
                    pb.display()
                ));
            }
        }
    }
    Ok(())
}

/// Whether every camera of every episode has the robot's own frames.
fn has_truth(list: &[PathBuf]) -> anyhow::Result<bool> {
    for path in list {
        let episode = Episode::open(path)?;
        if !episode
            .meta
            .views()
            .all(|v| episode.has_robot_truth(&v.name))
        {
            return Ok(false);
        }
    }
    Ok(true)
}

/// `watchlearn report RUN RUN… --out DIR`.
pub fn compare_runs_command(runs: &[PathBuf], out: &Path) -> anyhow::Result<String> {
    if runs.len() < 2 {
        bail!("a side-by-side report needs two or more run folders");
    }
    let mut loaded = Vec::new();
    for dir in runs {
        let summary = Summary::read(&dir.join("summary.json"))?;
        let name = dir
            .file_name()
            .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into());
        loaded.push(Run {
            dir: dir.clone(),
            label: name,
            summary,
        });
    }
    let tasks: Vec<String> = loaded[0]
        .summary
        .tasks
        .keys()
        .filter(|t| loaded.iter().all(|r| r.summary.tasks.contains_key(*t)))
        .cloned()
        .collect();
    if tasks.is_empty() {
        bail!(
            "the runs share no task ({})",
            loaded
                .iter()
                .map(|r| format!(
                    "{}: {}",
                    r.dir.display(),
                    r.summary
                        .tasks
                        .keys()
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    for run in &mut loaded {
        run.label = format!("{} ({})", translator_of(&run.summary, &tasks[0]), run.label);
    }
    // Everything is checked and computed before the first file is written.
    struct TaskPart {
        task: String,
        demos: usize,
        first_seed: Option<u64>,
        test_seed: Option<u64>,
        truth_from: Option<usize>,
        scores: Vec<Option<Vec<crate::overlay::PairedScores>>>,
    }
    let mut parts = Vec::new();
    for task in &tasks {
        let lists: Vec<Vec<PathBuf>> = loaded
            .iter()
            .map(|r| demos_of(r, task))
            .collect::<anyhow::Result<_>>()?;
        for (run, list) in loaded.iter().zip(&lists).skip(1) {
            check_same_demos((&loaded[0], &lists[0]), (run, list))?;
        }
        let seeds: Vec<_> = loaded.iter().map(|r| r.summary.tasks[task].seeds).collect();
        let test: Vec<Option<u64>> = seeds.iter().map(|s| s.as_ref().map(|s| s.test)).collect();
        if test.iter().any(|t| *t != test[0]) {
            bail!(
                "{task}: the runs were evaluated on different test trials (first seeds {})",
                test.iter()
                    .map(|t| t.map_or("unknown".into(), |t| t.to_string()))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let mut truth_from = None;
        for (i, list) in lists.iter().enumerate() {
            if has_truth(list)? {
                truth_from = Some(i);
                break;
            }
        }
        let scores = lists
            .iter()
            .map(|list| match truth_from {
                Some(t)
                    if list[0]
                        .join(first_view(&list[0])?)
                        .join("translated")
                        .is_dir() =>
                {
                    crate::overlay::score_pairs(list, &lists[t]).map(Some)
                }
                _ => Ok(None),
            })
            .collect::<anyhow::Result<_>>()?;
        parts.push(TaskPart {
            task: task.clone(),
            demos: lists[0].len(),
            first_seed: seeds[0].as_ref().map(|s| s.demos),
            test_seed: test[0],
            truth_from,
            scores,
        });
    }

    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut blocks = vec![
        Block::Heading(1, "watchlearn runs side by side".into()),
        Block::Table(
            ["run", "folder", "profile", "seed", "machine"]
                .map(String::from)
                .to_vec(),
            loaded
                .iter()
                .map(|r| {
                    vec![
                        r.label.clone(),
                        r.dir.display().to_string(),
                        r.summary.profile.clone(),
                        r.summary.seed.to_string(),
                        r.summary.machine.describe(),
                    ]
                })
                .collect(),
        ),
    ];
    for part in &parts {
        let task = &part.task;
        blocks.push(Block::Heading(2, task.clone()));
        blocks.push(Block::Text(format!(
            "The same {} demonstrations in every run (first seed {}; checked: the same recorded \
             motion and first frames), evaluated on the same test trials (first seed {}).",
            part.demos,
            part.first_seed.map_or("unknown".into(), |s| s.to_string()),
            part.test_seed.map_or("unknown".into(), |s| s.to_string()),
        )));
        let cameras: Vec<String> = part
            .scores
            .iter()
            .flatten()
            .next()
            .map(|s| s.iter().map(|c| c.camera.clone()).collect())
            .unwrap_or_default();
        let mut header = vec!["run".to_string(), "translator".into(), "BC images".into()];
        header.extend(cameras.iter().map(|c| format!("SSIM / PSNR {c}")));
        let rows = loaded
            .iter()
            .zip(&part.scores)
            .map(|(run, scores)| {
                let t = &run.summary.tasks[task];
                let mut row = vec![run.label.clone(), translator_of(&run.summary, task)];
                row.push(t.bc_images.clone());
                for camera in &cameras {
                    row.push(
                        scores
                            .as_ref()
                            .and_then(|s| s.iter().find(|c| &c.camera == camera))
                            .map_or("–".into(), |c| {
                                format!("{:.3} / {:.2} dB", c.ssim, c.psnr_db)
                            }),
                    );
                }
                row
            })
            .collect();
        blocks.push(Block::Heading(3, "Translations".into()));
        blocks.push(Block::Table(header, rows));
        blocks.push(Block::Text(match part.truth_from {
            Some(i) => format!(
                "Scored against the robot's own frames of the same states ({}'s \
                 `robot_truth/`).",
                loaded[i].dir.display()
            ),
            None => "No run recorded the robot's own frames (`[run] robot_truth`): no paired \
                     scores."
                .into(),
        }));
        for (i, run) in loaded.iter().enumerate() {
            let file = out.join(format!("{task}-{i}-translated-samples.png"));
            if translated_samples(&run.dir.join(task).join("demos"), &file)?.is_some() {
                blocks.push(Block::Figure(
                    file.file_name()
                        .expect("a file name")
                        .to_string_lossy()
                        .into(),
                    format!(
                        "{}: first demonstration, recorded / translated / robot's own frame",
                        run.label
                    ),
                ));
            }
        }
        blocks.push(Block::Heading(
            3,
            "Success per start offset (the protocol's test trials; Wilson 95 % intervals)".into(),
        ));
        let mut labels: Vec<&String> = Vec::new();
        for run in &loaded {
            for label in run.summary.tasks[task].evaluation.keys() {
                if !labels.contains(&label) {
                    labels.push(label);
                }
            }
        }
        let offsets: Vec<f64> = loaded[0].summary.tasks[task]
            .evaluation
            .values()
            .next()
            .map(|cells| cells.iter().map(|c| c.offset_cm).collect())
            .unwrap_or_default();
        let mut header = vec!["policy".to_string(), "run".into()];
        header.extend(offsets.iter().map(|o| format!("±{o:.0} cm")));
        let mut rows = Vec::new();
        for label in labels {
            for run in &loaded {
                let t = &run.summary.tasks[task];
                let Some(cells) = t.evaluation.get(label) else {
                    continue;
                };
                let by_offset: BTreeMap<String, &watchlearn_eval::CellResult> = cells
                    .iter()
                    .map(|c| (format!("{:.3}", c.offset_cm), c))
                    .collect();
                let mut row = vec![
                    if t.bc_handed_on.as_deref() == Some(label.as_str()) {
                        format!("{label} (handed on)")
                    } else {
                        label.clone()
                    },
                    run.label.clone(),
                ];
                row.extend(offsets.iter().map(|o| {
                    by_offset
                        .get(&format!("{o:.3}"))
                        .map_or("–".into(), |c| cell_text(c))
                }));
                rows.push(row);
            }
        }
        blocks.push(Block::Table(header, rows));
    }
    let md = markdown(&blocks);
    let page = html(out, "watchlearn runs side by side", &blocks)?;
    for (name, text) in [("report.md", &md), ("report.html", &page)] {
        let path = out.join(name);
        crate::io::write_atomically(&path, |p| Ok(std::fs::write(p, text)?))?;
    }
    Ok(format!(
        "{} runs side by side ({}); report: {} ({})",
        loaded.len(),
        tasks.join(", "),
        out.join("report.md").display(),
        out.join("report.html").display()
    ))
}

/// The first camera of an episode.
fn first_view(episode: &Path) -> anyhow::Result<String> {
    let episode = Episode::open(episode)?;
    episode
        .meta
        .views()
        .next()
        .map(|v| v.name.clone())
        .with_context(|| format!("{}: no camera", episode.dir.display()))
}
