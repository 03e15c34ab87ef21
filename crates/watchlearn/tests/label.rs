//! `watchlearn label` in a real browser (headless Chromium over WebDriver): the shipped
//! module's guesses are placed on frames of a person in a blue glove (a look it never saw);
//! on two frames three points are placed (dragged, or one marked not visible), each frame in
//! at most three interactions, and a held-out frame is corrected; the page is reloaded and
//! finds the labels kept, and the COCO files it wrote pass `data check`. A fine-tune on them
//! is packed as a new module version recording its labels, and the page opened on it gives
//! the held-out before / after.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{free_port, ok, s};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `watchlearn label` on `data` with the model `guesser` (`--model RUN` or `--module
/// NAME`), modules found in `module_path`, and the address it serves.
fn start_label(data: &Path, out: &Path, guesser: [&str; 2], module_path: &str) -> (Kill, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_watchlearn"));
    command
        .args([
            "-q",
            "--threads",
            "1",
            "label",
            s(data),
            guesser[0],
            guesser[1],
            "--out",
            s(out),
            "--propose",
            "2",
            "--held-out",
            "1",
            "--listen",
            "127.0.0.1:0",
        ])
        .env("WATCHLEARN_MODULE_PATH", module_path);
    let (child, base) = common::spawn_listening(&mut command, Duration::from_secs(120));
    (Kill(child), base)
}

fn get_json(base: &str, path: &str) -> serde_json::Value {
    let body = ureq::get(format!("{base}/{path}"))
        .call()
        .unwrap()
        .body_mut()
        .read_to_string()
        .unwrap();
    serde_json::from_str(&body).unwrap()
}

/// The wrist's mean error of the held-out check's row `role`.
fn wrist_error(check: &serde_json::Value, role: &str) -> f64 {
    let row = check["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["role"] == role)
        .unwrap_or_else(|| panic!("no {role} row: {check}"));
    assert_eq!(row["keypoints"][0]["count"], 1, "{check}");
    row["keypoints"][0]["mean_px"].as_f64().unwrap()
}

#[test]
fn labels_dragged_in_the_browser_are_kept_across_a_reload_and_check() {
    use fantoccini::actions::{InputSource, MOUSE_BUTTON_LEFT, MouseActions, PointerAction};
    use fantoccini::{ClientBuilder, Locator};
    if std::env::var("WATCHLEARN_SKIP_BROWSER").as_deref() == Ok("1") {
        eprintln!("SKIPPED the labelling page's test in Chromium: WATCHLEARN_SKIP_BROWSER=1");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let images = t.join("images");
    ok(&common::watchlearn(&[
        "-q",
        "--seed",
        "9500",
        "sim",
        "images",
        "--task",
        "place",
        "--count",
        "3",
        "--size",
        "64",
        "--appearance",
        "blue-glove",
        "--out",
        s(&images),
    ]));
    let out = t.join("labels.json");
    let shipped = repo().join("models");
    let (label, base) = start_label(
        &images.join("rgb"),
        &out,
        ["--model", s(&shipped.join("keypoints-small-64"))],
        s(&shipped),
    );
    let listed = get_json(&base, "api/frames");
    let frames = listed["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 6, "{listed}");
    // The three proposed frames come first, the last of them held out.
    for (n, frame) in frames.iter().enumerate() {
        assert_eq!(frame["proposed"], n < 3, "{listed}");
        assert_eq!(frame["held_out"], n == 2, "{listed}");
    }

    let port = free_port();
    let _driver = Kill(
        Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect(
                "chromedriver (Debian: chromium-driver; scripts/setup-service installs it; \
                 WATCHLEARN_SKIP_BROWSER=1 skips this test)",
            ),
    );
    let shots = Path::new(env!("CARGO_TARGET_TMPDIR")).join("label-page");
    std::fs::create_dir_all(&shots).unwrap();
    // The page shows a 64-pixel frame 512 pixels wide.
    let scale = 512.0 / 64.0;
    // Per frame: the points dragged (by how far, image pixels), the one marked not visible.
    let drags: [[Option<(f64, f64)>; 3]; 2] = [
        [Some((3.0, 2.0)), Some((-2.5, 1.5)), None],
        [Some((-4.0, -1.0)), Some((1.5, 2.5)), Some((-2.0, 2.0))],
    ];
    // The held-out frame: the wrist moved 3 right and 4 down, the rest kept as guessed.
    let held_out_drag = (3.0, 4.0);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let start = Instant::now();
        let mut capabilities = serde_json::Map::new();
        capabilities.insert(
            "goog:chromeOptions".into(),
            serde_json::json!({"args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                                        "--disable-dev-shm-usage", "--window-size=900,1300"]}),
        );
        let browser = loop {
            match ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
                .capabilities(capabilities.clone())
                .connect(&format!("http://127.0.0.1:{port}"))
                .await
            {
                Ok(c) => break c,
                Err(e) => {
                    assert!(
                        start.elapsed() < Duration::from_secs(60),
                        "chromedriver: {e}"
                    );
                    tokio::time::sleep(Duration::from_millis(250)).await;
                }
            }
        };
        let wait_for_text = |id: &'static str, want: String| {
            let browser = browser.clone();
            async move {
                let deadline = Instant::now() + Duration::from_secs(30);
                loop {
                    let text = browser
                        .find(Locator::Id(id))
                        .await
                        .unwrap()
                        .text()
                        .await
                        .unwrap();
                    if text.contains(&want) {
                        return text;
                    }
                    assert!(
                        Instant::now() < deadline,
                        "#{id}: {text:?}, waiting for {want:?}"
                    );
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        };
        let drag = |k: usize, (dx, dy): (f64, f64)| {
            let browser = browser.clone();
            async move {
                let point = browser.find(Locator::Id(&format!("p{k}"))).await.unwrap();
                let actions = MouseActions::new("mouse".into())
                    .then(PointerAction::MoveToElement {
                        element: point,
                        duration: None,
                        x: 0.0,
                        y: 0.0,
                    })
                    .then(PointerAction::Down {
                        button: MOUSE_BUTTON_LEFT,
                    })
                    .then(PointerAction::MoveBy {
                        duration: Some(Duration::from_millis(100)),
                        x: (dx * scale) as i64 as f64,
                        y: (dy * scale) as i64 as f64,
                    })
                    .then(PointerAction::Up {
                        button: MOUSE_BUTTON_LEFT,
                    });
                browser.perform_actions(actions).await.unwrap();
            }
        };
        browser.goto(&base).await.unwrap();
        for (n, frame_drags) in drags.iter().enumerate() {
            wait_for_text("position", format!("frame {} of 6", n + 1)).await;
            // Exactly three interactions place the frame's three points, and the page goes
            // on by itself. The index tip's marker is drawn over the thumb's, the thumb's
            // over the wrist's: where guesses coincide, the top one is moved (or hidden, which
            // lets the pointer through) first.
            let mut interactions = 0;
            for (k, placed) in frame_drags.iter().enumerate().rev() {
                match placed {
                    Some(offset) => drag(k, *offset).await,
                    None => browser
                        .find(Locator::Id(&format!("hidden-{k}")))
                        .await
                        .unwrap()
                        .click()
                        .await
                        .unwrap(),
                }
                interactions += 1;
                if k > 0 {
                    wait_for_text("interactions", format!("({interactions} interaction")).await;
                }
            }
            assert_eq!(interactions, 3);
        }
        // The held-out frame, reached with no further interaction: one drag and "keep and
        // next" (two interactions).
        wait_for_text("position", "frame 3 of 6: ".into()).await;
        wait_for_text("position", "held out".into()).await;
        drag(0, held_out_drag).await;
        wait_for_text("status", "1 held out".into()).await;
        browser
            .find(Locator::Id("next"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        wait_for_text("position", "frame 4 of 6".into()).await;
        // The check: the guessing model's error on the held-out frame (figures below).
        wait_for_text("check-status", "1 of 1 held-out frames labelled".into()).await;
        wait_for_text("check", "now: keypoints-small-64".into()).await;
        // Closed and opened again: it goes on at the first frame not labelled, all kept.
        browser.refresh().await.unwrap();
        let text = wait_for_text("position", "3 labelled".into()).await;
        assert!(text.starts_with("frame 4 of 6"), "{text}");
        browser
            .find(Locator::Id("prev"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        wait_for_text("position", "frame 3 of 6".into()).await;
        wait_for_text("check", "now: keypoints-small-64".into()).await;
        let shot = browser.screenshot().await.unwrap();
        std::fs::write(shots.join("label-page.png"), &shot).unwrap();
        let colours = {
            let image = image::load_from_memory(&shot).unwrap().to_rgb8();
            image
                .pixels()
                .map(|p| p.0)
                .collect::<std::collections::HashSet<_>>()
                .len()
        };
        assert!(colours > 50, "a blank page: {colours} colours");
        browser.close().await.unwrap();
    });

    // What the server kept is where the points were dragged to (one screen pixel is an
    // eighth of an image pixel), the hidden one hidden where it was guessed.
    let listed = get_json(&base, "api/frames");
    let frames = listed["frames"].as_array().unwrap();
    let expected = |g: f64, d: f64| (g + d).clamp(0.0, 64.0);
    for (n, frame) in frames[..2].iter().enumerate() {
        let label = frame["label"].as_array().expect("labelled");
        for (k, placed) in drags[n].iter().enumerate() {
            let guess = &frame["guess"][k];
            let (gx, gy) = (guess[0].as_f64().unwrap(), guess[1].as_f64().unwrap());
            let (dx, dy) = placed.unwrap_or((0.0, 0.0));
            let (x, y) = (
                label[k]["x"].as_f64().unwrap(),
                label[k]["y"].as_f64().unwrap(),
            );
            assert!(
                (x - expected(gx, dx)).abs() < 0.5 && (y - expected(gy, dy)).abs() < 0.5,
                "frame {n} point {k}: at ({x:.2}, {y:.2}), guessed ({gx:.2}, {gy:.2}) + ({dx}, {dy})"
            );
            assert_eq!(label[k]["visible"], placed.is_some(), "frame {n} point {k}");
        }
    }
    assert!(frames[2]["label"].is_array() && frames[3]["label"].is_null());
    // The held-out wrist is the drag's 5 px from the model's guess (to a screen pixel).
    let first_check = get_json(&base, "api/check");
    let guessed = wrist_error(&first_check, "now");
    assert!((guessed - 5.0).abs() < 0.15, "{first_check}");
    assert_eq!(
        first_check["rows"].as_array().unwrap().len(),
        1,
        "{first_check}"
    );
    let held_out = t.join("labels.held-out.json");
    let checked = ok(&common::watchlearn(&["data", "check", s(&out)]));
    assert!(
        checked.contains("COCO keypoints: 2 images, 2 annotations, 5 keypoints visible, 1 hidden"),
        "{checked}"
    );
    let checked = ok(&common::watchlearn(&["data", "check", s(&held_out)]));
    assert!(
        checked.contains("COCO keypoints: 1 images, 1 annotations, 3 keypoints visible, 0 hidden"),
        "{checked}"
    );
    drop(label);

    // Fine-tuned on the training labels (never the held-out ones), packed as a new version
    // of the shipped module, installed.
    let tuned = t.join("tuned");
    let trained = ok(&common::watchlearn(&[
        "-q",
        "keypoints",
        "train",
        "--data",
        s(&out),
        "--init-model",
        s(&shipped.join("keypoints-small-64")),
        "--epochs",
        "1",
        "--out",
        s(&tuned),
    ]));
    assert!(trained.contains("trained 1 epochs"), "{trained}");
    let modules = t.join("modules");
    let module_path = format!("{}:{}", modules.display(), shipped.display());
    let with_path = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_watchlearn"))
            .args(args)
            .env("WATCHLEARN_MODULE_PATH", &module_path)
            .output()
            .unwrap()
    };
    let archive = t.join("my-hand.tar.zst");
    let packed = ok(&with_path(&[
        "module",
        "pack",
        "keypoints-small-64",
        "--keypoints",
        s(&tuned),
        "--as",
        "my-hand",
        "--out",
        s(&archive),
    ]));
    assert!(
        packed.contains("module my-hand version 2") && packed.contains("on 2 labelled frames"),
        "{packed}"
    );
    ok(&with_path(&[
        "module",
        "install",
        s(&archive),
        "--into",
        s(&modules),
    ]));
    let shown = ok(&with_path(&["module", "show", "my-hand"]));
    let labels_sha = watchlearn_pipeline::stages::sha256_hex(&std::fs::read(&out).unwrap());
    for want in [
        "my-hand version 2".to_string(),
        "fine-tuned from: keypoints-small-64 version 1".into(),
        format!(
            "tuned on: {} (2 images, SHA-256 {labels_sha})",
            out.display()
        ),
        format!("held out: {} (1 images", held_out.display()),
    ] {
        assert!(shown.contains(&want), "{want:?} not in:\n{shown}");
    }
    ok(&with_path(&["module", "verify", "my-hand"]));

    // The page on the new module: the held-out frame kept its role and label, and the check
    // compares the two versions; the one it started from is where it was before the drag.
    let (_label, base) = start_label(
        &images.join("rgb"),
        &out,
        ["--module", "my-hand"],
        &module_path,
    );
    let listed = get_json(&base, "api/frames");
    assert_eq!(listed["model"], "my-hand version 2", "{listed}");
    assert_eq!(listed["before"], "keypoints-small-64 version 1", "{listed}");
    let held: Vec<_> = listed["frames"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["held_out"] == true && f["label"].is_array())
        .collect();
    assert_eq!(held.len(), 1, "{listed}");
    let check = get_json(&base, "api/check");
    assert_eq!(check["held_out_labelled"], 1, "{check}");
    let before = wrist_error(&check, "before");
    // (To float rounding: the frame went through the model in another batch.)
    assert!((before - guessed).abs() < 1e-3, "{check}");
    let now = wrist_error(&check, "now");
    assert!(now.is_finite() && (now - before).abs() > 1e-6, "{check}");
}
