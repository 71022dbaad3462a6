#!/usr/bin/env bash
# A Vulkan driver for the GPU backend's tests on machines without a GPU: Debian's
# mesa-vulkan-drivers (lavapipe, a software Vulkan 1.3 device on the CPU) and the Vulkan
# loader. Idempotent: does nothing when the loader and a lavapipe ICD are already installed.
# Afterwards `cargo test -p native --features wgpu --test gpu_backend` runs on lavapipe.
set -euo pipefail

have() {
    # Not grep -q: it would stop reading early, and pipefail would count ldconfig's SIGPIPE.
    ldconfig -p 2>/dev/null | grep 'libvulkan\.so\.1' >/dev/null || return 1
    ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || return 1
}

if have; then
    echo "Vulkan loader and lavapipe present"
    exit 0
fi
if ! command -v apt-get >/dev/null; then
    echo "setup-vulkan.sh: no apt-get here; install a Vulkan loader and driver (for a" >&2
    echo "software device: mesa's lavapipe) another way" >&2
    exit 1
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO nice -n 19 apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
have || { echo "setup-vulkan.sh: lavapipe still missing after apt-get" >&2; exit 1; }
echo "installed mesa-vulkan-drivers (lavapipe) and libvulkan1"
