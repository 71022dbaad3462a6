#!/usr/bin/env bash
# Fetch the MuJoCo 3.17.0 shared library (the version mujoco-rs 7.0.0 binds) into
# <repo>/.mujoco/ from the PyPI wheel `mujoco==3.17.0`, without importing Python code.
#
# Result (git-ignored):
#   .mujoco/lib/libmujoco.so.3.17.0    the library from the wheel
#   .mujoco/lib/libmujoco.so           link to it (what the linker looks for)
#   .mujoco/include/mujoco/*.h         the C headers (not needed by the build, kept for reference)
#   .mujoco/VERSION                    "3.17.0" once everything checked out
#
# .cargo/config.toml points MUJOCO_DYNAMIC_LINK_DIR at .mujoco/lib and native/build.rs adds
# an rpath to it, so afterwards `cargo run -p native` / `cargo test -p native` need no
# environment variables. Idempotent: a second run checks the existing copy and exits.
set -euo pipefail

VERSION=3.17.0
# sha256 of mujoco-3.17.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl
WHEEL_SHA256=d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="$ROOT/.mujoco"
LIB="$DEST/lib"

check() {
    [[ -f "$DEST/VERSION" && "$(cat "$DEST/VERSION")" == "$VERSION" ]] || return 1
    [[ -f "$LIB/libmujoco.so.$VERSION" && -L "$LIB/libmujoco.so" ]] || return 1
    [[ "$(readlink "$LIB/libmujoco.so")" == "libmujoco.so.$VERSION" ]] || return 1
    # The library reports its own version in mj_versionString(); the string is in the binary.
    grep -qa "$VERSION" "$LIB/libmujoco.so.$VERSION" || return 1
}

if check; then
    echo "setup-mujoco: MuJoCo $VERSION already present in $LIB"
    exit 0
fi

if [[ "$(uname -s)-$(uname -m)" != "Linux-x86_64" ]]; then
    echo "setup-mujoco: only Linux x86_64 is supported by this script (got $(uname -s)-$(uname -m))" >&2
    exit 1
fi
for tool in unzip sha256sum; do
    command -v "$tool" >/dev/null || { echo "setup-mujoco: '$tool' is required (apt-get install $tool)" >&2; exit 1; }
done
PY="${PYTHON:-$(command -v python3 || command -v python || true)}"
[[ -n "$PY" ]] || { echo "setup-mujoco: python3 with pip is required to download the wheel" >&2; exit 1; }

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

echo "setup-mujoco: downloading the mujoco==$VERSION wheel"
# Ask for the cp311 manylinux wheel explicitly so the result does not depend on the local
# Python version; only libmujoco.so and the headers are used from it.
"$PY" -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --implementation cp --abi cp311 \
    --platform manylinux_2_28_x86_64 \
    "mujoco==$VERSION" -d "$TMP/wheel"

WHEEL="$(ls "$TMP"/wheel/mujoco-"$VERSION"-*.whl)"
GOT_SHA="$(sha256sum "$WHEEL" | cut -d' ' -f1)"
if [[ "$GOT_SHA" != "$WHEEL_SHA256" ]]; then
    echo "setup-mujoco: unexpected wheel $(basename "$WHEEL") (sha256 $GOT_SHA, want $WHEEL_SHA256)" >&2
    exit 1
fi

unzip -q "$WHEEL" "mujoco/libmujoco.so.$VERSION" "mujoco/include/mujoco/*" -d "$TMP/x"

rm -rf "$DEST"
mkdir -p "$LIB" "$DEST/include"
mv "$TMP/x/mujoco/libmujoco.so.$VERSION" "$LIB/"
mv "$TMP/x/mujoco/include/mujoco" "$DEST/include/"
ln -s "libmujoco.so.$VERSION" "$LIB/libmujoco.so"
echo "$VERSION" > "$DEST/VERSION"

if ! check; then
    echo "setup-mujoco: the unpacked library did not pass the version check" >&2
    exit 1
fi
echo "setup-mujoco: MuJoCo $VERSION installed in $LIB"
