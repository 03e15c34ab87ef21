//! `watchlearn label` in a real browser (headless Chromium over WebDriver): the shipped
//! module's guesses are placed on frames of a person in a blue glove (a look it never saw),
//! three points are dragged on each of two frames and one marked not visible, the page is
//! reloaded and finds the labels kept, and the COCO file it wrote passes `data check`.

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

/// `watchlearn label` on `data`, and the address it serves.
fn start_label(data: &Path, out: &Path) -> (Kill, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_watchlearn"));
    command.args([
        "-q",
        "--threads",
        "1",
        "label",
        s(data),
        "--model",
        s(&repo().join("models/keypoints-small-64")),
        "--out",
        s(out),
        "--propose",
        "2",
        "--listen",
        "127.0.0.1:0",
    ]);
    let (child, base) = common::spawn_listening(&mut command, Duration::from_secs(120));
    (Kill(child), base)
}

fn frames_json(base: &str) -> serde_json::Value {
    let body = ureq::get(format!("{base}/api/frames"))
        .call()
        .unwrap()
        .body_mut()
        .read_to_string()
        .unwrap();
    serde_json::from_str(&body).unwrap()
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
    let (_label, base) = start_label(&images.join("rgb"), &out);
    let listed = frames_json(&base);
    let frames = listed["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 6, "{listed}");
    // The two proposed frames come first.
    assert!(frames[0]["proposed"] == true && frames[1]["proposed"] == true);
    assert!(frames[2]["proposed"] == false);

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
    let drags: [[(f64, f64); 3]; 2] = [
        [(3.0, 2.0), (-2.5, 1.5), (2.0, -3.0)],
        [(-4.0, -1.0), (1.5, 2.5), (-2.0, 2.0)],
    ];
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
                                        "--disable-dev-shm-usage", "--window-size=900,1000"]}),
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
        browser.goto(&base).await.unwrap();
        for (n, frame_drags) in drags.iter().enumerate() {
            wait_for_text("position", format!("frame {} of 6", n + 1)).await;
            // The index tip's marker is drawn over the thumb's, the thumb's over the wrist's:
            // where guesses coincide, the top one is grabbed first and moved off the next.
            for (k, (dx, dy)) in frame_drags.iter().enumerate().rev() {
                let point = browser.find(Locator::Id(&format!("p{k}"))).await.unwrap();
                let drag = MouseActions::new("mouse".into())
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
                browser.perform_actions(drag).await.unwrap();
                wait_for_text("status", "saved (".into()).await;
            }
            if n == 0 {
                // The index tip of the first frame is hidden.
                browser
                    .find(Locator::Id("hidden-2"))
                    .await
                    .unwrap()
                    .click()
                    .await
                    .unwrap();
            }
            browser
                .find(Locator::Id("next"))
                .await
                .unwrap()
                .click()
                .await
                .unwrap();
        }
        wait_for_text("position", "frame 3 of 6".into()).await;
        // Closed and opened again: it goes on at the first frame not labelled, both kept.
        browser.refresh().await.unwrap();
        let text = wait_for_text("position", "2 labelled".into()).await;
        assert!(text.starts_with("frame 3 of 6"), "{text}");
        browser
            .find(Locator::Id("prev"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        wait_for_text("position", "frame 2 of 6".into()).await;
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
    // eighth of an image pixel), the hidden one hidden.
    let listed = frames_json(&base);
    for (n, frame) in listed["frames"].as_array().unwrap()[..2].iter().enumerate() {
        let label = frame["label"].as_array().expect("labelled");
        for (k, (dx, dy)) in drags[n].iter().enumerate() {
            let guess = &frame["guess"][k];
            let (gx, gy) = (guess[0].as_f64().unwrap(), guess[1].as_f64().unwrap());
            let expected = |g: f64, d: f64| (g + d).clamp(0.0, 64.0);
            let (x, y) = (
                label[k]["x"].as_f64().unwrap(),
                label[k]["y"].as_f64().unwrap(),
            );
            assert!(
                (x - expected(gx, *dx)).abs() < 0.5 && (y - expected(gy, *dy)).abs() < 0.5,
                "frame {n} point {k}: at ({x:.2}, {y:.2}), guessed ({gx:.2}, {gy:.2}) + ({dx}, {dy})"
            );
            assert_eq!(
                label[k]["visible"],
                !(n == 0 && k == 2),
                "frame {n} point {k}"
            );
        }
    }
    assert!(listed["frames"][2]["label"].is_null());
    let checked = ok(&common::watchlearn(&["data", "check", s(&out)]));
    assert!(
        checked.contains("COCO keypoints: 2 images, 2 annotations, 5 keypoints visible, 1 hidden"),
        "{checked}"
    );
    // And it trains a model (the fine-tune the labels are for).
    let tuned = t.join("tuned");
    let trained = ok(&common::watchlearn(&[
        "-q",
        "keypoints",
        "train",
        "--data",
        s(&out),
        "--init-model",
        s(&repo().join("models/keypoints-small-64")),
        "--epochs",
        "1",
        "--out",
        s(&tuned),
    ]));
    assert!(trained.contains("trained 1 epochs"), "{trained}");
}
