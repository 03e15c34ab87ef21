//! `watchlearn serve` and `watchlearn worker`: the service's processes, on a tokio runtime
//! of their own (the rest of the command line has none).

use std::time::Duration;

use crate::cli::{BackingArgs, LeaseArgs, ServeAction, TokenAction};

fn tokio_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

fn worker_options(
    name: Option<String>,
    lease: &LeaseArgs,
) -> anyhow::Result<watchlearn_service::worker::WorkerOptions> {
    anyhow::ensure!(
        lease.lease_seconds >= 3,
        "--lease-seconds {}: at least 3 (a heartbeat goes every third of it)",
        lease.lease_seconds
    );
    let mut options = watchlearn_service::worker::WorkerOptions::new(
        name.unwrap_or_else(watchlearn_service::worker::default_name),
    );
    options.lease = Duration::from_secs(lease.lease_seconds);
    Ok(options)
}

pub fn serve(
    device: Option<watchlearn_nn::DeviceSpec>,
    backing: &BackingArgs,
    listen: std::net::SocketAddr,
    max_upload_mb: u64,
    workers: usize,
    lease: &LeaseArgs,
    action: Option<ServeAction>,
) -> anyhow::Result<()> {
    let backing = backing.backing();
    let runtime = tokio_runtime()?;
    match action {
        Some(ServeAction::Token {
            action: TokenAction::Create { role, name },
        }) => {
            let token =
                runtime.block_on(watchlearn_service::create_token(&backing, role, &name))?;
            crate::output::println(&token)
        }
        Some(ServeAction::Token {
            action: TokenAction::List { json },
        }) => {
            let tokens = runtime.block_on(watchlearn_service::list_tokens(&backing))?;
            if json {
                return crate::output::println(&serde_json::to_string_pretty(&tokens)?);
            }
            let mut text = format!("{:<12}  {:<8}  {:<20}  created (UTC)", "id", "role", "name");
            for t in &tokens {
                text += &format!(
                    "\n{:<12}  {:<8}  {:<20}  {}",
                    t.id,
                    t.role,
                    t.name,
                    humantime::format_rfc3339_seconds(
                        std::time::UNIX_EPOCH
                            + std::time::Duration::from_millis(t.created_ms.max(0) as u64)
                    )
                );
            }
            crate::output::println(&text)
        }
        Some(ServeAction::Token {
            action: TokenAction::Revoke { id },
        }) => {
            runtime.block_on(watchlearn_service::revoke_token(&backing, &id))?;
            crate::output::println(&format!("token {id} revoked"))
        }
        None => {
            let options = watchlearn_service::ServeOptions {
                backing,
                listen,
                max_upload_bytes: max_upload_mb.saturating_mul(1 << 20),
                workers,
                worker: worker_options(None, lease)?,
                module_path: watchlearn_pipeline::modules::search_path(),
                device,
                announce: true,
            };
            runtime.block_on(watchlearn_service::serve(options))
        }
    }
}

pub fn worker(
    device: Option<watchlearn_nn::DeviceSpec>,
    backing: &BackingArgs,
    name: Option<String>,
    lease: &LeaseArgs,
) -> anyhow::Result<()> {
    let options = worker_options(name, lease)?;
    tokio_runtime()?.block_on(watchlearn_service::run_worker(
        backing.backing(),
        options,
        watchlearn_pipeline::modules::search_path(),
        device,
    ))
}

/// `watchlearn label`.
#[allow(clippy::too_many_arguments)]
pub fn label(
    device: Option<watchlearn_nn::DeviceSpec>,
    data: std::path::PathBuf,
    module: Option<&str>,
    model: Option<std::path::PathBuf>,
    out: std::path::PathBuf,
    camera: String,
    propose: usize,
    held_out: usize,
    listen: std::net::SocketAddr,
) -> anyhow::Result<()> {
    let (model, before) = watchlearn_service::label::guessers(
        module,
        model.as_deref(),
        &watchlearn_pipeline::modules::search_path(),
    )?;
    let device = device.unwrap_or_default().resolve()?;
    let options = watchlearn_service::label::LabelOptions {
        setup: watchlearn_service::label::LabelSetup {
            data,
            camera,
            model,
            before,
            out,
            propose,
            held_out,
            device,
            private_paths: false,
        },
        listen,
        announce: true,
    };
    tokio_runtime()?.block_on(watchlearn_service::label::serve(options))
}
