#!/usr/bin/env bash
# The project's test command (README): formatting, lints, every test of the workspace, the
# browser package's wasm tests (Node; headless Chromium with WebGPU) and page tests (which
# build the core for wasm32), plus native's features `hdf5` (import of the authors' HDF5
# buffers), `wgpu` (the GPU backend, on mesa's software Vulkan driver) and `collective`
# (data-parallel meta-training over local peers and processes on 127.0.0.1): their lints and
# tests. Installs what it needs on a fresh machine (MuJoCo library, the gymnasium check
# environment, the Meta-World environment .venv-metaworld, Debian's libhdf5-dev and
# mesa-vulkan-drivers, the wasm32 target, wasm-bindgen-cli, wasm-pack, Chromium, npm
# packages) and reuses what is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

# Incremental compilation only pays off when editing; on a fresh machine it costs disk.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
# Free disk at the start and whenever the script stops, so a full disk is easy to spot.
show_disk() { df -h . 2>/dev/null | tail -n 1 | awk '{print "disk: " $4 " free of " $2}'; }
trap 'status=$?; [ "$status" -eq 0 ] || show_disk; exit "$status"' EXIT
show_disk

step "toolchain components"
rustup component list --installed 2>/dev/null | grep -q '^rustfmt' || rustup component add rustfmt
rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy
rustup target list --installed | grep -q '^wasm32-unknown-unknown$' || rustup target add wasm32-unknown-unknown

for setup in scripts/setup-mujoco.sh scripts/setup-python-check.sh scripts/setup-metaworld.sh; do
    if [ -x "$setup" ]; then
        step "$setup"
        "$setup"
    fi
done

# native's `hdf5` feature links libhdf5 (found through pkg-config).
if ! pkg-config --exists hdf5 2>/dev/null; then
    step "apt-get install libhdf5-dev pkg-config"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    nice -n 19 apt-get install -y -qq libhdf5-dev pkg-config >/dev/null
fi

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy (warnings denied)"
cargo clippy --workspace --all-targets -- -D warnings

step "cargo doc (warnings denied)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet

step "scripts/setup-vulkan.sh (software Vulkan driver for the GPU backend's tests)"
scripts/setup-vulkan.sh

# The optional features, in one build: native's `hdf5` (the authors' buffers), `wgpu` (the
# GPU backend, tested on lavapipe; without autotuning so the software driver compiles few
# kernels) and `collective` (burn-collective's all-reduce), and macaw-core's `ndarray` (the
# tensor engine on burn-ndarray beside flex).
FEATURES=native/hdf5,native/wgpu,native/collective,macaw-core/ndarray
step "cargo clippy -p native -p macaw-core --features $FEATURES (warnings denied)"
cargo clippy -p native -p macaw-core --features "$FEATURES" \
    --all-targets -- -D warnings

# Every test of the workspace in one build, with the optional features (one build of native
# and its tests instead of two): the HDF5 import, the GPU backend's tests and the tensor
# engine on burn-ndarray (core/tests/ndarray_backend.rs) and the data-parallel runs
# (native/tests/peers.rs) run among them, and the tests across the crates (tests/, the
# workspace member macaw-tests: one test binary; it runs the README's main job at smoke
# size on tiny data, about half a minute).
step "cargo test --workspace --features $FEATURES"
cargo test --workspace --features "$FEATURES"

step "demo/viser (pytest in .venv-viser)"
scripts/setup-viser.sh
scripts/test-viser.sh

step "python/ (macaw_model: pytest in .venv-macaw)"
MACAW_NATIVE="$PWD/target/debug/native" scripts/test-python.sh

export PATH="$HOME/.cargo/bin:$PATH"
step "web: tools (wasm-bindgen-cli, wasm-pack, chromium, npm ci)"
scripts/setup-web.sh

# With the `webgpu` feature, as in Chromium below (one wasm build for both).
step "wasm-pack test --node web --features webgpu"
wasm-pack test --node web --features webgpu

# In Chromium with the `webgpu` feature: the shared tests plus adaptation on WebGPU
# (web/webdriver.json starts Chromium with --enable-unsafe-webgpu: its software adapter,
# SwiftShader, on which the first GPU adaptation compiles its kernels for many seconds).
step "wasm-pack test --headless --chrome web --features webgpu"
CHROMEDRIVER=/usr/bin/chromedriver WASM_BINDGEN_TEST_TIMEOUT=300 \
    wasm-pack test --headless --chrome web --features webgpu

# The page's package as a dev build: it reuses the wasm tests' build instead of compiling
# burn, cubecl and wgpu once more in release (minutes on 2 cores); the page tests check
# results, not speed (scripts/web-bench.sh measures the release build).
step "web page end to end (dev package, headless Chromium)"
scripts/web-build.sh --dev
(cd web && node --test e2e/)

# Nothing the tests or the set-up scripts did may change a tracked file or leave
# an untracked one that .gitignore does not cover.
step "git status --porcelain (the tree is as it was)"
if [ -d .git ] || git rev-parse --git-dir >/dev/null 2>&1; then
    changed="$(git status --porcelain)"
    if [ -n "$changed" ]; then
        echo "the test command changed the work tree:" >&2
        echo "$changed" >&2
        exit 1
    fi
fi
