//! One arm per subcommand: it maps the arguments to a library request, calls
//! `watchlearn_pipeline` and prints what comes back. Errors that name a flag are made here;
//! commands without learning never initialise libtorch or a device.

mod bench;
mod bench_serve;
mod info;
mod robot;
mod serve;
mod smoke;

use anyhow::bail;
use watchlearn_nn::Runtime;
use watchlearn_pipeline::config::Config;
use watchlearn_pipeline::{
    data, demos, export, import, keypoints, online, pipeline, policy, side_by_side, sim, tables,
    translate,
};
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::task::TaskKind;

use crate::cli::{
    BcAction, BenchAction, CalibrateAction, Cli, Command, ConfigAction, DataAction, DemosAction,
    ExportAction, ImportAction, KeypointsAction, ModuleAction, RaqAction, RobotAction,
    SegmentAction, SimAction, SqilAction, TranslateAction, TranslatorMethod,
};
use crate::output::{println, show};
use crate::progress::Bars;

pub use side_by_side::exit_with_parent_if_asked;

pub fn run(cli: Cli) -> anyhow::Result<()> {
    let config = Config::effective(&cli.global.overrides())?;
    let bars = Bars {
        quiet: cli.global.quiet,
    };
    let progress = &bars;
    let runtime = || -> anyhow::Result<Runtime> {
        let runtime = Runtime::init(&config.runtime)?;
        tracing::debug!(?runtime, "runtime initialised");
        Ok(runtime)
    };
    match cli.command {
        Command::Config {
            action: ConfigAction::Print,
        } => crate::output::print(&config.to_toml()),
        Command::StageChild { request } => side_by_side::run_child(&request),
        Command::Module { action } => module_command(action),
        Command::Serve {
            backing,
            listen,
            max_upload_mb,
            workers,
            lease,
            action,
        } => serve::serve(
            cli.global.overrides().device,
            &backing,
            listen,
            max_upload_mb,
            workers,
            &lease,
            action,
        ),
        Command::Label {
            data,
            module,
            model,
            out,
            camera,
            propose,
            held_out,
            listen,
        } => serve::label(
            cli.global.overrides().device,
            data,
            module.as_deref(),
            model,
            out,
            camera,
            propose,
            held_out,
            listen,
        ),
        Command::Worker {
            backing,
            name,
            lease,
        } => serve::worker(cli.global.overrides().device, &backing, name, &lease),
        Command::Robot {
            action: RobotAction::Fk { joints },
        } => robot::fk(&joints),
        Command::Run {
            task,
            profile,
            demos,
            out,
            modules,
        } => {
            let tasks = parse_tasks(&task)?;
            let (profile_name, text) = pipeline::profile_text(&profile)?;
            let mut config = Config::layered(&profile_name, &text, &cli.global.overrides())?;
            if !modules.is_empty() {
                config.run.modules = modules;
            }
            let runtime = Runtime::init(&config.runtime)?;
            let short = std::path::Path::new(&profile)
                .file_stem()
                .map_or(profile.clone(), |s| s.to_string_lossy().into_owned());
            let request = pipeline::RunRequest {
                tasks,
                profile: profile_name,
                out: out.unwrap_or_else(|| format!("runs/{task}-{short}").into()),
                demos,
                child_launcher: Some(side_by_side::ChildLauncher {
                    program: std::env::current_exe()
                        .map_err(|e| anyhow::anyhow!("cannot find this program: {e}"))?,
                    args: vec!["stage-child".into()],
                }),
                module_path: watchlearn_pipeline::modules::search_path(),
            };
            if request.demos == Some(0) {
                bail!("--demos must be at least 1");
            }
            let written = pipeline::run_command(
                &config,
                &config.to_toml(),
                &request,
                &runtime,
                config.threads(),
                progress,
            )?;
            crate::output::print(&written)
        }
        Command::Info { json } => info::run(&runtime()?, json),
        Command::Tables { summaries, out } => {
            let text = tables::tables_markdown(&summaries)?;
            match out {
                Some(path) => {
                    let text = tables::keep_other_sections(&path, text);
                    watchlearn_pipeline::io::write_text(&path, &text)
                }
                None => crate::output::print(&text),
            }
        }
        Command::Report { runs, out } => crate::output::print(
            &watchlearn_pipeline::compare_runs::compare_runs_command(&runs, &out)?,
        ),
        Command::Smoke => smoke::run(&config.smoke, &runtime()?, progress),
        Command::Demos { action } => demos_command(action, &config, progress),
        Command::Sim { action } => sim_command(action, &config, progress),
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
            println(&keypoints::train_command(
                &kp,
                &request,
                &runtime()?,
                progress,
            )?)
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
        } => println(&keypoints::track_command(
            &episode,
            &model,
            refine.as_deref(),
            &camera,
            mode,
            &config.keypoints,
            &runtime()?,
        )?),
        Command::Keypoints {
            action:
                KeypointsAction::Eval {
                    episodes,
                    model,
                    refine,
                    camera,
                    json,
                },
        } => {
            let report = keypoints::eval_command(
                &episodes,
                &model,
                refine.as_deref(),
                &camera,
                &config.keypoints,
                &runtime()?,
            )?;
            show(
                keypoints::tracking_text(&report).trim_end(),
                &report.to_value(),
                json,
            )
        }
        Command::Keypoints {
            action:
                KeypointsAction::Score {
                    model,
                    module,
                    data,
                    crop,
                    json,
                },
        } => {
            let scores = keypoints_score(
                model.as_deref(),
                module.as_deref(),
                &data,
                crop,
                &config,
                &runtime()?,
            )?;
            show(
                scores.to_string().trim_end(),
                &serde_json::to_value(&scores)?,
                json,
            )
        }
        Command::Translate { action } => translate_command(action, &config, &runtime()?, progress),
        Command::Segment {
            action:
                SegmentAction::Train {
                    data,
                    out,
                    resume,
                    epochs,
                    backbone,
                    init_model,
                },
        } => {
            let mut c = config.segment.clone();
            if let Some(e) = epochs {
                c.train.epochs = e;
            }
            if let Some(b) = backbone {
                c.model.backbone = b;
            }
            let request = watchlearn_pipeline::segment::TrainRequest {
                data,
                out,
                resume,
                init_model,
            };
            println(&watchlearn_pipeline::segment::train_command(
                &c,
                &request,
                &runtime()?,
                progress,
            )?)
        }
        Command::Segment {
            action:
                SegmentAction::Eval {
                    model,
                    data,
                    errors,
                    worst,
                },
        } => println(&watchlearn_pipeline::segment::eval_command(
            &model,
            &data,
            errors.as_deref().map(|path| (path, worst)),
            &runtime()?,
        )?),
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
            println(&policy::bc_train_command(
                &bc,
                &request,
                &runtime()?,
                progress,
            )?)
        }
        Command::Bc {
            action: BcAction::Adapt { run, images },
        } => println(&policy::adapt_command(&run, &images, &runtime()?)?),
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
                threads: config.threads(),
            };
            online_train(&config, &common, &request, &runtime()?, progress)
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
                images: watchlearn_data::ImageStream::Rgb,
                actions: watchlearn_data::ActionStream::Truth,
                action_camera: String::new(),
                size,
                positives,
                out: common.out.clone(),
                resume: common.resume,
                checkpoint_every: common.checkpoint_every,
                threads: config.threads(),
            };
            online_train(&config, &common, &request, &runtime()?, progress)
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
            let env = config.env(TaskKind::Place, Embodiment::Robot);
            let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
            if gifs > 0 && out.is_none() {
                bail!("--gifs needs --out (the GIFs go beside it)");
            }
            let request = policy::EvalRequest {
                policies: runs.into_iter().map(policy::PolicySpec::Online).collect(),
                task: None,
                offsets_cm: offsets,
                trials,
                batch,
                out,
                gifs,
                gif_camera: None,
                first_seed: trial_seeds.first(trials)?,
                rerender_robot: false,
            };
            println(
                &online::compare_command(&env, &request, &runtime, threads, progress)?.to_string(),
            )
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
            rerender_robot,
        } => {
            let runtime = runtime()?;
            let env = config.env(task.unwrap_or(TaskKind::Place), Embodiment::Robot);
            if gifs > 0 && out.is_none() {
                bail!("--gifs needs --out (the GIFs go beside it)");
            }
            let policies = policies
                .iter()
                .map(|p| p.parse())
                .collect::<anyhow::Result<_>>()?;
            let request = policy::EvalRequest {
                policies,
                task,
                offsets_cm: offsets,
                trials,
                batch,
                out,
                gifs,
                gif_camera,
                first_seed: trial_seeds.first(trials)?,
                rerender_robot,
            };
            let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
            let table = policy::eval_command(&env, &request, &runtime, threads, progress)?;
            show(&table, &table.cells, json)
        }
        Command::Export {
            action: ExportAction::Coco { data, out },
        } => println(&export::coco(&data, &out)?),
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
        } => {
            if images == watchlearn_data::ImageStream::TranslatedAndRgb {
                bail!("export lerobot: --images takes one stream (rgb or translated)");
            }
            let options = watchlearn_interop::lerobot::LeRobotExportOptions {
                cameras,
                images,
                actions,
                action_camera,
                ..Default::default()
            };
            println(&export::lerobot(&demos, &out, &options, progress)?.to_string())
        }
        Command::Calibrate {
            action: CalibrateAction::Print { board, out, dpi },
        } => println(&watchlearn_pipeline::calibrate::print_command(
            board.as_deref(),
            &out,
            dpi,
        )?),
        Command::Import {
            action: ImportAction::Bag { file, recording },
        } => println(&import::bag(&file, &recording.recording(), progress)?),
        Command::Import {
            action:
                ImportAction::Folder {
                    dir,
                    recording,
                    fps,
                },
        } => println(&import::folder(
            &dir,
            &recording.recording(),
            fps,
            progress,
        )?),
        Command::Data {
            action: DataAction::Check { dir, json },
        } if watchlearn_interop::lerobot_check::is_lerobot_dataset(&dir) => {
            let found = watchlearn_interop::lerobot_check::check_lerobot(&dir)?;
            let text = format!(
                "{}: LeRobotDataset v3.0: {} episodes, {} frames at {} fps in {} data file(s), \
                 {} images decoded; metadata and data agree",
                dir.display(),
                found.episodes,
                found.frames,
                found.fps,
                found.data_files,
                found.images
            );
            let value = serde_json::json!({
                "dir": dir,
                "format": "lerobot-v3.0",
                "episodes": found.episodes,
                "frames": found.frames,
                "fps": found.fps,
                "data_files": found.data_files,
                "images": found.images,
            });
            show(&text, &value, json)
        }
        Command::Data {
            action: DataAction::Check { dir, json },
        } if dir.is_file() && dir.extension().is_some_and(|x| x == "json") => {
            let found = watchlearn_data::check_coco_keypoints(&dir)?;
            let text = format!(
                "{}: COCO keypoints: {} images, {} annotations, {} keypoints visible, {} hidden; \
                 every image there at its size, every label inside it",
                dir.display(),
                found.images,
                found.annotations,
                found.visible,
                found.hidden
            );
            show(&text, &serde_json::to_value(&found)?, json)
        }
        Command::Data {
            action: DataAction::Check { dir, json },
        } => {
            let report = data::check_dir(&dir)?;
            show(&report, &report.results, json)?;
            report.ensure_clean()
        }
        Command::Bench {
            action:
                BenchAction::Serve {
                    clients,
                    seconds,
                    frames,
                    json,
                },
        } => bench_serve::serve(clients, seconds, frames, json),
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
            action:
                BenchAction::Overlay {
                    size,
                    segmenter_size,
                    frames,
                },
        } => {
            let threads = match config.runtime.threads {
                0 => 2,
                n => n,
            };
            bench::overlay(
                &config.segment,
                &config.translate,
                size,
                segmenter_size.unwrap_or(size / 2).max(1),
                frames,
                threads,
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
            let mut env = config.env(TaskKind::Place, Embodiment::Robot);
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

/// `sqil train` / `raq train`: `[online]` with the flags laid over it, on the simulated robot.
fn online_train(
    config: &Config,
    common: &crate::cli::OnlineArgs,
    request: &online::OnlineRequest,
    runtime: &Runtime,
    progress: &Bars,
) -> anyhow::Result<()> {
    let mut settings = config.online.clone();
    if let Some(steps) = common.steps {
        settings.steps = steps;
    }
    if common.no_early_stop {
        settings.stop_success_rate = None;
    }
    let task = request.task.unwrap_or(TaskKind::Place);
    let env = config.env(task, Embodiment::Robot);
    println(&online::train_command(
        &env,
        &config.sac,
        &settings,
        &config.raq,
        request,
        runtime,
        progress,
    )?)
}

fn demos_command(action: DemosAction, config: &Config, progress: &Bars) -> anyhow::Result<()> {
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
            robot_truth,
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
            let mut env = config.render_env(task, embodiment, &render.options());
            env.tasks = env.tasks.with_offset_cm(offset_cm);
            let request = demos::RecordRequest {
                env,
                demonstrator: demonstrator.unwrap_or(demos::default_demonstrator(embodiment)),
                motion: config.human,
                episodes,
                first_seed: config.runtime.seed,
                out,
                translate_m: translate_cm.map(|v| [v[0] / 100.0, v[1] / 100.0, v[2] / 100.0]),
                robot_truth,
                nominal_episodes: 0,
            };
            println(&demos::record(&request, progress)?)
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
            let rows = demos::stats(config, &grid, config.threads(), progress)?;
            show(demos::stats_table(&rows).trim_end(), &rows, json)
        }
    }
}

fn module_command(action: ModuleAction) -> anyhow::Result<()> {
    use watchlearn_pipeline::modules::{self, Module};
    let path = modules::search_path();
    match action {
        ModuleAction::List => {
            let found = modules::list(&path);
            if found.is_empty() {
                let dirs: Vec<String> = path.iter().map(|p| p.display().to_string()).collect();
                return println(&format!("no modules in {}", dirs.join(", ")));
            }
            let mut text = String::from(
                "| module | tasks | image | models | folder |\n|---|---|---|---|---|\n",
            );
            for m in found {
                match m {
                    Ok(m) => {
                        let tasks: Vec<&str> = m.manifest.tasks.iter().map(|t| t.name()).collect();
                        let parts: Vec<&str> =
                            m.components().iter().map(|(k, _)| k.name()).collect();
                        text += &format!(
                            "| {} | {} | {}² | {} | {} |\n",
                            m.manifest.name,
                            tasks.join(", "),
                            m.manifest.image_size,
                            parts.join(" + "),
                            m.dir.display()
                        );
                    }
                    Err(e) => text += &format!("| (unreadable) | {e:#} | | | |\n"),
                }
            }
            crate::output::print(&text)
        }
        ModuleAction::Show { name } => println(&Module::find(&name, &path)?.to_string()),
        ModuleAction::Verify { name } => {
            let module = Module::find(&name, &path)?;
            module.verify()?;
            println(&format!(
                "{}: {} files match module.toml",
                module.dir.display(),
                module.manifest.files.len()
            ))
        }
        ModuleAction::Pack {
            name,
            out,
            keypoints: None,
            new_name: _,
        } => {
            let module = Module::find(&name, &path)?;
            module.pack(&out)?;
            println(&format!("{}: module {name}", out.display()))
        }
        ModuleAction::Pack {
            name,
            out,
            keypoints: Some(run),
            new_name,
        } => {
            let base = Module::find(&name, &path)?;
            let new_name = anyhow::Context::context(
                new_name,
                "--keypoints makes a new module: name it with --as NAME",
            )?;
            let staging =
                anyhow::Context::context(tempfile::tempdir(), "cannot make a temporary folder")?;
            let module = modules::fine_tuned(&base, &run, &new_name, staging.path())?;
            module.pack(&out)?;
            let tuned_on: usize = module
                .manifest
                .keypoints
                .as_ref()
                .map_or(0, |k| k.made.tuned_on.iter().map(|l| l.images).sum());
            println(&format!(
                "{}: module {new_name} version {}, {name}'s keypoint model fine-tuned on {tuned_on} labelled frames \
                 (install it with `watchlearn module install {}`)",
                out.display(),
                module.manifest.version,
                out.display()
            ))
        }
        ModuleAction::Install { file, into } => {
            let into = match into.or_else(modules::user_dir) {
                Some(dir) => dir,
                None => bail!("no user data folder here: give --into DIR"),
            };
            let module = modules::install(&file, &into)?;
            println(&format!(
                "installed module {} into {}",
                module.manifest.name,
                module.dir.display()
            ))
        }
        ModuleAction::Seal { dir } => {
            let module = modules::seal(&dir)?;
            println(&format!(
                "{}: {} files hashed into module.toml",
                dir.display(),
                module.manifest.files.len()
            ))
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

fn sim_command(action: SimAction, config: &Config, progress: &Bars) -> anyhow::Result<()> {
    let seed = config.runtime.seed;
    match action {
        SimAction::Render {
            task,
            out,
            steps,
            render,
        } => {
            let tasks = parse_tasks(&task)?;
            let env = config.render_env(tasks[0], Embodiment::Robot, &render.options());
            println(&sim::render(&env, &tasks, steps, seed, &out)?)
        }
        SimAction::Gif {
            episode,
            camera,
            out,
            every,
        } => println(&sim::gif(
            &episode,
            camera.as_deref(),
            out.as_deref(),
            every,
        )?),
        SimAction::Images {
            task,
            embodiment,
            count,
            out,
            clean_plates,
            render,
        } => {
            let env = config.render_env(task, embodiment, &render.options());
            println(&sim::images(
                &env,
                count,
                seed,
                clean_plates,
                &out,
                progress,
            )?)
        }
        SimAction::Pairs {
            task,
            count,
            out,
            render,
        } => {
            let env = config.render_env(task, Embodiment::Human, &render.options());
            println(&sim::pairs(&env, count, seed, &out, progress)?)
        }
    }
}

fn translate_command(
    action: TranslateAction,
    config: &Config,
    runtime: &watchlearn_nn::Runtime,
    progress: &Bars,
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
            println(&translate::train_command(&c, &request, runtime, progress)?)
        }
        TranslateAction::Select {
            model,
            hand,
            robot,
            keypoints,
            min_variation,
            json,
        } => {
            if keypoints.is_some() && robot.is_none() {
                bail!("--keypoints compares against the true robot images: give --robot too");
            }
            let selection = translate::select_command(
                &model,
                &hand,
                robot.as_deref(),
                keypoints.as_deref(),
                min_variation,
                runtime,
            )?;
            show(&selection, &selection, json)
        }
        TranslateAction::Apply {
            episodes,
            method,
            model,
            epoch,
            segmenter,
            track_camera,
            no_align,
        } => match method {
            TranslatorMethod::Cyclegan => println(&translate::apply_command(
                &episodes,
                &anyhow::Context::context(model, "--method cyclegan needs --model RUN")?,
                epoch,
                runtime,
                progress,
            )?),
            TranslatorMethod::Overlay => println(&watchlearn_pipeline::overlay::apply_command(
                &episodes,
                &anyhow::Context::context(segmenter, "--method overlay needs --segmenter RUN")?,
                track_camera.as_deref(),
                !no_align,
                &config.keypoints,
                runtime,
                progress,
            )?),
        },
        TranslateAction::Score { episodes, json } => {
            let scores = watchlearn_pipeline::overlay::score_command(&episodes)?;
            let text = scores
                .iter()
                .map(|s| {
                    format!(
                        "{}: SSIM {:.3}, PSNR {:.2} dB over {} frames",
                        s.camera, s.ssim, s.psnr_db, s.frames
                    )
                })
                .collect::<Vec<_>>()
                .join("\n");
            show(&text, &scores, json)
        }
        TranslateAction::Grid {
            model,
            hand,
            epoch,
            count,
            out,
        } => println(&translate::grid_command(
            &model, &hand, epoch, count, &out, runtime,
        )?),
    }
}

/// `keypoints score`: the model of a run folder or of a module's keypoint component.
fn keypoints_score(
    run: Option<&std::path::Path>,
    module: Option<&str>,
    data: &[std::path::PathBuf],
    crop: watchlearn_pipeline::score::ScoreCrop,
    config: &Config,
    runtime: &Runtime,
) -> anyhow::Result<watchlearn_pipeline::score::KeypointScores> {
    use watchlearn_pipeline::modules::{ComponentKind, Module};
    use watchlearn_pipeline::score::{HeatmapKeypoints, score};
    let run = match (run, module) {
        (Some(run), _) => run.to_path_buf(),
        (None, Some(name)) => {
            let module = Module::find(name, &watchlearn_pipeline::modules::search_path())?;
            module.verify()?;
            if module.component(ComponentKind::Keypoints).is_none() {
                anyhow::bail!(
                    "{}: module {name} has no keypoint model",
                    module.dir.join("module.toml").display()
                );
            }
            module.dir.clone()
        }
        (None, None) => anyhow::bail!("give a model: a run folder or a module's name"),
    };
    let model: Box<dyn watchlearn_pipeline::score::HandKeypoints> =
        match keypoints::KeypointSource::of(&run)? {
            keypoints::KeypointSource::Heatmap(run) => {
                Box::new(HeatmapKeypoints::load(&run, crop, runtime.device)?)
            }
            keypoints::KeypointSource::Landmarks(onnx) => Box::new(
                watchlearn_pipeline::score::LandmarkKeypoints::load(&onnx, crop, runtime.threads)?,
            ),
        };
    score(model.as_ref(), data, config.keypoints.train.pck_fraction)
}
