//! The demonstration service end to end, as a user runs it: `watchlearn serve` on SQLite and a
//! local store (a fresh data folder), tokens made with `serve token create`, simulated human
//! placement demonstrations uploaded over HTTP — one written as a RealSense bag by the test
//! bag writer, two as image-folder archives (zip, tar) — and a job with all four steps. The
//! dataset it hands back passes `data check`; its report shows the evaluation. Bad input gets
//! its status and one line, and the server keeps serving.

#[path = "../../watchlearn-interop/tests/support/bag_writer.rs"]
mod bag_writer;
mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{free_port, ok, record_demos, s};
use watchlearn_data::{Episode, list_episodes};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `watchlearn serve` on a data folder, stopped when dropped.
struct Server {
    child: Child,
    base: String,
}

impl Server {
    fn start(data: &Path, extra: &[&str]) -> Self {
        Self::start_with(data, extra, &[])
    }

    fn start_with(data: &Path, extra: &[&str], envs: &[(String, String)]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_watchlearn"));
        command
            .args(serve_args(data, extra))
            .envs(envs.iter().cloned());
        Self::spawn(command)
    }

    /// The server in a mount namespace of its own (`unshare`: no privileges needed where user
    /// namespaces are allowed) with a tmpfs of the size given (KiB) over each folder: disks
    /// that fill. What it wrote there is under [`Server::view`].
    fn start_on_small_disks(data: &Path, disks: &[(&Path, u64)], extra: &[&str]) -> Self {
        let probe = Command::new("unshare")
            .args(["--user", "--map-root-user", "--mount", "true"])
            .status();
        assert!(
            probe.is_ok_and(|s| s.success()),
            "`unshare --user --map-root-user --mount true` fails here: this test needs user \
             namespaces (blocked by some container seccomp and AppArmor profiles) to mount a \
             small tmpfs; set WATCHLEARN_SKIP_FULL_DISK=1 to skip it"
        );
        let mut script = String::new();
        for (dir, kib) in disks {
            std::fs::create_dir_all(dir).unwrap();
            script += &format!(
                "mount -t tmpfs -o size={kib}k tmpfs '{}' && ",
                dir.display()
            );
        }
        script += "exec \"$@\"";
        let mut command = Command::new("unshare");
        command
            .args([
                "--user",
                "--map-root-user",
                "--mount",
                "sh",
                "-c",
                &script,
                "sh",
            ])
            .arg(env!("CARGO_BIN_EXE_watchlearn"))
            .args(serve_args(data, extra));
        Self::spawn(command)
    }

    /// `path` as the server sees it (inside its mount namespace, if it has one).
    fn view(&self, path: &Path) -> PathBuf {
        Path::new(&format!("/proc/{}/root", self.child.id())).join(path.strip_prefix("/").unwrap())
    }

    fn spawn(mut command: Command) -> Self {
        command.env("WATCHLEARN_MODULE_PATH", repo().join("models"));
        let (child, base) = common::spawn_listening(&mut command, Duration::from_secs(60));
        Self { child, base }
    }

    fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }
}

fn serve_args<'a>(data: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["-q", "serve", "--data", s(data), "--listen", "127.0.0.1:0"];
    args.extend_from_slice(extra);
    args
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn token(data: &Path, role: &str, name: &str) -> String {
    ok(&common::watchlearn(&[
        "-q",
        "serve",
        "--data",
        s(data),
        "token",
        "create",
        "--role",
        role,
        "--name",
        name,
    ]))
    .trim()
    .to_string()
}

/// A small HTTP client: statuses are answers, not errors.
struct Client {
    agent: ureq::Agent,
    base: String,
    token: String,
}

struct Reply {
    status: u16,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|_| {
            panic!(
                "HTTP {}: not JSON: {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    /// The one-line error of an error reply.
    fn error(&self) -> String {
        let e = self.json()["error"].as_str().unwrap().to_string();
        assert!(!e.contains('\n'), "{e}");
        e
    }
}

impl Client {
    fn new(base: &str, token: &str) -> Self {
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(120)))
            .build()
            .into();
        Self {
            agent,
            base: base.to_string(),
            token: token.to_string(),
        }
    }

    fn reply(r: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Reply {
        let mut r = r.expect("the server answers");
        let status = r.status().as_u16();
        let body = r
            .body_mut()
            .with_config()
            .limit(1 << 30)
            .read_to_vec()
            .unwrap();
        Reply { status, body }
    }

    fn get(&self, path: &str) -> Reply {
        Self::reply(
            self.agent
                .get(format!("{}{path}", self.base))
                .header("Authorization", format!("Bearer {}", self.token))
                .call(),
        )
    }

    fn post(&self, path: &str, content_type: &str, body: &[u8]) -> Reply {
        Self::reply(
            self.agent
                .post(format!("{}{path}", self.base))
                .header("Authorization", format!("Bearer {}", self.token))
                .header("Content-Type", content_type)
                .send(body),
        )
    }

    fn delete(&self, path: &str) -> Reply {
        Self::reply(
            self.agent
                .delete(format!("{}{path}", self.base))
                .header("Authorization", format!("Bearer {}", self.token))
                .call(),
        )
    }

    fn upload(&self, name: &str, bytes: &[u8]) -> Reply {
        self.post(
            &format!("/api/recordings?name={name}"),
            "application/octet-stream",
            bytes,
        )
    }

    fn post_json(&self, path: &str, value: &serde_json::Value) -> Reply {
        self.post(path, "application/json", value.to_string().as_bytes())
    }

    /// Polls the job until it has finished (bounded).
    fn wait_job(&self, id: &str, limit: Duration) -> serde_json::Value {
        let start = Instant::now();
        loop {
            let job = self.get(&format!("/api/jobs/{id}")).json();
            let state = job["state"].as_str().unwrap().to_string();
            if state == "succeeded" || state == "failed" {
                return job;
            }
            assert!(
                start.elapsed() < limit,
                "job {id} still {state} after {limit:?}: {job}"
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

/// The episode's `camera` stream as a RealSense v1 bag (colour rgb8, depth z16 in mm,
/// OpenCV-convention intrinsics), at the episode's frame times.
fn write_bag(episode: &Episode, camera: &str, path: &Path) {
    write_bag_with(episode, camera, path, None)
}

/// [`write_bag`], with frame `repeat` (if any) stamped as the frame before it: the bag still
/// imports, but its colour stamps no longer increase, which `data check` reports as an error.
fn write_bag_with(episode: &Episode, camera: &str, path: &Path, repeat: Option<usize>) {
    write_bag_frames(episode, camera, path, episode.len(), repeat)
}

/// The first `frames` frames of the episode's `camera` stream as a RealSense v1 bag, frame
/// `repeat` (if any) stamped as the frame before it.
fn write_bag_frames(
    episode: &Episode,
    camera: &str,
    path: &Path,
    frames: usize,
    repeat: Option<usize>,
) {
    use bag_writer::{realsense_frame, realsense_header};
    let meta = episode.meta.camera(camera).unwrap();
    let k = &meta.intrinsics;
    let (w, h) = (k.width, k.height);
    let mut m = realsense_header(w, h, [k.fx, k.fy, k.cx - 0.5, k.cy - 0.5]);
    let period_ns = (1e9 / episode.meta.fps) as u64;
    for t in 0..frames.min(episode.len()) {
        let frame = if repeat == Some(t) { t - 1 } else { t };
        let stamp = 1_000_000_000 + frame as u64 * period_ns;
        let rgb = episode.rgb(camera, t).unwrap().into_raw();
        let depth: Vec<u8> = episode
            .depth_mm(camera, t)
            .unwrap()
            .into_raw()
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        m.extend(realsense_frame(t as u32 + 1, stamp, w, h, &rgb, &depth));
    }
    bag_writer::write_bag(path, "lz4", &m, 16);
}

/// The episode's `camera` stream as an image folder (`import folder` layout) in `dir`.
fn write_folder(episode: &Episode, camera: &str, dir: &Path) {
    let meta = episode
        .meta
        .cameras
        .iter()
        .find(|c| c.name == camera)
        .unwrap();
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    for t in 0..episode.len() {
        episode
            .rgb(camera, t)
            .unwrap()
            .save(dir.join(format!("rgb/{t:06}.png")))
            .unwrap();
        episode
            .depth_mm(camera, t)
            .unwrap()
            .save(dir.join(format!("depth/{t:06}.png")))
            .unwrap();
    }
    let k = &meta.intrinsics;
    let intrinsics = serde_json::json!({
        "fx": k.fx, "fy": k.fy, "cx": k.cx - 0.5, "cy": k.cy - 0.5,
        "width": k.width, "height": k.height, "depth_scale": 0.001,
    });
    std::fs::write(dir.join("intrinsics.json"), intrinsics.to_string()).unwrap();
}

fn files_under(dir: &Path, rel: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir.join(rel)).unwrap() {
        let entry = entry.unwrap();
        let name = rel.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            files_under(dir, &name, out);
        } else {
            out.push(name);
        }
    }
}

fn zip_folder(dir: &Path, out: &Path) {
    let mut files = Vec::new();
    files_under(dir, Path::new(""), &mut files);
    files.sort();
    let mut z = zip::ZipWriter::new(std::fs::File::create(out).unwrap());
    let options = zip::write::SimpleFileOptions::default();
    for f in files {
        z.start_file(format!("recording/{}", f.display()), options)
            .unwrap();
        z.write_all(&std::fs::read(dir.join(&f)).unwrap()).unwrap();
    }
    z.finish().unwrap();
}

fn tar_folder(dir: &Path, out: &Path) {
    let mut b = tar::Builder::new(std::fs::File::create(out).unwrap());
    b.append_dir_all(".", dir).unwrap();
    b.finish().unwrap();
}

fn untar(bytes: &[u8], out: &Path) {
    tar::Archive::new(bytes).unpack(out).unwrap();
}

/// Three simulated human placement demonstrations: a bag, a zip and a tar of the side camera.
fn demonstrations(t: &Path) -> (Vec<(String, Vec<u8>)>, serde_json::Value) {
    let demos = t.join("demos");
    record_demos(&demos, "place", "human", 3, 64, &["--no-depth-noise"]);
    let episodes: Vec<Episode> = list_episodes(&demos)
        .unwrap()
        .iter()
        .map(|d| Episode::open(d).unwrap())
        .collect();
    let camera = "side";
    let pose = serde_json::to_value(
        episodes[0]
            .meta
            .cameras
            .iter()
            .find(|c| c.name == camera)
            .unwrap()
            .camera_to_world,
    )
    .unwrap();
    let bag = t.join("demo0.bag");
    write_bag(&episodes[0], camera, &bag);
    let folder1 = t.join("demo1");
    write_folder(&episodes[1], camera, &folder1);
    zip_folder(&folder1, &t.join("demo1.zip"));
    let folder2 = t.join("demo2");
    write_folder(&episodes[2], camera, &folder2);
    tar_folder(&folder2, &t.join("demo2.tar"));
    let files = ["demo0.bag", "demo1.zip", "demo2.tar"]
        .iter()
        .map(|n| (n.to_string(), std::fs::read(t.join(n)).unwrap()))
        .collect();
    (files, pose)
}

/// A job with all four steps on `ids`, the shipped modules, the side camera at `pose`.
fn job_request(ids: &[String], pose: &serde_json::Value) -> serde_json::Value {
    serde_json::json!({
        "recordings": ids,
        "task": "place",
        "modules": ["keypoints-small-64", "translate-place-64"],
        "steps": ["convert", "dataset", "train", "evaluate"],
        "camera": "side",
        "camera_pose": pose,
        "config": JOB_CONFIG,
    })
}

/// Each artefact's SHA-256 by name, as the job lists them.
fn artefact_hashes(job: &serde_json::Value) -> std::collections::BTreeMap<String, String> {
    job["artefacts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a["name"].as_str().unwrap().to_string(),
                a["sha256"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

const JOB_CONFIG: &str =
    "[runtime]\nthreads = 1\n[bc]\nepochs = 1\n[run]\ntrials = 2\noffsets_cm = [0.0, 3.0]\n";

/// Laid after [`JOB_CONFIG`] (its `[run]` table open): SQIL after BC, small.
const SQIL_CONFIG: &str = "sqil_steps = 40\nonline_image_size = 16\n[sac]\nhidden = 16\n\
    batch_size = 8\n[sac.encoder]\nfilters = 8\nfeature_dim = 8\n[online]\nrandom_steps = 20\n\
    updates_after = 20\nframe_stack = 2\nreplay_capacity = 500\n";

#[test]
fn recordings_at_a_realsense_s_own_frame_sizes_convert() {
    // A D435's default 848×480 and its 1280×720 (720 is no multiple of 32): a simulated
    // person's first 12 frames as RealSense bags, imported, tracked and translated.
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let data = t.join("service");
    let alice = token(&data, "uploader", "alice");
    let server = Server::start(&data, &["--workers", "1"]);
    let client = Client::new(&server.base, &alice);
    for (w, h) in [(848u32, 480u32), (1280, 720)] {
        let cfg = t.join(format!("cameras-{w}.toml"));
        std::fs::write(
            &cfg,
            format!("[cameras]\nviews = [\"side\"]\nwidth = {w}\n"),
        )
        .unwrap();
        let demos = t.join(format!("demos-{w}"));
        record_demos(&demos, "place", "human", 1, h, &["--config", s(&cfg)]);
        let episode = Episode::open(&demos.join("episode_0000")).unwrap();
        let pose =
            serde_json::to_value(episode.meta.camera("side").unwrap().camera_to_world).unwrap();
        let bag = t.join(format!("d435-{w}x{h}.bag"));
        write_bag_frames(&episode, "side", &bag, 12, None);
        let r = client.upload(&format!("d435-{w}x{h}.bag"), &std::fs::read(&bag).unwrap());
        assert_eq!(r.status, 201, "{}", r.text());
        let id = r.json()["id"].as_str().unwrap().to_string();
        let job = serde_json::json!({
            "recordings": [id], "task": "place", "camera": "side", "camera_pose": pose,
            "modules": ["keypoints-small-64", "translate-place-64"], "steps": ["convert"],
            "config": JOB_CONFIG,
        });
        let r = client.post_json("/api/jobs", &job);
        assert_eq!(r.status, 201, "{}", r.text());
        let done = client.wait_job(r.json()["id"].as_str().unwrap(), Duration::from_secs(600));
        assert_eq!(done["state"], "succeeded", "{w}×{h}: {done}");
    }
}

#[test]
fn a_job_on_uploaded_recordings_hands_back_a_checked_dataset_a_policy_and_a_report() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let data = t.join("service");
    let alice = token(&data, "uploader", "alice");
    let bob = token(&data, "uploader", "bob");
    let (files, pose) = demonstrations(t);
    let mut server = Server::start(&data, &["--workers", "1", "--lease-seconds", "6"]);
    let client = Client::new(&server.base, &alice);

    let mut ids = Vec::new();
    for (name, bytes) in &files {
        let r = client.upload(name, bytes);
        assert_eq!(r.status, 201, "{name}: {}", r.text());
        let rec = r.json();
        assert_eq!(rec["owner"], "alice");
        ids.push(rec["id"].as_str().unwrap().to_string());
    }
    // The same file again is the same recording.
    let again = client.upload("copy.bag", &files[0].1);
    assert_eq!(again.status, 200);
    assert_eq!(again.json()["id"], ids[0].as_str());
    assert_eq!(
        client
            .get("/api/recordings")
            .json()
            .as_array()
            .unwrap()
            .len(),
        3
    );
    let modules = client.get("/api/modules").json();
    assert!(
        modules
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m["name"] == "keypoints-small-64")
    );

    // This one trains SQIL too (a few steps of a small agent on 16² frames).
    let mut request = job_request(&ids, &pose);
    request["config"] = format!("{JOB_CONFIG}{SQIL_CONFIG}").into();
    request["sqil"] = true.into();
    let created = client.post_json("/api/jobs", &request);
    assert_eq!(created.status, 201, "{}", created.text());
    let id = created.json()["id"].as_str().unwrap().to_string();

    // Bob sees neither Alice's job nor her recordings.
    let bob_client = Client::new(&server.base, &bob);
    let hidden = bob_client.get(&format!("/api/jobs/{id}"));
    assert_eq!(hidden.status, 404);
    assert_eq!(hidden.error(), format!("job {id}: not found"));
    assert_eq!(
        bob_client
            .get(&format!("/api/recordings/{}", ids[0]))
            .status,
        404
    );
    assert!(
        bob_client
            .get("/api/jobs")
            .json()
            .as_array()
            .unwrap()
            .is_empty()
    );

    // While it runs: the labelling page over one of the recordings, for Alice alone.
    let labelling = format!("/label/{}/keypoints-small-64/", ids[0]);
    let page = client.get(&labelling);
    assert_eq!(page.status, 200, "{}", page.text());
    assert!(page.text().contains("Label keypoints"));
    let listed = client.get(&format!("{labelling}api/frames")).json();
    let frames = listed["frames"].as_array().unwrap();
    assert!(frames.len() > 10, "{listed}");
    assert_eq!(listed["model"], "keypoints-small-64 version 1", "{listed}");
    // The labels files by the names they are downloaded as, never a server path.
    assert_eq!(listed["out"], "labels.json", "{listed}");
    assert_eq!(listed["held_out_out"], "labels.held-out.json", "{listed}");
    let first = frames[0]["index"].as_u64().unwrap();
    let points = serde_json::json!([
        {"x": 10.0, "y": 12.0, "visible": true},
        {"x": 20.5, "y": 30.0, "visible": true},
        {"x": 40.0, "y": 8.0, "visible": false},
    ]);
    let saved = client
        .agent
        .put(format!("{}{labelling}api/labels/{first}", client.base))
        .header("Authorization", format!("Bearer {alice}"))
        .header("Content-Type", "application/json")
        .send(points.to_string().as_bytes());
    let saved = Client::reply(saved);
    assert_eq!(saved.status, 200, "{}", saved.text());
    let labels = client.get(&format!("{labelling}labels.json"));
    assert_eq!(labels.status, 200, "{}", labels.text());
    let coco: serde_json::Value = labels.json();
    assert_eq!(coco["images"].as_array().unwrap().len(), 1, "{coco}");
    let hidden = bob_client.get(&format!("{labelling}api/frames"));
    assert_eq!(hidden.status, 404);
    assert_eq!(hidden.error(), format!("recording {}: not found", ids[0]));
    let unknown = client.get(&format!("/label/{}/no-such-module/", ids[0]));
    assert_eq!(unknown.status, 404);
    assert_eq!(
        unknown.error(),
        "module no-such-module: not found (GET /api/modules lists them)"
    );
    let no_keypoints = client.get(&format!("/label/{}/segment-small-64/api/frames", ids[0]));
    assert_eq!(no_keypoints.status, 422);
    assert_eq!(
        no_keypoints.error(),
        "module segment-small-64: it has no keypoint model to guess with"
    );
    // The labels are Alice's on the recording, whichever module guesses: still there.
    let listed = client.get(&format!("{labelling}api/frames")).json();
    assert_eq!(listed["frames"][0]["label"], points, "{listed}");
    let bad = client.get("/label/rec-..%2F..%2Fetc/keypoints-small-64/api/frames");
    assert_eq!(bad.status, 404);

    let job = client.wait_job(&id, Duration::from_secs(900));
    assert_eq!(job["state"], "succeeded", "{job}");
    let stages: Vec<&str> = job["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(stages, ["convert", "dataset", "train", "evaluate"]);
    let log = client.get(&format!("/api/jobs/{id}/log")).json();
    let lines: Vec<&str> = log["lines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["line"].as_str().unwrap())
        .collect();
    eprintln!("job log:\n  {}", lines.join("\n  "));
    assert!(
        lines.iter().any(|l| l.starts_with("evaluate: finished")),
        "{lines:?}"
    );

    // The dataset comes back whole and passes data check.
    let dataset = client.get(&format!("/api/jobs/{id}/artefacts/dataset.tar"));
    assert_eq!(dataset.status, 200);
    let unpacked = t.join("dataset");
    untar(&dataset.body, &unpacked);
    let checked = ok(&common::watchlearn(&["data", "check", s(&unpacked)]));
    assert!(
        checked.contains("LeRobotDataset v3.0: 3 episodes"),
        "{checked}"
    );
    let policy = client.get(&format!("/api/jobs/{id}/artefacts/policy.tar"));
    assert_eq!(policy.status, 200);
    untar(&policy.body, &t.join("policy"));
    // The policy names its demonstrations beside it, not in this worker's work directory.
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(t.join("policy/bc/policy.json")).unwrap()).unwrap();
    assert_eq!(record["paths"], "run_folder", "{record}");
    assert_eq!(
        record["demos"],
        serde_json::json!(["../../demos"]),
        "{record}"
    );
    let online: serde_json::Value =
        serde_json::from_slice(&std::fs::read(t.join("policy/sqil/online.json")).unwrap()).unwrap();
    assert_eq!(
        online["demos"],
        serde_json::json!(["../../demos"]),
        "{online}"
    );

    let table = client.get(&format!("/api/jobs/{id}/artefacts/evaluation.md"));
    assert_eq!(table.status, 200);
    eprintln!("evaluation.md:\n{}", table.text());
    // The report shows the evaluation table.
    let report = client.get(&format!("/api/jobs/{id}/artefacts/report.html"));
    assert_eq!(report.status, 200);
    let html = report.text();
    assert!(html.contains("Evaluation in the simulator"), "{html}");
    assert!(html.contains("<table>") && html.contains("±0 cm"), "{html}");
    assert!(table.text().contains("SQIL"), "{}", table.text());
    assert!(html.contains("data:image/png;base64,"));

    // Events of a finished job: its progress, then the end.
    let events = client.get(&format!("/api/jobs/{id}/events")).text();
    assert!(
        events.contains("event: progress") && events.contains("event: end\ndata: succeeded"),
        "{events}"
    );
    assert!(server.alive());

    // A restart keeps every recording, job and artefact.
    drop(server);
    let server = Server::start(&data, &["--workers", "0"]);
    let client = Client::new(&server.base, &alice);
    assert_eq!(
        client
            .get("/api/recordings")
            .json()
            .as_array()
            .unwrap()
            .len(),
        3
    );
    let job = client.get(&format!("/api/jobs/{id}")).json();
    assert_eq!(job["state"], "succeeded");
    let again = client.get(&format!("/api/jobs/{id}/artefacts/dataset.tar"));
    assert_eq!(again.body, dataset.body);
    // The labels are in the store: with the work folder gone, the page finds them again.
    drop(server);
    std::fs::remove_dir_all(data.join("work/label")).unwrap();
    let server = Server::start(&data, &["--workers", "0"]);
    let client = Client::new(&server.base, &alice);
    let listed = client.get(&format!("{labelling}api/frames")).json();
    let kept = listed["frames"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["index"] == first)
        .unwrap();
    assert_eq!(kept["label"], points, "{listed}");
}

#[test]
fn bad_input_gets_its_status_and_one_line_and_the_server_keeps_serving() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let data = t.join("service");
    let alice = token(&data, "uploader", "alice");
    let admin = token(&data, "admin", "root");
    // A token's name becomes a folder's (the labelling page's): never "." or "..".
    for name in ["..", ".", ".hidden", "a/b"] {
        let refused = common::watchlearn(&[
            "-q",
            "serve",
            "--data",
            s(&data),
            "token",
            "create",
            "--role",
            "uploader",
            "--name",
            name,
        ]);
        assert!(!refused.status.success(), "{name}");
        let line = common::stderr_line(&refused);
        assert!(line.contains("starting with a letter or digit"), "{line}");
    }
    let mut server = Server::start(&data, &["--workers", "1", "--max-upload-mb", "1"]);
    let client = Client::new(&server.base, &alice);
    let spool = data.join("work/spool");
    let spool_is_empty = || std::fs::read_dir(&spool).unwrap().count() == 0;

    // No token, a wrong one: 401.
    let none = Client::new(&server.base, "");
    assert_eq!(none.get("/api/recordings").status, 401);
    let mut wrong = alice.clone();
    wrong.pop();
    wrong.push(if alice.ends_with('0') { '1' } else { '0' });
    let r = Client::new(&server.base, &wrong).get("/api/jobs");
    assert_eq!(r.status, 401);
    assert!(
        r.error().contains("a valid API token is needed"),
        "{}",
        r.error()
    );

    // A truncated bag: 422, naming the file, nothing kept.
    let bag = t.join("small.bag");
    let demos = t.join("demos");
    record_demos(&demos, "place", "human", 1, 16, &["--no-depth-noise"]);
    let episode = Episode::open(&list_episodes(&demos).unwrap()[0]).unwrap();
    write_bag(&episode, "front", &bag);
    let bytes = std::fs::read(&bag).unwrap();
    let whole = client.upload("small.bag", &bytes);
    assert_eq!(whole.status, 201, "{}", whole.text());
    let cut = client.upload("cut.bag", &bytes[..bytes.len() * 2 / 3]);
    assert_eq!(cut.status, 422, "{}", cut.text());
    assert!(cut.error().starts_with("cut.bag: "), "{}", cut.error());
    assert!(spool_is_empty());

    // A zip-slip archive: 422 naming the entry; nothing written outside (or inside).
    let evil = t.join("evil.zip");
    {
        let mut z = zip::ZipWriter::new(std::fs::File::create(&evil).unwrap());
        let options = zip::write::SimpleFileOptions::default();
        z.start_file("rgb/000000.png", options).unwrap();
        z.write_all(b"x").unwrap();
        z.start_file("../../../escaped.txt", options).unwrap();
        z.write_all(b"evil").unwrap();
        z.finish().unwrap();
    }
    let r = client.upload("evil.zip", &std::fs::read(&evil).unwrap());
    assert_eq!(r.status, 422, "{}", r.text());
    assert!(
        r.error()
            .contains("\"../../../escaped.txt\" refused: a '..' component"),
        "{}",
        r.error()
    );
    assert!(spool_is_empty());
    assert!(!data.join("escaped.txt").exists() && !t.join("escaped.txt").exists());

    // Not a recording at all: 422.
    let r = client.upload("notes.txt", b"hello");
    assert_eq!(r.status, 422);
    assert!(
        r.error().starts_with("notes.txt: not a recording"),
        "{}",
        r.error()
    );

    // Past the size limit: 413, nothing left on disk.
    let big = vec![7u8; (1 << 20) + 1];
    let r = client.upload("big.bag", &big);
    assert_eq!(r.status, 413, "{}", r.text());
    assert!(
        r.error().contains("limit of 1048576 bytes"),
        "{}",
        r.error()
    );
    assert!(spool_is_empty());

    // A job that cannot run: 422 with what is wrong; another user's recording: 404.
    let rec = whole.json()["id"].as_str().unwrap().to_string();
    let bad_job = serde_json::json!({
        "recordings": [rec], "task": "place", "modules": ["keypoints-small-64"],
        "steps": ["train"],
    });
    let r = client.post_json("/api/jobs", &bad_job);
    assert_eq!(r.status, 422);
    assert_eq!(r.error(), "steps: train needs convert in the same job");
    let bob = Client::new(&server.base, &token(&data, "uploader", "bob"));
    let mut theirs = bad_job.clone();
    theirs["steps"] = serde_json::json!(["convert"]);
    let r = bob.post_json("/api/jobs", &theirs);
    assert_eq!(r.status, 404);
    assert_eq!(r.error(), format!("recording {rec}: not found"));
    for path in [
        "/api/jobs/job-000000000000",
        "/api/jobs/..%2F..%2Fetc",
        "/api/recordings/x",
    ] {
        assert_eq!(bob.get(path).status, 404, "{path}");
    }

    // A recording that imports but fails data check fails its job with the check's message.
    let stuttering = t.join("stutter.bag");
    write_bag_with(&episode, "front", &stuttering, Some(3));
    let r = client.upload("stutter.bag", &std::fs::read(&stuttering).unwrap());
    assert_eq!(r.status, 201, "{}", r.text());
    let stutter = r.json()["id"].as_str().unwrap().to_string();
    let job = serde_json::json!({
        "recordings": [stutter], "task": "place",
        "modules": ["keypoints-small-64", "translate-place-64"], "steps": ["convert"],
        "config": JOB_CONFIG,
    });
    let r = client.post_json("/api/jobs", &job);
    assert_eq!(r.status, 201, "{}", r.text());
    let failed = client.wait_job(r.json()["id"].as_str().unwrap(), Duration::from_secs(300));
    assert_eq!(failed["state"], "failed", "{failed}");
    let error = failed["error"].as_str().unwrap();
    assert!(
        error.starts_with(&format!("recording {stutter}: data check found"))
            && error.contains("episode_0000/frames.jsonl: time_s does not increase at frame 3")
            && !error.contains("/work/")
            && !error.contains('\n'),
        "{error}"
    );
    assert!(failed["artefacts"].as_array().unwrap().is_empty());

    // Only an admin makes tokens; the admin sees everyone's recordings.
    let r = client.post_json(
        "/api/tokens",
        &serde_json::json!({"role": "admin", "name": "mallory"}),
    );
    assert_eq!(r.status, 403);
    let root = Client::new(&server.base, &admin);
    let made = root.post_json(
        "/api/tokens",
        &serde_json::json!({"role": "uploader", "name": "carol"}),
    );
    assert_eq!(made.status, 201, "{}", made.text());
    let carol = Client::new(&server.base, made.json()["token"].as_str().unwrap());
    assert_eq!(carol.get("/api/recordings").status, 200);
    assert_eq!(
        root.get("/api/recordings").json().as_array().unwrap().len(),
        2
    );
    // Tokens are listed (never their secrets) and revoked by an admin, over HTTP or on the
    // command line; a revoked one fails at once, though the server had verified it before.
    assert_eq!(client.get("/api/tokens").status, 403);
    let listed = root.get("/api/tokens").json();
    let carol_id = listed
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "carol")
        .expect("carol's token listed")["id"]
        .as_str()
        .unwrap()
        .to_string();
    assert!(!listed.to_string().contains("argon2"), "{listed}");
    assert_eq!(
        client.delete(&format!("/api/tokens/{carol_id}")).status,
        403
    );
    assert_eq!(root.delete(&format!("/api/tokens/{carol_id}")).status, 204);
    assert_eq!(carol.get("/api/recordings").status, 401);
    assert_eq!(
        root.delete(&format!("/api/tokens/{carol_id}")).error(),
        format!("token {carol_id}: not found")
    );
    let listed = ok(&common::watchlearn(&[
        "-q",
        "serve",
        "--data",
        s(&data),
        "token",
        "list",
    ]));
    assert!(
        listed.contains("root") && listed.contains("alice"),
        "{listed}"
    );
    assert!(!listed.contains("carol"), "{listed}");
    let bob_id = listed
        .lines()
        .find(|l| l.contains(" bob "))
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or_else(|| panic!("bob in {listed}"))
        .to_string();
    assert_eq!(bob.get("/api/recordings").status, 200);
    ok(&common::watchlearn(&[
        "-q",
        "serve",
        "--data",
        s(&data),
        "token",
        "revoke",
        &bob_id,
    ]));
    assert_eq!(bob.get("/api/recordings").status, 401);

    assert!(server.alive());
    let health = client.get("/api/health");
    assert_eq!(health.status, 200);
    assert_eq!(health.json()["recordings"], 2);
}

/// The scale-out backends `scripts/service-backends start` makes, or why the test cannot run.
/// PostgreSQL URL, S3 URL, and the AWS_* variables of the S3 endpoint.
type Backends = (String, String, Vec<(String, String)>);

fn scale_backends() -> Option<Backends> {
    match (
        std::env::var("WATCHLEARN_TEST_POSTGRES"),
        std::env::var("WATCHLEARN_TEST_S3"),
        std::env::var("WATCHLEARN_TEST_S3_ENDPOINT"),
    ) {
        (Ok(pg), Ok(s3), Ok(endpoint)) => {
            let aws = [
                ("AWS_ENDPOINT", endpoint.as_str()),
                ("AWS_ACCESS_KEY_ID", "test"),
                ("AWS_SECRET_ACCESS_KEY", "test"),
                ("AWS_REGION", "us-east-1"),
                ("AWS_ALLOW_HTTP", "true"),
            ];
            let aws = aws
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect();
            Some((pg, s3, aws))
        }
        _ if std::env::var("WATCHLEARN_SKIP_SERVICE_SCALE").as_deref() == Ok("1") => {
            eprintln!("SKIPPED the Postgres + S3 scale-out test: WATCHLEARN_SKIP_SERVICE_SCALE=1");
            None
        }
        _ => panic!(
            "WATCHLEARN_TEST_POSTGRES, WATCHLEARN_TEST_S3 and WATCHLEARN_TEST_S3_ENDPOINT are not set: run the suite with \
             scripts/test (it starts PostgreSQL and an S3 server through \
             scripts/service-backends), or set WATCHLEARN_SKIP_SERVICE_SCALE=1 to skip this test"
        ),
    }
}

fn worker(name: &str, data: &Path, pg: &str, s3: &str, aws: &[(String, String)]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_watchlearn"))
        .args([
            "-q",
            "worker",
            "--name",
            name,
            "--data",
            s(data),
            "--database",
            pg,
            "--store",
            s3,
            "--lease-seconds",
            "4",
        ])
        .env("WATCHLEARN_MODULE_PATH", repo().join("models"))
        .envs(aws.iter().map(|(k, v)| (k.as_str(), v.as_str())))
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("watchlearn worker starts")
}

#[test]
fn two_workers_on_postgres_and_s3_one_killed_mid_job_give_the_single_machine_outputs() {
    let Some((pg, s3_base, aws)) = scale_backends() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let (files, pose) = demonstrations(t);

    // The single-machine run: SQLite, a local store, the in-process worker.
    let single = t.join("single");
    let alice = token(&single, "uploader", "alice");
    let reference = {
        let server = Server::start(&single, &["--workers", "1"]);
        let client = Client::new(&server.base, &alice);
        let ids: Vec<String> = files
            .iter()
            .map(|(n, b)| {
                client.upload(n, b).json()["id"]
                    .as_str()
                    .unwrap()
                    .to_string()
            })
            .collect();
        let id = client
            .post_json("/api/jobs", &job_request(&ids, &pose))
            .json()["id"]
            .as_str()
            .unwrap()
            .to_string();
        let job = client.wait_job(&id, Duration::from_secs(600));
        assert_eq!(job["state"], "succeeded", "{job}");
        artefact_hashes(&job)
    };

    // Many machines: PostgreSQL, S3, a server without workers and two worker processes.
    let s3 = format!("{s3_base}/run-{}", std::process::id());
    let shared = t.join("server");
    let backing = ["--database", pg.as_str(), "--store", s3.as_str()];
    let alice = ok(&common::watchlearn(
        &[
            &["-q", "serve", "--data", s(&shared)][..],
            &backing,
            // A name of this run's own: the database may outlive one run (a developer's
            // backends), and its recordings must be this run's, in this run's store prefix.
            &[
                "token",
                "create",
                "--role",
                "uploader",
                "--name",
                &format!("alice-{}", std::process::id()),
            ],
        ]
        .concat(),
    ))
    .trim()
    .to_string();
    let server = Server::start_with(&shared, &[&["--workers", "0"][..], &backing].concat(), &aws);
    let client = Client::new(&server.base, &alice);
    let ids: Vec<String> = files
        .iter()
        .map(|(n, b)| {
            let r = client.upload(n, b);
            assert_eq!(r.status, 201, "{}", r.text());
            r.json()["id"].as_str().unwrap().to_string()
        })
        .collect();
    let jobs: Vec<String> = (0..2)
        .map(|_| {
            let r = client.post_json("/api/jobs", &job_request(&ids, &pose));
            assert_eq!(r.status, 201, "{}", r.text());
            r.json()["id"].as_str().unwrap().to_string()
        })
        .collect();
    let mut workers: std::collections::BTreeMap<String, Child> = ["w1", "w2"]
        .iter()
        .map(|n| (n.to_string(), worker(n, &t.join(n), &pg, &s3, &aws)))
        .collect();

    // Kill the worker of the first job once its first stage is in the store.
    let start = Instant::now();
    let killed = loop {
        let job = client.get(&format!("/api/jobs/{}", jobs[0])).json();
        if job["state"] == "running" && !job["stages"].as_array().unwrap().is_empty() {
            let holder = job["worker"].as_str().unwrap().to_string();
            let mut child = workers.remove(&holder).expect("one of ours holds it");
            child.kill().unwrap(); // SIGKILL
            child.wait().unwrap();
            break holder;
        }
        assert!(
            job["state"] != "succeeded" && job["state"] != "failed",
            "the job ended before it could be killed: {job}"
        );
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "job never ran: {job}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    for id in &jobs {
        let job = client.wait_job(id, Duration::from_secs(900));
        assert_eq!(job["state"], "succeeded", "{job}");
        let hashes = artefact_hashes(&job);
        // The dataset, the policy and the evaluation are the same bytes as on one machine,
        // though each worker trained in its own work directory; the report names its job.
        for name in ["dataset.tar", "policy.tar", "evaluation.md"] {
            assert_eq!(hashes[name], reference[name], "job {id}: {name} differs");
        }
    }
    let first = client.get(&format!("/api/jobs/{}", jobs[0])).json();
    assert_eq!(first["attempts"], 2, "{first}");
    assert_ne!(first["worker"].as_str().unwrap(), killed);
    let log = client.get(&format!("/api/jobs/{}/log", jobs[0])).json();
    let lines: Vec<&str> = log["lines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["line"].as_str().unwrap())
        .collect();
    eprintln!(
        "killed {killed}; log of the resumed job:\n  {}",
        lines.join("\n  ")
    );
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("convert: restored from the store")),
        "{lines:?}"
    );
    // Each stage finished once: one record per stage.
    let stages: Vec<&str> = first["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(stages, ["convert", "dataset", "train", "evaluate"]);
    for (_, mut w) in workers {
        let _ = w.kill();
        let _ = w.wait();
    }
}

/// Whether a screenshot shows something: many colours, not one flat fill.
fn distinct_colours(png: &[u8]) -> usize {
    let image = image::load_from_memory(png).unwrap().to_rgb8();
    let mut seen = std::collections::HashSet::new();
    for p in image.pixels() {
        seen.insert(p.0);
    }
    seen.len()
}

#[test]
fn the_page_uploads_runs_a_job_and_shows_its_report_in_a_real_browser() {
    use fantoccini::{ClientBuilder, Locator};
    if std::env::var("WATCHLEARN_SKIP_BROWSER").as_deref() == Ok("1") {
        eprintln!("SKIPPED the page's test in Chromium: WATCHLEARN_SKIP_BROWSER=1");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let data = t.join("service");
    let alice = token(&data, "uploader", "alice");
    let (files, pose) = demonstrations(t);
    let server = Server::start(&data, &["--workers", "1"]);
    let port = free_port();
    let mut driver = Command::new("chromedriver")
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect(
            "chromedriver (Debian: chromium-driver; scripts/setup-service installs it; \
             WATCHLEARN_SKIP_BROWSER=1 skips this test)",
        );
    struct Kill<'a>(&'a mut Child);
    impl Drop for Kill<'_> {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let _driver = Kill(&mut driver);
    let shots = Path::new(env!("CARGO_TARGET_TMPDIR")).join("service-page");
    std::fs::create_dir_all(&shots).unwrap();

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
                                        "--disable-dev-shm-usage", "--window-size=1200,1400"]}),
        );
        let webdriver = format!("http://127.0.0.1:{port}");
        let browser = loop {
            match ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
                .capabilities(capabilities.clone())
                .connect(&webdriver)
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
        let wait = |secs| {
            browser
                .wait()
                .at_most(Duration::from_secs(secs))
                .every(Duration::from_millis(200))
        };
        browser.goto(&server.base).await.unwrap();
        browser
            .find(Locator::Id("token"))
            .await
            .unwrap()
            .send_keys(&alice)
            .await
            .unwrap();
        browser
            .find(Locator::Id("login"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        wait(30).for_element(Locator::Id("upload")).await.unwrap();

        for (name, _) in &files {
            let path = t.join(name);
            browser
                .find(Locator::Id("file"))
                .await
                .unwrap()
                .send_keys(s(&path))
                .await
                .unwrap();
            browser
                .find(Locator::Id("upload"))
                .await
                .unwrap()
                .click()
                .await
                .unwrap();
            let deadline = Instant::now() + Duration::from_secs(120);
            loop {
                let status = browser
                    .find(Locator::Id("upload-status"))
                    .await
                    .unwrap()
                    .text()
                    .await
                    .unwrap();
                if status.starts_with("uploaded rec-") {
                    break;
                }
                assert!(
                    Instant::now() < deadline && !status.contains("error"),
                    "{name}: upload status {status:?}"
                );
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
        let picks = browser
            .find_all(Locator::Css("#recordings .pick"))
            .await
            .unwrap();
        assert_eq!(picks.len(), 3);

        let camera = browser.find(Locator::Id("camera")).await.unwrap();
        camera.clear().await.unwrap();
        camera.send_keys("side").await.unwrap();
        browser
            .find(Locator::Id("camera-pose"))
            .await
            .unwrap()
            .send_keys(&pose.to_string())
            .await
            .unwrap();
        browser
            .find(Locator::Css("details summary"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        browser
            .find(Locator::Id("config"))
            .await
            .unwrap()
            .send_keys(JOB_CONFIG)
            .await
            .unwrap();
        browser
            .find(Locator::Id("create-job"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(600);
        loop {
            let state = match browser.find(Locator::Css("#jobs tbody .state")).await {
                Ok(e) => e.text().await.unwrap(),
                Err(_) => String::new(),
            };
            if state == "succeeded" {
                break;
            }
            let status = browser
                .find(Locator::Id("job-status"))
                .await
                .unwrap()
                .text()
                .await
                .unwrap();
            assert!(
                state != "failed" && Instant::now() < deadline,
                "job {state:?} ({status})"
            );
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        let page = browser.screenshot().await.unwrap();
        std::fs::write(shots.join("page.png"), &page).unwrap();

        let report = wait(30)
            .for_element(Locator::LinkText("report.html"))
            .await
            .unwrap();
        report.click().await.unwrap();
        wait(30)
            .for_element(Locator::XPath("//h2[text()='Evaluation in the simulator']"))
            .await
            .unwrap();
        let shot = browser.screenshot().await.unwrap();
        std::fs::write(shots.join("report.png"), &shot).unwrap();
        let colours = distinct_colours(&shot);
        eprintln!(
            "screenshots in {} ({} colours in the report's)",
            shots.display(),
            colours
        );
        assert!(
            colours > 50,
            "the report's screenshot looks blank: {colours} colours"
        );
        // The labelling page of a recording, from its row (logged in by the same cookie).
        browser.goto(&server.base).await.unwrap();
        wait(30)
            .for_element(Locator::Css("#recordings a.label"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let text = browser
                .find(Locator::Id("position"))
                .await
                .unwrap()
                .text()
                .await
                .unwrap();
            if text.starts_with("frame 1 of ") && text.contains("(proposed)") {
                break;
            }
            let status = browser
                .find(Locator::Id("status"))
                .await
                .unwrap()
                .text()
                .await
                .unwrap();
            assert!(
                Instant::now() < deadline,
                "the labelling page: {text:?} ({status})"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        assert!(
            browser
                .current_url()
                .await
                .unwrap()
                .path()
                .starts_with("/label/rec-")
        );
        let shot = browser.screenshot().await.unwrap();
        std::fs::write(shots.join("label.png"), &shot).unwrap();
        assert!(
            distinct_colours(&shot) > 50,
            "the labelling page looks blank"
        );
        browser.close().await.unwrap();
    });
}

/// Every file under `dir` (relative), none of them a store's staging file (`name#N`).
fn whole_files(dir: &Path) -> Vec<String> {
    let mut files = Vec::new();
    files_under(dir, Path::new(""), &mut files);
    let mut names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    names.sort();
    for name in &names {
        assert!(!name.contains('#'), "a staging file was left: {name}");
    }
    names
}

/// A 507 for `name`: one line saying nothing was kept.
fn assert_not_stored(reply: &Reply, name: &str) {
    assert_eq!(reply.status, 507, "{}", reply.text());
    assert_eq!(
        reply.error(),
        format!("{name}: not stored: the server's storage is full (nothing was kept)")
    );
}

/// Makes the job and waits for it to fail on a full disk: one line naming no path of the
/// server's `data` folder, no stage and no artefact listed.
fn job_fails_out_of_disk_space(
    client: &Client,
    request: &serde_json::Value,
    data: &Path,
    what: &str,
) {
    let id = client.post_json("/api/jobs", request).json()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let job = client.wait_job(&id, Duration::from_secs(600));
    eprintln!("{what}: {}", job["error"]);
    assert_eq!(job["state"], "failed", "{job}");
    let error = job["error"].as_str().unwrap();
    assert!(error.starts_with("out of disk space: "), "{error}");
    assert!(error.contains("No space left on device"), "{error}");
    assert!(
        !error.contains(s(data)),
        "names the server's own paths: {error}"
    );
    assert_eq!(job["artefacts"], serde_json::json!([]), "{job}");
    assert_eq!(job["stages"], serde_json::json!([]), "{job}");
}

/// A tmpfs's size for `bytes` of files, each rounded up to whole 4 KiB pages, in KiB.
fn kib_for(files: &[&[u8]]) -> u64 {
    files
        .iter()
        .map(|f| (f.len() as u64).div_ceil(4096) * 4)
        .sum()
}

#[test]
fn a_full_disk_fails_the_upload_or_the_job_on_one_line_and_lists_nothing_half_written() {
    if std::env::var("WATCHLEARN_SKIP_FULL_DISK").as_deref() == Ok("1") {
        eprintln!("SKIPPED the full-disk test: WATCHLEARN_SKIP_FULL_DISK=1");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let (files, pose) = demonstrations(t);
    let sizes: Vec<usize> = files.iter().map(|(_, b)| b.len()).collect();
    eprintln!("recordings of {sizes:?} bytes");
    let margin_kib = 16;
    assert!(
        sizes[2] as u64 > margin_kib * 1024,
        "the third recording must not fit in the margin"
    );

    // The store fills: room for two recordings and a little, not for the third or a stage.
    let data = t.join("store-full");
    let alice = token(&data, "uploader", "alice");
    let store = data.join("store");
    let room = kib_for(&[&files[0].1, &files[1].1]) + margin_kib;
    let mut server = Server::start_on_small_disks(&data, &[(&store, room)], &["--workers", "1"]);
    let client = Client::new(&server.base, &alice);
    let ids: Vec<String> = files[..2]
        .iter()
        .map(|(name, bytes)| {
            let r = client.upload(name, bytes);
            assert_eq!(r.status, 201, "{name}: {}", r.text());
            r.json()["id"].as_str().unwrap().to_string()
        })
        .collect();
    let refused = client.upload(&files[2].0, &files[2].1);
    assert_not_stored(&refused, &files[2].0);
    assert_eq!(
        client
            .get("/api/recordings")
            .json()
            .as_array()
            .unwrap()
            .len(),
        2
    );
    job_fails_out_of_disk_space(&client, &job_request(&ids, &pose), &data, "store full");
    // The store holds the two recordings, whole, and nothing of the job.
    let kept = whole_files(&server.view(&store));
    assert_eq!(kept.len(), 2, "{kept:?}");
    assert!(
        kept.iter().all(|f| f.starts_with("recordings/")),
        "{kept:?}"
    );
    assert!(server.alive());
    assert_eq!(client.get("/api/health").status, 200);
    drop(server);

    // The spool fills: room for an upload, not for the import that checks it.
    let data = t.join("spool-full");
    let alice = token(&data, "uploader", "alice");
    let work = data.join("work");
    let mut server = Server::start_on_small_disks(
        &data,
        &[(&work, kib_for(&[&files[0].1]) + margin_kib)],
        &["--workers", "1"],
    );
    let client = Client::new(&server.base, &alice);
    let refused = client.upload(&files[0].0, &files[0].1);
    assert_not_stored(&refused, &files[0].0);
    assert_eq!(whole_files(&server.view(&work)), Vec::<String>::new());
    assert!(whole_files(&data.join("store")).is_empty());
    assert!(server.alive());
    drop(server);

    // The workers' disk fills: the uploads are kept, the job's work does not fit.
    let data = t.join("work-full");
    let alice = token(&data, "uploader", "alice");
    let jobs = data.join("work/jobs");
    let mut server =
        Server::start_on_small_disks(&data, &[(&jobs, margin_kib * 16)], &["--workers", "1"]);
    let client = Client::new(&server.base, &alice);
    let ids: Vec<String> = files
        .iter()
        .map(|(name, bytes)| {
            let r = client.upload(name, bytes);
            assert_eq!(r.status, 201, "{name}: {}", r.text());
            r.json()["id"].as_str().unwrap().to_string()
        })
        .collect();
    job_fails_out_of_disk_space(&client, &job_request(&ids, &pose), &data, "work disk full");
    let kept = whole_files(&data.join("store"));
    assert_eq!(kept.len(), 3, "{kept:?}");
    assert!(
        kept.iter().all(|f| f.starts_with("recordings/")),
        "{kept:?}"
    );
    // The failed job's work directory is gone, so the disk is free for the next one.
    assert_eq!(whole_files(&server.view(&jobs)), Vec::<String>::new());
    assert!(server.alive());
    assert_eq!(client.get("/api/health").status, 200);
}
