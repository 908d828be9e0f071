//! Build script shared by every package whose binaries or tests link libtorch.
//!
//! torch-sys links `libtorch_cpu.so` but gives the final binary no search path for it, so
//! without this script every binary would need `LD_LIBRARY_PATH`. We embed the libtorch lib
//! folder as a RUNPATH (not an RPATH) so that `LD_LIBRARY_PATH` still overrides it: binaries
//! built here and carried to a GPU machine run there against that machine's `torch/lib`.
//!
//! `libtorch_cuda.so` is deliberately *not* a link-time dependency: the default install is the
//! slim CPU one (no cuBLAS/cuDNN), on which a hard dependency would stop every binary from
//! starting. `equi::device` loads it at run time when a GPU is asked for.
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-changed=../build/torch_rpath.rs");
    let Some(root) = std::env::var_os("LIBTORCH") else {
        println!(
            "cargo:warning=LIBTORCH is not set: run deploy/setup.sh (it installs PyTorch into .venv/)"
        );
        return;
    };
    let lib = PathBuf::from(root).join("lib");
    let lib = match lib.canonicalize() {
        Ok(lib) => lib,
        Err(err) => {
            println!(
                "cargo:warning=libtorch lib folder {} is missing ({err}): run deploy/setup.sh",
                lib.display()
            );
            return;
        }
    };
    println!(
        "cargo:rustc-link-arg=-Wl,--enable-new-dtags,-rpath,{}",
        lib.display()
    );
}
