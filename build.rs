//! Finds libtorch in the project's `.venv` (created by `scripts/setup`) and embeds an rpath to
//! `torch/lib`, so that the binary, tests and benches run without LD_LIBRARY_PATH.
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-changed=build.rs");
    let lib_dir = if let Ok(lt) = std::env::var("LIBTORCH") {
        PathBuf::from(lt).join("lib")
    } else {
        let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
        let cand = root.join(".venv").join("torch").join("lib");
        match cand.is_dir() {
            true => cand,
            false => {
                println!(
                    "cargo:warning=libtorch not found under .venv; run scripts/setup (the binary will need LD_LIBRARY_PATH)"
                );
                return;
            }
        }
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());
    // torch-sys names torch_cuda, but the linker's --as-needed drops it because no symbol of it is
    // referenced; without it libtorch never registers its CUDA backend and `--device cuda` cannot work.
    let cuda = lib_dir.join("libtorch_cuda.so");
    if cuda.exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,{},--as-needed", cuda.display());
    }
}
