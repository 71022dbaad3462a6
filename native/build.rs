//! Link-time set-up for MuJoCo (see .cargo/config.toml): checks that the library made by
//! scripts/setup-mujoco.sh is there and is version 3.17.0, adds its folder to the link
//! search path (the stub native/mujoco-link/libmujoco.so names the versioned file) and as an
//! rpath, so that binaries and tests find libmujoco.so at run time without LD_LIBRARY_PATH.
use std::path::{Path, PathBuf};

const MUJOCO_VERSION: &str = "3.17.0";

fn fail(msg: String) -> ! {
    // One clear line for the person reading cargo's output.
    eprintln!("error: {msg}");
    panic!("{msg}");
}

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo:rerun-if-env-changed=MACAW_MUJOCO_LIB_DIR");
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let stub = manifest.join("mujoco-link");
    let link_dir = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .ok();

    // The stub in use: the real library lives in MACAW_MUJOCO_LIB_DIR (.mujoco/lib).
    // Otherwise the user pointed mujoco-rs at a MuJoCo build of their own.
    let uses_stub = link_dir.as_deref().is_none_or(|d| same_dir(d, &stub));
    let lib_dir = if uses_stub {
        std::env::var("MACAW_MUJOCO_LIB_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|_| manifest.join("../.mujoco/lib"))
    } else {
        link_dir.unwrap()
    };

    let versioned = lib_dir.join(format!("libmujoco.so.{MUJOCO_VERSION}"));
    println!("cargo:rerun-if-changed={}", versioned.display());
    if !versioned.is_file() {
        fail(format!(
            "MuJoCo {MUJOCO_VERSION} not found ({} is missing): run scripts/setup-mujoco.sh \
             from the repository root, then build again.",
            versioned.display()
        ));
    }
    if !contains(&versioned, MUJOCO_VERSION.as_bytes()) {
        fail(format!(
            "{} does not look like MuJoCo {MUJOCO_VERSION}: delete .mujoco/ and run \
             scripts/setup-mujoco.sh.",
            versioned.display()
        ));
    }
    println!("cargo:rustc-link-search=native={}", lib_dir.display());
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// Whether the file contains `needle` (the library embeds its version string).
fn contains(path: &Path, needle: &[u8]) -> bool {
    match std::fs::read(path) {
        Ok(bytes) => bytes.windows(needle.len()).any(|w| w == needle),
        Err(_) => false,
    }
}
