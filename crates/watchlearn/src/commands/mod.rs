//! One function per subcommand; each resolves what it needs (config, libtorch runtime), then
//! calls a library. Commands without learning never initialise libtorch or a device.

mod bench;
mod data;
pub mod demos;
mod export;
mod import;
mod info;
pub mod keypoints;
mod online;
pub mod pipeline;
pub mod policy;
mod report;
mod robot;
mod side_by_side;
pub use side_by_side::exit_with_parent_if_asked;
mod sim;
mod smoke;
mod stages;
mod tables;
mod translate;

use watchlearn_nn::Runtime;

use anyhow::bail;
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::EnvConfig;
use watchlearn_sim::task::TaskKind;

use crate::cli::{
    BcAction, BenchAction, Cli, Command, ConfigAction, DataAction, DemosAction, ExportAction,
    KeypointsAction, RaqAction, RenderArgs, RobotAction, SimAction, SqilAction, TranslateAction,
};
use crate::config::Config;

pub fn run(cli: Cli) -> anyhow::Result<()> {
    let config = Config::effective(&cli.global)?;
    let runtime = || -> anyhow::Result<Runtime> {
        let runtime = Runtime::init(&config.runtime)?;
        tracing::debug!(?runtime, "runtime initialised");
        Ok(runtime)
    };
    match cli.command {
        Command::Config {
            action: ConfigAction::Print,
        } => crate::output::print(&config.to_toml()),
        Command::Robot {
            action: RobotAction::Fk { joints },
        } => robot::fk(&joints),
        Command::Run {
            task,
            profile,
            demos,
            out,
        } => {
            let tasks = parse_tasks(&task)?;
            let (profile_name, text) = pipeline::profile_text(&profile)?;
            let config = Config::layered(&profile_name, &text, &cli.global)?;
            let runtime = Runtime::init(&config.runtime)?;
            let short = std::path::Path::new(&profile)
                .file_stem()
                .map_or(profile.clone(), |s| s.to_string_lossy().into_owned());
            let request = pipeline::RunRequest {
                tasks,
                profile: profile_name,
                out: out.unwrap_or_else(|| format!("runs/{task}-{short}").into()),
                demos,
            };
            pipeline::run_command(
                &config,
                &config.to_toml(),
                &request,
                &runtime,
                threads(&config),
                cli.global.quiet,
            )
        }
        Command::Info { json } => info::run(&runtime()?, json),
        Command::Tables { summaries, out } => tables::tables_command(&summaries, out.as_deref()),
        Command::Smoke => smoke::run(&config.smoke, &runtime()?, cli.global.quiet),
        Command::Demos { action } => demos_command(action, &config, cli.global.quiet),
        Command::Sim { action } => sim_command(action, &config, cli.global.quiet),
        Command::Keypoints {
            action:
                KeypointsAction::Train {
                    data,
                    out,
                    resume,
                    epochs,
                    backbone,
                    init_weights,
                    init_model,
                    refine,
                },
        } => {
            let mut kp = config.keypoints.clone();
            if let Some(e) = epochs {
                kp.train.epochs = e;
            }
            if let Some(b) = backbone {
                kp.model.backbone = b;
            }
            let request = keypoints::TrainRequest {
                data,
                out,
                resume,
                init_weights,
                init_model,
                refine: refine.then(|| kp.refine.clone()),
            };
            keypoints::train_command(&kp, &request, &runtime()?, cli.global.quiet)
        }
        Command::Keypoints {
            action:
                KeypointsAction::Track {
                    episode,
                    model,
                    refine,
                    camera,
                    mode,
                },
        } => keypoints::track_command(
            &episode,
            &model,
            refine.as_deref(),
            &camera,
            mode,
            &config.keypoints,
            &runtime()?,
        ),
        Command::Keypoints {
            action:
                KeypointsAction::Eval {
                    episodes,
                    model,
                    refine,
                    camera,
                    json,
                },
        } => keypoints::eval_command(
            &episodes,
            &model,
            refine.as_deref(),
            &camera,
            &config.keypoints,
            &runtime()?,
            json,
        ),
        Command::Translate { action } => {
            translate_command(action, &config, &runtime()?, cli.global.quiet)
        }
        Command::Bc {
            action:
                BcAction::Train {
                    demos,
                    out,
                    images,
                    actions,
                    action_camera,
                    epochs,
                    encoder_init,
                    resume,
                },
        } => {
            let mut bc = config.bc.clone();
            if let Some(e) = epochs {
                bc.epochs = e;
            }
            let request = policy::BcRequest {
                demos,
                out,
                images,
                actions,
                action_camera,
                encoder_init,
                resume,
            };
            policy::bc_train_command(&bc, &request, &runtime()?, cli.global.quiet)
        }
        Command::Bc {
            action: BcAction::Adapt { run, images },
        } => policy::adapt_command(&run, &images, &runtime()?),
        Command::Sqil {
            action:
                SqilAction::Train {
                    demos,
                    task,
                    images,
                    actions,
                    action_camera,
                    common,
                },
        } => {
            let request = online::OnlineRequest {
                method: online::Method::Sqil,
                task,
                demos,
                images,
                actions,
                action_camera,
                size: None,
                positives: None,
                out: common.out.clone(),
                resume: common.resume,
                checkpoint_every: common.checkpoint_every,
                threads: threads(&config),
            };
            online_train(&config, &common, &request, &runtime()?, cli.global.quiet)
        }
        Command::Raq {
            action:
                RaqAction::Train {
                    task,
                    size,
                    positives,
                    common,
                },
        } => {
            let request = online::OnlineRequest {
                method: online::Method::Raq,
                task: Some(task),
                demos: Vec::new(),
                images: policy::ImageSource::Rgb,
                actions: policy::ActionSource::Truth,
                action_camera: String::new(),
                size,
                positives,
                out: common.out.clone(),
                resume: common.resume,
                checkpoint_every: common.checkpoint_every,
                threads: threads(&config),
            };
            online_train(&config, &common, &request, &runtime()?, cli.global.quiet)
        }
        Command::Compare {
            runs,
            offsets,
            trials,
            batch,
            out,
            gifs,
            trial_seeds,
        } => {
            let runtime = runtime()?;
            let env = env_config(&config, TaskKind::Place, Embodiment::Robot, None);
            let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
            let request = policy::EvalRequest {
                policies: runs.iter().map(|r| r.display().to_string()).collect(),
                task: None,
                offsets_cm: offsets,
                trials,
                batch,
                json: false,
                out,
                gifs,
                gif_camera: None,
                first_seed: trial_seeds.first(trials)?,
            };
            online::compare_command(&env, &request, &runtime, threads, cli.global.quiet)
        }
        Command::Eval {
            policies,
            task,
            offsets,
            trials,
            batch,
            out,
            json,
            gifs,
            gif_camera,
            trial_seeds,
        } => {
            let runtime = runtime()?;
            let env = env_config(
                &config,
                task.unwrap_or(TaskKind::Place),
                Embodiment::Robot,
                None,
            );
            let request = policy::EvalRequest {
                policies,
                task,
                offsets_cm: offsets,
                trials,
                batch,
                json,
                out,
                gifs,
                gif_camera,
                first_seed: trial_seeds.first(trials)?,
            };
            let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
            policy::eval_command(&env, &request, &runtime, threads, cli.global.quiet)
        }
        Command::Export {
            action: ExportAction::Coco { data, out },
        } => export::coco(&data, &out),
        Command::Export {
            action:
                ExportAction::Lerobot {
                    demos,
                    out,
                    cameras,
                    images,
                    actions,
                    action_camera,
                },
        } => export::lerobot(
            &demos,
            &out,
            cameras,
            images,
            actions,
            action_camera,
            cli.global.quiet,
        ),
        Command::Import { action } => import::run(action, cli.global.quiet),
        Command::Data {
            action: DataAction::Check { dir, json },
        } => data::check_command(&dir, json),
        Command::Bench {
            action:
                BenchAction::Translate {
                    size,
                    batch,
                    iters,
                    reference,
                },
        } => {
            let threads = match config.runtime.threads {
                0 => 2,
                n => n,
            };
            bench::translate(
                &config.translate,
                size,
                batch,
                iters,
                threads,
                reference.as_deref(),
            )
        }
        Command::Bench {
            action: BenchAction::Bc { size, iters },
        } => {
            let threads = match config.runtime.threads {
                0 => 2,
                n => n,
            };
            bench::bc(&config.bc, size, iters, threads)
        }
        Command::Bench {
            action:
                BenchAction::Sim {
                    steps,
                    size,
                    reference,
                    json,
                },
        } => {
            let mut env = env_config(&config, TaskKind::Place, Embodiment::Robot, None);
            if let Some(size) = size {
                env.cameras.size = size;
            }
            bench::sim(&env, steps, reference.as_deref(), json)
        }
        Command::Bench {
            action:
                BenchAction::Keypoints {
                    size,
                    train_size,
                    train_batch,
                    iters,
                    backbone,
                    reference,
                },
        } => {
            let mut model = config.keypoints.model.clone();
            if let Some(b) = backbone {
                model.backbone = b;
            }
            let threads = match config.runtime.threads {
                0 => 2,
                n => n,
            };
            bench::keypoints(
                &model,
                size,
                train_size,
                train_batch,
                iters,
                threads,
                reference.as_deref(),
            )
        }
    }
}

/// The environment a command asks for: the config's sections, overridden by its flags.
fn online_train(
    config: &Config,
    common: &crate::cli::OnlineArgs,
    request: &online::OnlineRequest,
    runtime: &Runtime,
    quiet: bool,
) -> anyhow::Result<()> {
    let mut settings = config.online.clone();
    if let Some(steps) = common.steps {
        settings.steps = steps;
    }
    if common.no_early_stop {
        settings.stop_success_rate = None;
    }
    let task = request.task.unwrap_or(TaskKind::Place);
    let env = env_config(config, task, Embodiment::Robot, None);
    online::train_command(
        &env,
        &config.sac,
        &settings,
        &config.raq,
        request,
        runtime,
        quiet,
    )
}

fn env_config(
    config: &Config,
    task: TaskKind,
    embodiment: Embodiment,
    render: Option<&RenderArgs>,
) -> EnvConfig {
    let mut env = EnvConfig {
        task,
        embodiment,
        tasks: config.tasks(),
        cameras: config.cameras.clone(),
        depth_noise: config.depth_noise.clone(),
        variety: false,
    };
    if let Some(r) = render {
        if let Some(size) = r.size {
            env.cameras.size = size;
        }
        env.cameras.jitter.enabled |= r.camera_jitter;
        if r.no_depth_noise {
            env.depth_noise.enabled = false;
        }
        env.variety = r.variety;
    }
    env
}

fn threads(config: &Config) -> usize {
    match config.runtime.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
}

fn demos_command(action: DemosAction, config: &Config, quiet: bool) -> anyhow::Result<()> {
    match action {
        DemosAction::Record {
            task,
            embodiment,
            demonstrator,
            episodes,
            out,
            offset_cm,
            translate_cm,
            render,
        } => {
            if translate_cm.is_some() && embodiment != Embodiment::Human {
                bail!("--translate-cm is a human demonstration: use --embodiment human");
            }
            if let Some(v) = &translate_cm
                && v.len() != 3
            {
                bail!(
                    "--translate-cm takes three numbers DX,DY,DZ (cm), got {}",
                    v.len()
                );
            }
            let mut env = env_config(config, task, embodiment, Some(&render));
            env.tasks = env.tasks.with_offset_cm(offset_cm);
            let request = demos::RecordRequest {
                env,
                demonstrator: demonstrator.unwrap_or(demos::default_demonstrator(embodiment)),
                motion: config.human,
                episodes,
                first_seed: config.runtime.seed,
                out,
                translate_m: translate_cm.map(|v| [v[0] / 100.0, v[1] / 100.0, v[2] / 100.0]),
            };
            demos::record(&request, quiet)
        }
        DemosAction::Stats {
            tasks,
            embodiments,
            offsets,
            trials,
            json,
        } => {
            let grid = demos::StatsGrid {
                tasks,
                embodiments,
                offsets,
                trials,
            };
            demos::stats(config, &grid, threads(config), json, quiet)
        }
    }
}

/// `--task place|pour|all`.
fn parse_tasks(task: &str) -> anyhow::Result<Vec<TaskKind>> {
    match task {
        "all" => Ok(TaskKind::ALL.to_vec()),
        other => match other.parse::<TaskKind>() {
            Ok(t) => Ok(vec![t]),
            Err(e) => bail!("--task: {e}, or all"),
        },
    }
}

fn sim_command(action: SimAction, config: &Config, quiet: bool) -> anyhow::Result<()> {
    let seed = config.runtime.seed;
    match action {
        SimAction::Render {
            task,
            out,
            steps,
            render,
        } => {
            let tasks = parse_tasks(&task)?;
            let env = env_config(config, tasks[0], Embodiment::Robot, Some(&render));
            sim::render(&env, &tasks, steps, seed, &out)
        }
        SimAction::Gif {
            episode,
            camera,
            out,
            every,
        } => sim::gif(&episode, camera.as_deref(), out.as_deref(), every),
        SimAction::Images {
            task,
            embodiment,
            count,
            out,
            render,
        } => {
            let env = env_config(config, task, embodiment, Some(&render));
            sim::images(&env, count, seed, &out, quiet)
        }
        SimAction::Pairs {
            task,
            count,
            out,
            render,
        } => {
            let env = env_config(config, task, Embodiment::Human, Some(&render));
            sim::pairs(&env, count, seed, &out, quiet)
        }
    }
}

fn translate_command(
    action: TranslateAction,
    config: &Config,
    runtime: &watchlearn_nn::Runtime,
    quiet: bool,
) -> anyhow::Result<()> {
    match action {
        TranslateAction::Train {
            hand,
            robot,
            out,
            resume,
            epochs,
            decay_epochs,
            size,
            init_model,
        } => {
            let mut c = config.translate.clone();
            if let Some(e) = epochs {
                c.epochs = e;
            }
            if let Some(e) = decay_epochs {
                c.decay_epochs = e;
            }
            let request = translate::TrainRequest {
                hand,
                robot,
                out,
                resume,
                size,
                init_model,
            };
            translate::train_command(&c, &request, runtime, quiet)
        }
        TranslateAction::Select {
            model,
            hand,
            robot,
            keypoints,
            min_variation,
            json,
        } => translate::select_command(
            &model,
            &hand,
            robot.as_deref(),
            keypoints.as_deref(),
            min_variation,
            runtime,
            json,
        ),
        TranslateAction::Apply {
            episodes,
            model,
            epoch,
        } => translate::apply_command(&episodes, &model, epoch, runtime, quiet),
        TranslateAction::Grid {
            model,
            hand,
            epoch,
            count,
            out,
        } => translate::grid_command(&model, &hand, epoch, count, &out, runtime),
    }
}
