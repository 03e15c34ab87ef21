use anyhow::Context;
use watchlearn_nn::Runtime;
use watchlearn_nn::smoke::{SmokeConfig, run_smoke};

use watchlearn_pipeline::Progress;

pub fn run(config: &SmokeConfig, runtime: &Runtime, progress: &dyn Progress) -> anyhow::Result<()> {
    tracing::info!(device = %runtime.device_label(), steps = config.steps, "smoke check: training a small conv net");
    let bar = progress.bar(config.steps as u64, "smoke");
    let report = run_smoke(config, runtime.device, |step, loss| {
        bar.set_position(step as u64);
        bar.set_detail(format!("loss {loss:.4}"));
    })
    .context("smoke check")?;
    bar.finish();
    crate::output::println(&format!(
        "smoke ok: {} steps in {:.2}s on {}, {} parameters; loss {:.4} -> {:.4}, IoU {:.3} -> {:.3}",
        report.steps,
        report.seconds,
        runtime.device_label(),
        report.parameters,
        report.initial_loss,
        report.final_loss,
        report.initial_iou,
        report.final_iou
    ))
}
