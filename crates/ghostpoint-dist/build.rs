//! Compiles `csrc/c10d_shim.cpp` against the headers of the libtorch we link (the `.venv` wheel,
//! or `LIBTORCH`), with the same C++ ABI flags as torch-sys, and against the Gloo headers that the
//! wheel does not ship (`../shared/third_party/gloo`, or `GHOSTPOINT_GLOO_INCLUDE`): declarations
//! only, the code is libtorch_cpu's. `gloo/config.h` is generated from `config.h.in` as PyTorch's
//! CPU build configures it (TCP transport on, CUDA / NCCL / MPI / ibverbs off).
use std::path::{Path, PathBuf};

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=csrc/c10d_shim.cpp");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-env-changed=GHOSTPOINT_GLOO_INCLUDE");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    println!("cargo:rerun-if-env-changed=GHOSTPOINT_SHARED");
    println!("cargo::rustc-check-cfg=cfg(gp_no_c10d)");
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let workspace = manifest.join("../..");
    let libtorch = std::env::var("LIBTORCH").map(PathBuf::from).unwrap_or_else(|_| workspace.join(".venv/torch"));
    let include = libtorch.join("include");
    if !include.join("torch/csrc/distributed/c10d/ProcessGroupGloo.hpp").exists() {
        panic!("c10d headers not found under {} (run scripts/setup, or set LIBTORCH)", include.display());
    }
    let shared = std::env::var("GHOSTPOINT_SHARED").map(PathBuf::from).unwrap_or_else(|_| workspace.join("../shared"));
    let gloo = std::env::var("GHOSTPOINT_GLOO_INCLUDE").map(PathBuf::from).unwrap_or_else(|_| shared.join("third_party/gloo"));
    if !gloo.join("gloo/config.h.in").exists() {
        // Without them the build still works; a launch as several ranks is refused at run time.
        println!(
            "cargo:warning=Gloo headers not found under {} (GHOSTPOINT_GLOO_INCLUDE, or third_party/gloo of ../shared): building without data parallelism",
            gloo.display()
        );
        println!("cargo:rustc-cfg=gp_no_c10d");
        return;
    }
    println!("cargo:rerun-if-changed={}", gloo.join("gloo/config.h.in").display());
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    write_gloo_config(&gloo.join("gloo/config.h.in"), &out.join("gloo_config/gloo/config.h"));
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    cc::Build::new()
        .cpp(true)
        .pic(true)
        .warnings(false)
        // The generated config.h first, then the verbatim Gloo headers, then libtorch's.
        .include(out.join("gloo_config"))
        .include(&gloo)
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DUSE_C10D_GLOO")
        .flag("-DUSE_DISTRIBUTED")
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .file("csrc/c10d_shim.cpp")
        .compile("ghostpoint_c10d");
    println!("cargo:rustc-link-search=native={}", libtorch.join("lib").display());
    println!("cargo:rustc-link-lib=dylib=torch_cpu");
    println!("cargo:rustc-link-lib=dylib=c10");
    // This crate's own tests run without LD_LIBRARY_PATH (the main crate's build.rs does the same).
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", libtorch.join("lib").display());
}

/// `config.h.in` with CMake's `#cmakedefine01 X` and `@X@` replaced as PyTorch's CPU build sets them.
fn write_gloo_config(template: &Path, out: &Path) {
    let on = ["GLOO_HAVE_TRANSPORT_TCP"];
    let text = std::fs::read_to_string(template).expect("read gloo/config.h.in");
    let mut lines = Vec::new();
    for line in text.lines() {
        if let Some(name) = line.trim().strip_prefix("#cmakedefine01 ") {
            let name = name.trim();
            lines.push(format!("#define {name} {}", u8::from(on.contains(&name))));
        } else {
            let line = line
                .replace("@GLOO_VERSION_MAJOR@", "0")
                .replace("@GLOO_VERSION_MINOR@", "5")
                .replace("@GLOO_VERSION_PATCH@", "0");
            lines.push(line);
        }
    }
    std::fs::create_dir_all(out.parent().expect("config.h has a parent")).expect("create gloo_config");
    std::fs::write(out, lines.join("\n") + "\n").expect("write gloo/config.h");
}
