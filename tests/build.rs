//! The tests link `native`, hence MuJoCo: native/build.rs adds the library's folder as an
//! rpath to native's own binaries and tests only, so this package adds it to its tests too
//! (the folder scripts/setup-mujoco.sh fills, or MACAW_MUJOCO_LIB_DIR as .cargo/config.toml
//! sets it), and they find libmujoco.so without LD_LIBRARY_PATH.
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=MACAW_MUJOCO_LIB_DIR");
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let lib_dir = std::env::var("MACAW_MUJOCO_LIB_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| manifest.join("../.mujoco/lib"));
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());
}
