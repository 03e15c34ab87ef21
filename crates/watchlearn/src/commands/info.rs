use std::fmt::Write;

use watchlearn_nn::{LibtorchInfo, Runtime};

pub fn run(runtime: &Runtime, json: bool) -> anyhow::Result<()> {
    let info = LibtorchInfo::collect();
    if json {
        let value = serde_json::json!({
            "watchlearn": env!("CARGO_PKG_VERSION"),
            "libtorch": info,
            "device": runtime.device_label(),
            "seed": runtime.seed,
        });
        crate::output::println(&serde_json::to_string_pretty(&value)?)?;
        return Ok(());
    }
    let mut s = String::new();
    writeln!(s, "watchlearn {}", env!("CARGO_PKG_VERSION"))?;
    let location = info
        .location
        .as_ref()
        .map(|p| format!(" ({})", p.display()))
        .unwrap_or_default();
    writeln!(s, "libtorch   {}{location}", info.version)?;
    let cuda = match (&info.cuda_runtime_version, info.cuda_available) {
        (None, _) => "not built in".to_string(),
        (Some(v), false) => format!("built for CUDA {v}; not available (no GPU or driver found)"),
        (Some(v), true) => format!("CUDA {v}, {} device(s)", info.cuda_devices.len()),
    };
    writeln!(s, "cuda       {cuda}")?;
    for device in &info.cuda_devices {
        writeln!(s, "  cuda:{}   {}", device.index, device.name)?;
    }
    if let Some(reason) = &info.cuda_device_names_error {
        writeln!(s, "  (device names unavailable: {reason})")?;
    }
    if let Some(v) = &info.cudnn_version {
        writeln!(s, "cudnn      {v}")?;
    }
    writeln!(
        s,
        "threads    {} intra-op, {} inter-op (cores: {})",
        info.intra_op_threads,
        info.interop_threads,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    )?;
    writeln!(
        s,
        "cpu        mkl {}, mkldnn {}, openmp {}",
        info.mkl, info.mkldnn, info.openmp
    )?;
    writeln!(
        s,
        "device     {} (requested {})",
        runtime.device_label(),
        runtime.requested
    )?;
    writeln!(s, "seed       {}", runtime.seed)?;
    crate::output::print(&s)
}
