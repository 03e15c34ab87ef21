//! `watchlearn bench serve`: the service under load on loopback. A server (SQLite, a local
//! store, no workers: the API alone) in this process; `clients` threads, each uploading
//! small recordings of its own (an image-folder tar, distinct bytes each time, checked by the
//! server's import probe like any upload) and polling their status, for `seconds`. Reports
//! request latencies (p50, p99) and uploads/s, and checks that every upload is accounted for:
//! each one answered 201 is listed by the server with the SHA-256 the client sent.

use std::collections::BTreeMap;
use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::Context;
use sha2::Digest;

/// A small recording: an image folder of `frames` 16×12 frames as a tar, its pixels seeded.
fn recording(seed: u64, frames: usize) -> anyhow::Result<Vec<u8>> {
    let (w, h) = (16u32, 12u32);
    let mut builder = tar::Builder::new(Vec::new());
    let mut add = |name: String, bytes: &[u8]| -> anyhow::Result<()> {
        let mut header = tar::Header::new_gnu();
        header.set_size(bytes.len() as u64);
        header.set_mode(0o644);
        header.set_mtime(0);
        header.set_entry_type(tar::EntryType::Regular);
        builder.append_data(&mut header, name, bytes)?;
        Ok(())
    };
    let png = |image: image::DynamicImage| -> anyhow::Result<Vec<u8>> {
        let mut out = Vec::new();
        image.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
        Ok(out)
    };
    for t in 0..frames {
        let rgb = image::RgbImage::from_fn(w, h, |x, y| {
            let v = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add((t as u64) << 16 | u64::from(x) << 8 | u64::from(y));
            image::Rgb([(v >> 56) as u8, (v >> 48) as u8, (v >> 40) as u8])
        });
        let depth: image::ImageBuffer<image::Luma<u16>, Vec<u16>> =
            image::ImageBuffer::from_fn(w, h, |x, _| image::Luma([800 + x as u16]));
        add(format!("rgb/{t:06}.png"), &png(rgb.into())?)?;
        add(format!("depth/{t:06}.png"), &png(depth.into())?)?;
    }
    let intrinsics = serde_json::json!({
        "fx": 12.0, "fy": 12.0, "cx": 7.5, "cy": 5.5, "width": w, "height": h, "depth_scale": 0.001,
    });
    add("intrinsics.json".into(), intrinsics.to_string().as_bytes())?;
    Ok(builder.into_inner()?)
}

#[derive(Default)]
struct ClientLog {
    upload_ms: Vec<f64>,
    poll_ms: Vec<f64>,
    /// (recording id, SHA-256 sent) of each upload answered 201.
    uploaded: Vec<(String, String)>,
    failures: Vec<String>,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

pub fn serve(clients: usize, seconds: u64, frames: usize, json: bool) -> anyhow::Result<()> {
    anyhow::ensure!(
        clients >= 1 && seconds >= 1,
        "need at least one client and one second"
    );
    let dir = tempfile::tempdir()?;
    let backing = watchlearn_service::Backing::local(dir.path());
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let token = runtime.block_on(watchlearn_service::create_token(
        &backing,
        watchlearn_service::auth::Role::Uploader,
        "bench",
    ))?;
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    let addr = listener.local_addr()?;
    drop(listener);
    let options = watchlearn_service::ServeOptions {
        backing,
        listen: addr,
        max_upload_bytes: 64 << 20,
        workers: 0,
        worker: watchlearn_service::worker::WorkerOptions::new("bench".into()),
        module_path: Vec::new(),
        device: None,
        announce: false,
    };
    let server = runtime.spawn(watchlearn_service::serve(options));
    let base = format!("http://{addr}");
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(60)))
        .build()
        .into();
    let started = Instant::now();
    while agent.get(format!("{base}/api/health")).call().is_err() {
        anyhow::ensure!(
            started.elapsed() < Duration::from_secs(30),
            "the server did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let auth = format!("Bearer {token}");
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let begin = Instant::now();
    let logs: Vec<ClientLog> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..clients)
            .map(|c| {
                let (agent, base, auth) = (agent.clone(), base.clone(), auth.clone());
                scope.spawn(move || {
                    let mut log = ClientLog::default();
                    let mut n = 0u64;
                    while Instant::now() < deadline {
                        let seed = (c as u64) << 32 | n;
                        n += 1;
                        let bytes = match recording(seed, frames) {
                            Ok(b) => b,
                            Err(e) => {
                                log.failures.push(format!("making a recording: {e:#}"));
                                break;
                            }
                        };
                        let sha = format!("{:x}", sha2::Sha256::digest(&bytes));
                        let t0 = Instant::now();
                        let reply = agent
                            .post(format!("{base}/api/recordings?name=bench-{c}-{n}.tar"))
                            .header("Authorization", &auth)
                            .send(&bytes[..]);
                        log.upload_ms.push(t0.elapsed().as_secs_f64() * 1e3);
                        let id = match reply {
                            Ok(mut r) if r.status().as_u16() == 201 => {
                                let body: serde_json::Value =
                                    r.body_mut().read_json().unwrap_or_default();
                                body["id"].as_str().unwrap_or_default().to_string()
                            }
                            Ok(mut r) => {
                                let status = r.status().as_u16();
                                let text = r.body_mut().read_to_string().unwrap_or_default();
                                log.failures.push(format!("upload: HTTP {status}: {text}"));
                                continue;
                            }
                            Err(e) => {
                                log.failures.push(format!("upload: {e}"));
                                continue;
                            }
                        };
                        log.uploaded.push((id.clone(), sha));
                        // Status polls between uploads, as a client following its work does.
                        for path in [format!("/api/recordings/{id}"), "/api/jobs".to_string()] {
                            let t0 = Instant::now();
                            match agent
                                .get(format!("{base}{path}"))
                                .header("Authorization", &auth)
                                .call()
                            {
                                Ok(mut r) if r.status().as_u16() == 200 => {
                                    let _ = r.body_mut().read_to_vec();
                                    log.poll_ms.push(t0.elapsed().as_secs_f64() * 1e3);
                                }
                                Ok(r) => log.failures.push(format!("{path}: HTTP {}", r.status())),
                                Err(e) => log.failures.push(format!("{path}: {e}")),
                            }
                        }
                    }
                    log
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("client thread"))
            .collect()
    });
    let wall = begin.elapsed().as_secs_f64();

    // Every upload accounted for: the server lists each with the bytes' SHA-256.
    let mut listed: BTreeMap<String, String> = BTreeMap::new();
    let mut reply = agent
        .get(format!("{base}/api/recordings"))
        .header("Authorization", &auth)
        .call()?;
    let rows: Vec<serde_json::Value> = reply
        .body_mut()
        .with_config()
        .limit(1 << 30)
        .read_json()
        .context("the recording list")?;
    for row in rows {
        listed.insert(
            row["id"].as_str().unwrap_or_default().to_string(),
            row["sha256"].as_str().unwrap_or_default().to_string(),
        );
    }
    server.abort();
    let mut uploads: Vec<f64> = logs.iter().flat_map(|l| l.upload_ms.clone()).collect();
    let mut polls: Vec<f64> = logs.iter().flat_map(|l| l.poll_ms.clone()).collect();
    uploads.sort_by(f64::total_cmp);
    polls.sort_by(f64::total_cmp);
    let uploaded: Vec<&(String, String)> = logs.iter().flat_map(|l| &l.uploaded).collect();
    let failures: Vec<&String> = logs.iter().flat_map(|l| &l.failures).collect();
    let missing = uploaded
        .iter()
        .filter(|(id, sha)| listed.get(id) != Some(sha))
        .count();
    let size = recording(0, frames)?.len();
    let value = serde_json::json!({
        "clients": clients,
        "seconds": wall,
        "recording_bytes": size,
        "uploads": uploaded.len(),
        "uploads_per_s": uploaded.len() as f64 / wall,
        "upload_ms_p50": percentile(&uploads, 0.5),
        "upload_ms_p99": percentile(&uploads, 0.99),
        "polls": polls.len(),
        "poll_ms_p50": percentile(&polls, 0.5),
        "poll_ms_p99": percentile(&polls, 0.99),
        "listed": listed.len(),
        "unaccounted": missing,
        "failures": failures.len(),
    });
    let text = format!(
        "{clients} clients for {wall:.1} s, {size}-byte recordings ({frames} frames): \
         {} uploads ({:.1}/s), upload p50 {:.1} ms, p99 {:.1} ms; {} status polls, p50 {:.1} \
         ms, p99 {:.1} ms; the server lists {} recordings, {missing} uploads unaccounted for, \
         {} failed requests",
        uploaded.len(),
        uploaded.len() as f64 / wall,
        percentile(&uploads, 0.5),
        percentile(&uploads, 0.99),
        polls.len(),
        percentile(&polls, 0.5),
        percentile(&polls, 0.99),
        listed.len(),
        failures.len()
    );
    crate::output::show(&text, &value, json)?;
    if let Some(first) = failures.first() {
        let _ = writeln!(std::io::stderr(), "first failure: {first}");
    }
    anyhow::ensure!(
        missing == 0 && failures.is_empty() && listed.len() == uploaded.len(),
        "{missing} uploads unaccounted for, {} failed requests",
        failures.len()
    );
    Ok(())
}
