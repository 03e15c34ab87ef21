//! `watchlearn sqil train`, `watchlearn raq train` and `watchlearn compare`: SAC-AE learners
//! that interact with the simulator — SQIL from demonstration episodes, RAQ from a success
//! classifier with active queries — and the paper's Table 5 comparing them.
//!
//! A run folder holds `online.json` (what was run, where it stands), `episodes.csv` (one row
//! per episode), `curve.png` (success of the last episodes against environment steps, like
//! the paper's Figs. 10–13), `best/` (the agent with the best success window so far, which
//! evaluation uses, as the paper kept the best parameters — or, with `[online] eval_every`,
//! the one that did best in evaluation episodes, logged in `evaluations.csv`) and `state/`
//! (everything to resume, replaced atomically at episode ends every `checkpoint_every` steps).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use tch::Tensor;
use watchlearn_data::Episode;
use watchlearn_eval::{SacController, SimEnvironment, observation_frame};
use watchlearn_nn::Runtime;
use watchlearn_policy::online::{EpisodeEnd, OnlineProgress, RewardScheme};
use watchlearn_policy::raq::Query;
use watchlearn_policy::{
    FrameStack, ObservationSpec, OnlineConfig, Raq, RaqConfig, ReplayBuffer, Sac, SacConfig,
    SqilReplay, train_online,
};
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::{Env, EnvConfig};
use watchlearn_sim::task::TaskKind;

use super::policy::{ActionStream, ImageStream, episode_actions, episode_dirs, frame_path};
use crate::images::load_image_rgb;
use crate::io::write_atomically;
use crate::progress::Progress;
use crate::run_folder::{
    KeepRow, ONLINE_RUN, RecordPaths, RunFolder, first_rows, path_for_record, path_from_record,
};

const EPISODES_CSV: &str = "episodes.csv";
const QUERIES_CSV: &str = "queries.csv";
const EVALUATIONS_CSV: &str = "evaluations.csv";
/// Seeds of evaluation episodes during training: they choose the agent kept, so they are the
/// protocol's validation trials (`docs/evaluation.md`), the same episodes every time so that
/// evaluations compare agents, not starts.
const EVALUATION_SEED: u64 = watchlearn_eval::SeedBlock::Validation.start();
const BEST: &str = "best";
const STATE: &str = "state";
/// The last file `Sac::save` writes: a saved agent folder has it.
const AGENT_SAVED: &str = "updates.safetensors";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Sqil,
    Raq,
}

impl Method {
    fn label(self) -> &'static str {
        match self {
            Self::Sqil => "SQIL",
            Self::Raq => "RAQ",
        }
    }
}

/// The best success window seen, and when.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct Best {
    recent_success_rate: f64,
    steps: u64,
    episode: usize,
    /// Success of the evaluation episodes that chose it (`[online] eval_every`); none when
    /// the training window did.
    #[serde(default)]
    evaluation_success_rate: Option<f64>,
}

/// What an online run records about itself.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct OnlineRun {
    method: Method,
    task: TaskKind,
    cameras: Vec<String>,
    image_size: u32,
    seed: u64,
    /// How `demos` read (older records: as given).
    #[serde(default)]
    paths: RecordPaths,
    /// SQIL: the demonstrations and which frames and actions of them.
    demos: Vec<PathBuf>,
    images: ImageStream,
    actions: ActionStream,
    action_camera: String,
    /// SQIL: demonstration frames resized to this side on loading (None: learn at theirs).
    #[serde(default)]
    demo_resize: Option<u32>,
    /// RAQ: labelled frames the classifier was pre-trained on.
    positives: usize,
    sac: SacConfig,
    online: OnlineConfig,
    raq: RaqConfig,
    progress: OnlineProgress,
    best: Option<Best>,
    /// Training wall time so far, seconds (all sessions of a resumed run).
    wall_s: f64,
}

/// Options of `sqil train` / `raq train` that are not in the config file.
#[derive(Debug, Clone)]
pub struct OnlineRequest {
    pub method: Method,
    pub task: Option<TaskKind>,
    pub demos: Vec<PathBuf>,
    pub images: ImageStream,
    pub actions: ActionStream,
    pub action_camera: String,
    pub size: Option<u32>,
    pub positives: Option<usize>,
    pub out: PathBuf,
    pub resume: bool,
    pub checkpoint_every: u64,
    /// Threads of evaluation episodes' environments.
    pub threads: usize,
}

/// One demonstration as stacked observations (uint8, 3·V×S×S) and actions in (−1, 1).
struct DemoSequence {
    observations: Vec<Tensor>,
    actions: Vec<Vec<f64>>,
}

/// Demonstrations for SQIL: each frame's views concatenated, actions divided by the task's
/// bounds (the agent's tanh range is the controller's full range). With two image streams
/// (`translated+rgb`) every demonstration is one sequence per stream, with the same actions.
fn load_demo_sequences(
    run: &OnlineRun,
    demos: &[PathBuf],
    bounds: &[f64],
) -> anyhow::Result<(Vec<DemoSequence>, TaskKind, Vec<String>, u32)> {
    let mut out = Vec::new();
    let mut shape: Option<(TaskKind, Vec<String>, u32)> = None;
    for path in episode_dirs(demos)? {
        let episode = Episode::open(&path)?;
        let task: TaskKind = episode
            .meta
            .task
            .parse()
            .map_err(|e: String| anyhow::anyhow!("{}: {e}", path.display()))?;
        let cameras: Vec<String> = episode.meta.views().map(|c| c.name.clone()).collect();
        let actions = episode_actions(&episode, run.actions, &run.action_camera)?;
        let steps = actions.len().min(episode.len().saturating_sub(1));
        if steps == 0 {
            bail!("{}: no actions", path.display());
        }
        if actions.iter().any(|a| a.len() != bounds.len()) {
            bail!(
                "{}: actions must have {} components",
                path.display(),
                bounds.len()
            );
        }
        let scaled: Vec<Vec<f64>> = actions[..steps]
            .iter()
            .map(|a| {
                a.iter()
                    .zip(bounds)
                    .map(|(x, b)| (x / b).clamp(-1.0, 1.0))
                    .collect()
            })
            .collect();
        for &stream in run.images.streams() {
            let mut frames = Vec::with_capacity(steps + 1);
            let mut size = 0;
            for t in 0..=steps {
                let views = cameras
                    .iter()
                    .map(|camera| {
                        let mut image = load_image_rgb(&frame_path(&path, camera, stream, t)?)?;
                        if let Some(side) = run.demo_resize
                            && (image.width(), image.height()) != (side, side)
                        {
                            // Triangle (bilinear) filtering, as the renderer's images are not
                            // antialiased either way; a smaller SQIL input keeps online RL cheap.
                            image = image::imageops::resize(
                                &image,
                                side,
                                side,
                                image::imageops::FilterType::Triangle,
                            );
                        }
                        size = image.width();
                        Ok(Tensor::from_slice(image.as_raw())
                            .view([i64::from(image.height()), i64::from(image.width()), 3])
                            .permute([2, 0, 1]))
                    })
                    .collect::<anyhow::Result<Vec<_>>>()?;
                frames.push(Tensor::cat(&views, 0));
            }
            let this = (task, cameras.clone(), size);
            match &shape {
                None => shape = Some(this),
                Some(s) if *s != this => bail!(
                    "{}: a {} episode with cameras {:?} at {}² among {} ones with {:?} at {}²",
                    path.display(),
                    this.0.name(),
                    this.1,
                    this.2,
                    s.0.name(),
                    s.1,
                    s.2
                ),
                Some(_) => {}
            }
            out.push(DemoSequence {
                observations: FrameStack::stack_sequence(run.online.frame_stack, &frames),
                actions: scaled.clone(),
            });
        }
    }
    let (task, cameras, size) = shape.context("no demonstrations")?;
    Ok((out, task, cameras, size))
}

/// RAQ's initial labelled set: the final (successful) frame of `count` oracle rollouts from
/// starts spread over ±5 cm as positives, and one earlier frame of each as a negative. Seeds
/// from the protocol's RAQ-goal block, apart from training and evaluation seeds.
fn goal_images(
    config: &EnvConfig,
    views: &[usize],
    count: usize,
) -> anyhow::Result<(Vec<Tensor>, Vec<Tensor>)> {
    let mut spread = config.clone();
    spread.tasks = spread.tasks.with_offset_cm(5.0);
    // The oracle must finish even where training episodes are cut short.
    spread.tasks.place.time_limit_s = spread.tasks.place.time_limit_s.max(20.0);
    spread.tasks.pour.time_limit_s = spread.tasks.pour.time_limit_s.max(20.0);
    let mut env = Env::new(spread)?;
    let mut rng = StdRng::seed_from_u64(7);
    let (mut positives, mut negatives) = (Vec::new(), Vec::new());
    let first = watchlearn_eval::SeedBlock::RaqGoals.start();
    let mut seed = first;
    while positives.len() < count {
        let mut frames = vec![observation_frame(&env.reset(seed), views)];
        seed += 1;
        loop {
            let step = env.step(&env.task().oracle_action())?;
            frames.push(observation_frame(&step.obs, views));
            if step.done {
                if step.success {
                    let last = frames.pop().expect("a frame");
                    positives.push(last);
                    negatives.push(frames.swap_remove(rng.random_range(0..frames.len())));
                }
                break;
            }
        }
        if seed > first + 4 * count as u64 + 10 {
            bail!("the oracle failed too often to collect {count} goal images");
        }
    }
    Ok((positives, negatives))
}

fn env_for(base: &EnvConfig, task: TaskKind, size: u32) -> EnvConfig {
    let mut env = base.clone();
    env.task = task;
    env.embodiment = Embodiment::Robot;
    env.cameras.size = size;
    env
}

fn view_indices(env: &EnvConfig, cameras: &[String]) -> anyhow::Result<Vec<usize>> {
    let names: Vec<&str> = env.cameras.views.iter().map(|v| v.name()).collect();
    cameras
        .iter()
        .map(|c| {
            names
                .iter()
                .position(|n| n == c)
                .with_context(|| format!("camera {c} is not one of the simulator's {names:?}"))
        })
        .collect()
}

/// `sqil train` and `raq train`.
pub fn train_command(
    base: &EnvConfig,
    sac: &SacConfig,
    online: &OnlineConfig,
    raq_config: &RaqConfig,
    request: &OnlineRequest,
    runtime: &Runtime,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let out = &request.out;
    let (folder, resumed) = RunFolder::open::<OnlineRun>(out, &ONLINE_RUN, request.resume)?;
    let mut run: OnlineRun = if let Some(mut r) = resumed {
        if r.method != request.method {
            bail!(
                "{}: a {} run, not {}",
                out.display(),
                r.method.label(),
                request.method.label()
            );
        }
        r.online.steps = online.steps;
        r
    } else {
        let task = match (request.method, request.task) {
            (Method::Raq, None) => {
                bail!("RAQ needs the task (it has no demonstrations to take it from)")
            }
            (_, t) => t.unwrap_or(TaskKind::Place),
        };
        OnlineRun {
            method: request.method,
            task,
            cameras: base
                .cameras
                .views
                .iter()
                .map(|v| v.name().to_string())
                .collect(),
            image_size: request.size.unwrap_or(base.cameras.size),
            seed: runtime.seed,
            paths: RecordPaths::RunFolder,
            demos: request
                .demos
                .iter()
                .map(|p| path_for_record(out, p))
                .collect::<anyhow::Result<_>>()?,
            images: request.images,
            actions: request.actions,
            action_camera: request.action_camera.clone(),
            demo_resize: (request.method == Method::Sqil)
                .then_some(request.size)
                .flatten(),
            positives: request.positives.unwrap_or(match task {
                TaskKind::Place => 248,
                TaskKind::Pour => 120,
            }),
            sac: sac.clone(),
            online: online.clone(),
            raq: raq_config.clone(),
            progress: OnlineProgress::default(),
            best: None,
            wall_s: 0.0,
        }
    };
    // SQIL learns at its demonstrations' task, cameras and size.
    let demos = if run.method == Method::Sqil {
        let demo_dirs: Vec<PathBuf> = run
            .demos
            .iter()
            .map(|p| path_from_record(out, run.paths, p))
            .collect();
        let first = episode_dirs(&demo_dirs)?;
        let task: TaskKind = Episode::open(&first[0])?
            .meta
            .task
            .parse()
            .map_err(|e: String| anyhow::anyhow!("{}: {e}", first[0].display()))?;
        if let Some(t) = request.task
            && t != task
        {
            bail!(
                "the task asked for is {} but the demonstrations are {} episodes",
                t.name(),
                task.name()
            );
        }
        let bounds = Env::new(env_for(base, task, run.image_size))?
            .task()
            .action_bounds();
        let (sequences, task, cameras, size) = load_demo_sequences(&run, &demo_dirs, &bounds)?;
        run.task = task;
        run.cameras = cameras;
        run.image_size = size;
        Some(sequences)
    } else {
        None
    };
    let env_config = env_for(base, run.task, run.image_size);
    let views = view_indices(&env_config, &run.cameras)?;
    let mut env = SimEnvironment::new(env_config.clone(), views.clone())?;
    let frame_spec = watchlearn_policy::Environment::frame_spec(&env);
    let spec = FrameStack::spec(run.online.frame_stack, frame_spec);
    let action_dim = watchlearn_policy::Environment::action_dim(&env);
    tch::manual_seed(run.seed as i64 ^ run.progress.steps as i64);
    let mut agent = Sac::new(run.sac.clone(), spec, action_dim, runtime.device);
    let mut scheme: Box<dyn RewardScheme> = match run.method {
        Method::Sqil => {
            let sequences = demos.expect("loaded above");
            let count: usize = sequences.iter().map(|d| d.actions.len()).sum();
            let mut replay = SqilReplay::new(
                ReplayBuffer::new(count, spec, action_dim),
                run.online.replay_capacity,
                spec,
            );
            for d in &sequences {
                for (t, a) in d.actions.iter().enumerate() {
                    replay.push_demo(&d.observations[t], a, &d.observations[t + 1], false);
                }
            }
            let streams = run.images.streams().len();
            tracing::info!(
                "SQIL: {count} demonstration transitions from {} episodes × {streams} image stream(s), {} views of {}², frame stack {}",
                sequences.len() / streams,
                run.cameras.len(),
                run.image_size,
                run.online.frame_stack
            );
            Box::new(replay)
        }
        Method::Raq => {
            let bar = progress.bar(run.positives as u64, "goal images");
            let (positives, negatives) = goal_images(&env_config, &views, run.positives)?;
            bar.finish();
            let raq = Raq::new(
                run.raq.clone(),
                positives,
                negatives,
                frame_spec,
                spec,
                action_dim,
                run.online.replay_capacity,
                StdRng::seed_from_u64(run.seed ^ 0x7a9),
                runtime.device,
            );
            tracing::info!(
                "RAQ: classifier pre-trained on {} goal images and as many negatives: accuracy {:.2} / {:.2}",
                run.positives,
                raq.classifier.accuracy(&raq.positives, true),
                raq.classifier.accuracy(&raq.negatives, false)
            );
            Box::new(raq)
        }
    };
    if run.online.pretrain_updates > 0 && run.progress.steps == 0 {
        if scheme.demonstrations() == 0 {
            bail!("[online] pretrain_updates needs demonstrations: SQIL only");
        }
        tracing::info!(
            "pretraining: {} updates from the demonstrations alone (behaviour-cloning weight {})",
            run.online.pretrain_updates,
            run.sac.bc_weight
        );
    }
    if run.online.eval_every > 0 {
        if run.online.eval_episodes == 0 {
            bail!("[online] eval_every needs eval_episodes of at least 1");
        }
        let offset = run.online.eval_offset_cm;
        if !(0.0..=10.0).contains(&offset) {
            bail!("[online] eval_offset_cm = {offset}: must be in [0, 10] cm");
        }
    }
    let resumed = request.resume && run.progress.steps > 0;
    let episodes_csv = folder.log(
        EPISODES_CSV,
        "episode,steps,length,success,recent_success_rate,critic_loss,alpha",
        // Episodes after the checkpoint are run again.
        resumed.then_some(&first_rows(run.progress.episodes) as KeepRow),
    )?;
    if resumed {
        let state = folder
            .saved_dir(STATE, AGENT_SAVED)
            .with_context(|| format!("cannot resume: {} has no {STATE}/", out.display()))?;
        agent
            .load(&state)
            .and_then(|()| scheme.load(&state))
            .with_context(|| format!("cannot resume from {}", state.display()))?;
        tracing::info!(
            "resumed at step {}, episode {}",
            run.progress.steps,
            run.progress.episodes
        );
    } else {
        folder.save_record(&run)?;
    }
    let bar = progress.bar(run.online.steps, "steps");
    bar.set_position(run.progress.steps);
    let started = Instant::now();
    let wall_before = run.wall_s;
    let mut last_checkpoint = run.progress.steps;
    let every = request.checkpoint_every.max(1);
    let evaluated_until = run.progress.evaluated_at;
    let evaluations_csv = (run.online.eval_every > 0)
        .then(|| {
            // Evaluations up to the checkpoint's last one.
            let before_checkpoint = |_: usize, line: &str| {
                let steps = line.split(',').next().and_then(|s| s.parse::<u64>().ok());
                matches!((steps, evaluated_until), (Some(s), Some(u)) if s <= u)
            };
            folder.log(
                EVALUATIONS_CSV,
                "steps,episodes,successes,trials,success_rate",
                resumed.then_some(&before_checkpoint as KeepRow),
            )
        })
        .transpose()?;
    let mut evaluation_config = env_config.clone();
    evaluation_config.tasks = evaluation_config
        .tasks
        .with_offset_cm(run.online.eval_offset_cm);
    // Training episodes come from the protocol's online-training block (episode e: seed + e).
    let seed = watchlearn_eval::SeedBlock::OnlineTraining
        .for_run(run.seed, run.task, 0)?
        .start;
    let (online, start) = (run.online.clone(), run.progress.clone());
    let reporter = progress;
    // Both hooks record into the run, one at a time.
    let shared = std::cell::RefCell::new(run);
    let progress = train_online(
        &mut agent,
        &mut env,
        scheme.as_mut(),
        &online,
        seed,
        start,
        |agent: &Sac, progress: &OnlineProgress| {
            let mut run = shared.borrow_mut();
            let episodes = run.online.eval_episodes;
            let mut controller =
                SacController::new(agent, views.clone(), run.online.frame_stack, String::new());
            let cells = watchlearn_eval::evaluate(
                &evaluation_config,
                &mut controller,
                &[run.online.eval_offset_cm],
                episodes,
                EVALUATION_SEED,
                episodes,
                request.threads,
                || {},
            )?;
            let (successes, rate) = (cells[0].successes, cells[0].success_rate);
            evaluations_csv
                .as_ref()
                .context("evaluation episodes without [online] eval_every")?
                .append(&format!(
                    "{},{},{successes},{episodes},{rate:.3}",
                    progress.steps, progress.episodes
                ))?;
            let better = run
                .best
                .as_ref()
                .is_none_or(|b| b.evaluation_success_rate.is_none_or(|e| rate > e));
            if better {
                folder.save_dir(BEST, |dir| Ok(agent.save(dir)?))?;
                run.best = Some(Best {
                    recent_success_rate: progress.recent_success_rate(),
                    steps: progress.steps,
                    episode: progress.episodes,
                    evaluation_success_rate: Some(rate),
                });
                // The run's progress stays at its last checkpoint; only `best` moves.
                folder.save_record(&*run)?;
            }
            tracing::info!(
                "evaluation at step {}: {successes} / {episodes} episodes succeeded from ±{} cm{}",
                progress.steps,
                run.online.eval_offset_cm,
                if better { " (kept)" } else { "" }
            );
            anyhow::Ok(())
        },
        |end: EpisodeEnd| {
            let mut run = shared.borrow_mut();
            let r = end.record;
            let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.6}"));
            episodes_csv.append(&format!(
                "{},{},{},{},{:.3},{},{}",
                r.episode,
                r.steps,
                r.length,
                u8::from(r.success),
                r.recent_success_rate,
                opt(r.critic_loss),
                opt(r.alpha)
            ))?;
            let better = run
                .best
                .as_ref()
                .is_none_or(|b| r.recent_success_rate > b.recent_success_rate);
            // With evaluation episodes they choose the agent kept, not the training window.
            if run.online.eval_every == 0
                && better
                && end.progress.recent.len() == run.online.success_window
            {
                folder.save_dir(BEST, |dir| Ok(end.agent.save(dir)?))?;
                run.best = Some(Best {
                    recent_success_rate: r.recent_success_rate,
                    steps: r.steps,
                    episode: r.episode,
                    evaluation_success_rate: None,
                });
            }
            let finished = end.progress.reached_stop_rate_at.is_some()
                || end.progress.steps >= run.online.steps;
            // Asked to stop: a checkpoint at this episode's end, then stop there.
            let stop = reporter.stop_requested() && !finished;
            if end.progress.steps - last_checkpoint >= every || finished || stop {
                folder.save_dir(STATE, |dir| {
                    end.agent.save(dir)?;
                    Ok(end.scheme.save(dir)?)
                })?;
                last_checkpoint = end.progress.steps;
                run.progress = end.progress.clone();
                run.wall_s = wall_before + started.elapsed().as_secs_f64();
                folder.save_record(&*run)?;
            }
            bar.set_position(r.steps);
            tracing::info!(
                "episode {} (step {}): {} in {} steps, last {} episodes {:.0} % success",
                r.episode,
                r.steps,
                if r.success { "success" } else { "failure" },
                r.length,
                end.progress.recent.len(),
                100.0 * r.recent_success_rate
            );
            if stop {
                return Err(crate::progress::Stopped.into());
            }
            anyhow::Ok(())
        },
    );
    let mut run = shared.into_inner();
    let progress = progress?;
    bar.finish();
    // Steps after the last episode end are not in a checkpoint: the run stands where the
    // last episode ended (resuming re-runs the partial episode).
    run.wall_s = wall_before + started.elapsed().as_secs_f64();
    if progress.steps >= run.online.steps || progress.reached_stop_rate_at.is_some() {
        if run.progress.episodes != progress.episodes {
            folder.save_dir(STATE, |dir| {
                agent.save(dir)?;
                Ok(scheme.save(dir)?)
            })?;
        }
        run.progress = progress.clone();
    }
    folder.save_record(&run)?;
    if run.method == Method::Raq {
        write_queries(&out.join(QUERIES_CSV), scheme.queries())?;
    }
    plot_curve(
        episodes_csv.path(),
        evaluations_csv.as_ref().map(|log| log.path()),
        &out.join("curve.png"),
        run.method.label(),
    )?;
    Ok(format!(
        "{}: {} steps, {} episodes{}; {}; run in {}",
        run.method.label(),
        progress.steps,
        progress.episodes,
        progress
            .reached_stop_rate_at
            .map_or(String::new(), |(s, e)| format!(
                "; success of the last {} episodes passed {:.0} % at step {s} (episode {e})",
                run.online.success_window,
                100.0 * run.online.stop_success_rate.unwrap_or(0.0)
            )),
        run.best
            .as_ref()
            .map_or("best success window none yet".into(), |b| {
                match b.evaluation_success_rate {
                    Some(e) => format!(
                        "agent kept: step {}, {:.0} % of its evaluation episodes",
                        b.steps,
                        100.0 * e
                    ),
                    None => format!(
                        "best success window {:.0} % at step {}",
                        100.0 * b.recent_success_rate,
                        b.steps
                    ),
                }
            }),
        out.display()
    ))
}

fn write_queries(path: &Path, queries: &[Query]) -> anyhow::Result<()> {
    let mut text = String::from("step,probability,success\n");
    for q in queries {
        text += &format!("{},{:.4},{}\n", q.step, q.probability, u8::from(q.success));
    }
    write_atomically(path, |p| Ok(std::fs::write(p, &text)?))
}

/// Success of the last training episodes against steps, and of the evaluation episodes where
/// the run had them (`evaluations`: their CSV).
fn plot_curve(
    csv: &Path,
    evaluations: Option<&Path>,
    png: &Path,
    label: &str,
) -> anyhow::Result<()> {
    use crate::plots::{Series, line_panels, read_csv_rows};
    let rows = read_csv_rows(csv)?;
    let mut series = vec![Series {
        label,
        points: rows.iter().map(|r| (r[1], r[4])).collect(),
    }];
    if let Some(path) = evaluations {
        series.push(Series {
            label: "evaluation episodes",
            points: read_csv_rows(path)?.iter().map(|r| (r[0], r[4])).collect(),
        });
    }
    line_panels(
        png,
        "environment steps",
        &[("success rate of the last episodes", "success rate", series)],
    )
}

/// A controller for an online run's best agent (`eval --policy RUN`).
pub(crate) fn controller(
    dir: &Path,
    env_cameras: &[&str],
    runtime: &Runtime,
) -> anyhow::Result<(SacController, TaskKind, u32)> {
    let (path, run) = read_run(dir)?;
    let views = run
        .cameras
        .iter()
        .map(|c| {
            env_cameras.iter().position(|e| e == c).with_context(|| {
                format!("{}: camera {c} is not a simulator camera", path.display())
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let frame = ObservationSpec::Pixels {
        channels: 3 * views.len() as i64,
        size: i64::from(run.image_size),
    };
    let spec = FrameStack::spec(run.online.frame_stack, frame);
    let action_dim = run.task.action_dim() as i64;
    let mut agent = Sac::new(run.sac.clone(), spec, action_dim, runtime.device);
    let best = crate::run_folder::saved_dir(dir, BEST, AGENT_SAVED).with_context(|| {
        format!(
            "{}: no agent kept yet ({BEST}/ is missing: no success window recorded yet?)",
            dir.display()
        )
    })?;
    agent
        .load_weights(&best)
        .with_context(|| format!("cannot load {}", best.display()))?;
    let steps = run.best.as_ref().map_or(0, |b| b.steps);
    let chosen_by = match run.best.as_ref().and_then(|b| b.evaluation_success_rate) {
        Some(_) => "kept by evaluation",
        None => "best",
    };
    let label = format!(
        "{} ({}, {chosen_by} at step {steps})",
        run.method.label(),
        dir.display()
    );
    Ok((
        SacController::new(agent, views, run.online.frame_stack, label),
        run.task,
        run.image_size,
    ))
}

/// Whether `dir` is an online run (rather than a BC run).
pub(crate) fn is_online_run(dir: &Path) -> bool {
    RunFolder::holds_run(dir, &ONLINE_RUN)
}

/// Steps an online run has trained for (its budget so far).
pub(crate) fn trained_steps(dir: &Path) -> anyhow::Result<(Method, u64)> {
    let (_, run) = read_run(dir)?;
    Ok((run.method, run.progress.steps))
}

/// An online run's record (its path, for messages, and its contents).
fn read_run(dir: &Path) -> anyhow::Result<(PathBuf, OnlineRun)> {
    let run = RunFolder::read(dir, &ONLINE_RUN)?;
    Ok((dir.join(ONLINE_RUN.record), run))
}

/// `watchlearn compare`: the paper's Table 5 — online runs evaluated on the same seeds (each
/// at its best checkpoint), after a line per run with the steps it trained for.
/// The runs are `request.policies`.
pub fn compare_command(
    base: &EnvConfig,
    request: &super::policy::EvalRequest,
    runtime: &Runtime,
    threads: usize,
    progress: &dyn Progress,
) -> anyhow::Result<Comparison> {
    let mut budgets = Vec::new();
    for spec in &request.policies {
        let dir = match spec {
            super::policy::PolicySpec::Online(dir) => dir.as_path(),
            other => bail!("{other}: Table 5 compares online runs (`sqil train`, `raq train`)"),
        };
        if !is_online_run(dir) {
            bail!(
                "{}: no {} (expected a `sqil train` or `raq train` run)",
                dir.display(),
                ONLINE_RUN.record
            );
        }
        let (method, steps) = trained_steps(dir)?;
        budgets.push(format!(
            "{} ({}): {steps} steps",
            method.label(),
            dir.display()
        ));
    }
    let table = super::policy::eval_command(base, request, runtime, threads, progress)?;
    Ok(Comparison { budgets, table })
}

/// The paper's Table 5: each online run's step budget, then their success table.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// "SQIL (RUN): N steps", one per run.
    pub budgets: Vec<String>,
    pub table: super::policy::EvalTable,
}

impl std::fmt::Display for Comparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "step budgets: {}\n{}",
            self.budgets.join("; "),
            self.table
        )
    }
}
