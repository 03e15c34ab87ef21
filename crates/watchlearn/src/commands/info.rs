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
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!("watchlearn {}", env!("CARGO_PKG_VERSION"));
    let location = info
        .location
        .as_ref()
        .map(|p| format!(" ({})", p.display()))
        .unwrap_or_default();
    println!("libtorch   {}{location}", info.version);
    let cuda = match (&info.cuda_runtime_version, info.cuda_available) {
        (None, _) => "not built in".to_string(),
        (Some(v), false) => format!("built for CUDA {v}; not available (no GPU or driver found)"),
        (Some(v), true) => format!("CUDA {v}, {} device(s)", info.cuda_devices.len()),
    };
    println!("cuda       {cuda}");
    for device in &info.cuda_devices {
        println!("  cuda:{}   {}", device.index, device.name);
    }
    if let Some(reason) = &info.cuda_device_names_error {
        println!("  (device names unavailable: {reason})");
    }
    if let Some(v) = &info.cudnn_version {
        println!("cudnn      {v}");
    }
    println!(
        "threads    {} intra-op, {} inter-op (cores: {})",
        info.intra_op_threads,
        info.interop_threads,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!(
        "cpu        mkl {}, mkldnn {}, openmp {}",
        info.mkl, info.mkldnn, info.openmp
    );
    println!(
        "device     {} (requested {})",
        runtime.device_label(),
        runtime.requested
    );
    println!("seed       {}", runtime.seed);
    Ok(())
}
