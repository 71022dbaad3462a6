#!/usr/bin/env bash
# The learning check of the collectors: one agent on Cheetah-Vel goal 1.5 (task 19), 100k
# environment steps, deterministic evaluations every 5k steps; exits non-zero unless the
# final 200-step return is at least -60. Usage: scripts/collect-check.sh [sac|td3] [extra args]
set -euo pipefail
cd "$(dirname "$0")/.."
algo="${1:-sac}"
shift || true
scripts/setup-mujoco.sh >/dev/null
nice -n 10 cargo run -p native --release -- collect --env cheetah-vel --single-task-check \
  --algo "$algo" --out "data/check-$algo" "$@"
