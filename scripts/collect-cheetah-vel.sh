#!/usr/bin/env bash
# Offline data for Cheetah-Vel (all 40 tasks) into data/cheetah-vel/, then a summary.
#   scripts/collect-cheetah-vel.sh            # default budget: one task-conditioned TD3 agent
#   scripts/collect-cheetah-vel.sh --resume   # continue after an interruption
#   scripts/collect-cheetah-vel.sh --preset paper --jobs 2   # the paper's per-task agents
# Extra arguments go to `native collect`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-mujoco.sh >/dev/null
nice -n 10 cargo run -p native --release -- collect --env cheetah-vel --out data "$@"
cargo run -p native --release -- data info data/cheetah-vel
