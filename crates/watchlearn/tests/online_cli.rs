//! SQIL and RAQ end to end on tiny images: train a few episodes, resume, write the query log,
//! compare both on the same seeds; bad input gives one-line errors.

mod common;

use common::{ok, record_demos, s, stderr_line, watchlearn};

const CONFIG: &str = include_str!("../../watchlearn-pipeline/tests/tiny-online.toml");

fn rows(path: &std::path::Path) -> usize {
    std::fs::read_to_string(path).unwrap().lines().count() - 1
}

#[test]
fn sqil_and_raq_train_resume_and_are_compared() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let demos = r.join("demos");
    record_demos(&demos, "place", "robot", 2, 16, &[]);
    let cfg = r.join("online.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let sqil = r.join("sqil");
    let train = |extra: &[&str]| {
        let mut args = vec![
            "-q",
            "--config",
            s(&cfg),
            "sqil",
            "train",
            "--demos",
            s(&demos),
            "--out",
            s(&sqil),
            "--checkpoint-every",
            "1",
            "--no-early-stop",
        ];
        args.extend_from_slice(extra);
        watchlearn(&args)
    };
    let stdout = ok(&train(&[]));
    assert!(stdout.contains("SQIL: 60 steps, 3 episodes"), "{stdout}");
    for file in [
        "online.json",
        "episodes.csv",
        "curve.png",
        "best/agent.safetensors",
    ] {
        assert!(sqil.join(file).is_file(), "{file} missing");
    }
    assert!(sqil.join("state/interactions.safetensors").is_file());
    assert_eq!(rows(&sqil.join("episodes.csv")), 3);
    let err = stderr_line(&train(&[]));
    assert!(err.contains("already holds a run; use --resume"), "{err}");
    let stdout = ok(&train(&["--resume", "--steps", "100"]));
    assert!(stdout.contains("SQIL: 100 steps, 5 episodes"), "{stdout}");
    assert_eq!(rows(&sqil.join("episodes.csv")), 5);
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sqil.join("online.json")).unwrap()).unwrap();
    assert_eq!(run["progress"]["steps"], 100);
    assert_eq!(run["cameras"], serde_json::json!(["side", "front"]));
    assert_eq!(run["image_size"], 16);

    let raq = r.join("raq");
    let stdout = ok(&watchlearn(&[
        "-q",
        "--config",
        s(&cfg),
        "raq",
        "train",
        "--task",
        "place",
        "--size",
        "16",
        "--positives",
        "4",
        "--out",
        s(&raq),
        "--no-early-stop",
    ]));
    assert!(stdout.contains("RAQ: 60 steps"), "{stdout}");
    let queries = std::fs::read_to_string(raq.join("queries.csv")).unwrap();
    let steps: Vec<&str> = queries
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(steps, vec!["25", "50"], "{queries}");

    let table = r.join("table5");
    let stdout = ok(&watchlearn(&[
        "-q",
        "--config",
        s(&cfg),
        "compare",
        "--run",
        s(&sqil),
        "--run",
        s(&raq),
        "--offsets",
        "0",
        "--trials",
        "2",
        "--out",
        s(&table),
    ]));
    assert!(stdout.contains("step budgets: SQIL"), "{stdout}");
    assert!(
        stdout.contains("| SQIL (") && stdout.contains("| RAQ ("),
        "{stdout}"
    );
    assert!(table.with_extension("json").is_file() && table.with_extension("md").is_file());
    // SQIL runs are policies for `eval` too, with rollout GIFs.
    let eval_out = r.join("eval");
    ok(&watchlearn(&[
        "-q",
        "--config",
        s(&cfg),
        "eval",
        "--policy",
        s(&sqil),
        "--offsets",
        "0",
        "--trials",
        "2",
        "--gifs",
        "1",
        "--gif-camera",
        "front",
        "--out",
        s(&eval_out),
    ]));
    let gifs: Vec<String> = std::fs::read_dir(r.join("eval-gifs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    assert_eq!(gifs, vec!["0-sqil-0cm-trial0.gif"]);
    let gif = image::open(r.join("eval-gifs").join(&gifs[0])).unwrap();
    assert_eq!((gif.width(), gif.height()), (16, 16));
    // The same run acting with sampled actions, beside its mean action, in one table.
    let sampled = format!("sampled:{}", s(&sqil));
    let stdout = ok(&watchlearn(&[
        "-q",
        "--config",
        s(&cfg),
        "eval",
        "--policy",
        &sampled,
        "--policy",
        s(&sqil),
        "--offsets",
        "0",
        "--trials",
        "2",
    ]));
    assert!(
        stdout.contains("sampled actions") && stdout.lines().count() >= 4,
        "{stdout}"
    );
    let err = stderr_line(&watchlearn(&[
        "-q",
        "eval",
        "--policy",
        &format!("sampled:{}", s(&demos)),
        "--trials",
        "1",
    ]));
    assert!(
        err.contains("sampled: takes a `sqil train`/`raq train` run"),
        "{err}"
    );

    // A behaviour-cloning start: updates from the demonstrations before the first step; the
    // agent kept chosen by evaluation episodes (before the first step, then every 20 steps).
    let bc_cfg = r.join("online-bc.toml");
    let bc_config = CONFIG
        .replace("[sac]\n", "[sac]\nbc_weight = 1.0\n")
        .replace(
            "[online]\n",
            "[online]\npretrain_updates = 5\npretrain_lr = 1e-3\neval_every = 20\neval_episodes = 2\neval_offset_cm = 3.0\n",
        );
    std::fs::write(&bc_cfg, bc_config).unwrap();
    let pretrained = r.join("sqil-bc");
    ok(&watchlearn(&[
        "-q",
        "--config",
        s(&bc_cfg),
        "sqil",
        "train",
        "--demos",
        s(&demos),
        "--out",
        s(&pretrained),
        "--steps",
        "40",
        "--no-early-stop",
    ]));
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(pretrained.join("online.json")).unwrap())
            .unwrap();
    assert_eq!(run["online"]["pretrain_updates"], 5);
    assert_eq!(run["sac"]["bc_weight"], 1.0);
    // Episodes of 20 steps: evaluations at steps 0, 20 and 40, two episodes each.
    let evaluations = std::fs::read_to_string(pretrained.join("evaluations.csv")).unwrap();
    let at: Vec<&str> = evaluations
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(at, ["0", "20", "40"], "{evaluations}");
    assert!(
        evaluations.lines().skip(1).all(|l| l.contains(",2,")),
        "{evaluations}"
    );
    let kept = &run["best"];
    assert!(kept["evaluation_success_rate"].is_number(), "{run}");
    assert!(pretrained.join("best").is_dir());
    let table = ok(&watchlearn(&[
        "-q",
        "eval",
        "--policy",
        s(&pretrained),
        "--trials",
        "1",
        "--offsets",
        "0",
    ]));
    assert!(table.contains("kept by evaluation at step"), "{table}");
    let no_episodes = r.join("online-no-eval-episodes.toml");
    std::fs::write(
        &no_episodes,
        std::fs::read_to_string(&bc_cfg)
            .unwrap()
            .replace("eval_episodes = 2", "eval_episodes = 0"),
    )
    .unwrap();
    let err = stderr_line(&watchlearn(&[
        "-q",
        "--config",
        s(&no_episodes),
        "sqil",
        "train",
        "--demos",
        s(&demos),
        "--out",
        s(&r.join("sqil-no-eval")),
    ]));
    assert!(err.contains("eval_every needs eval_episodes"), "{err}");
    assert!(!r.join("sqil-no-eval").exists());
    let err = stderr_line(&watchlearn(&[
        "-q",
        "--config",
        s(&bc_cfg),
        "raq",
        "train",
        "--task",
        "place",
        "--size",
        "16",
        "--positives",
        "2",
        "--out",
        s(&r.join("raq-bc")),
        "--no-early-stop",
    ]));
    assert!(
        err.contains("pretrain_updates needs demonstrations"),
        "{err}"
    );
    assert!(
        !r.join("raq-bc").exists(),
        "a refused run left a folder behind"
    );

    let err = stderr_line(&watchlearn(&[
        "-q",
        "compare",
        "--run",
        s(&demos),
        "--trials",
        "1",
    ]));
    assert!(err.contains("no online.json"), "{err}");
    let err = stderr_line(&watchlearn(&[
        "-q",
        "sqil",
        "train",
        "--demos",
        s(&r.join("nowhere")),
        "--out",
        s(&r.join("x")),
    ]));
    assert!(err.contains("nowhere"), "{err}");
    let err = stderr_line(&watchlearn(&[
        "-q",
        "sqil",
        "train",
        "--demos",
        s(&demos),
        "--task",
        "pour",
        "--out",
        s(&r.join("y")),
    ]));
    assert!(err.contains("demonstrations are place episodes"), "{err}");
}
