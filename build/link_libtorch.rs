//! Shared build script for every crate whose binaries or tests link libtorch.
//!
//! Cargo applies `rustc-link-arg` only to the package that emits it, so each tch-using crate
//! points `build =` here instead of copying it. It does what tch-rs's own build script does:
//! - embeds an rpath to the libtorch that torch-sys linked (the project venv's wheel), so the
//!   binaries run without anyone setting `LD_LIBRARY_PATH`;
//! - links `libtorch` with `--no-as-needed`, otherwise the linker drops `libtorch_cuda.so`
//!   (no symbol is referenced directly) and CUDA silently reports "not available".
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        match std::env::var("DEP_TCH_LIBTORCH_LIB") {
            Ok(lib) => println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}"),
            Err(_) => println!(
                "cargo:warning=torch-sys did not report its libtorch directory; add torch-sys as a direct dependency"
            ),
        }
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-ltorch");
    }
}
