#!/usr/bin/env bash
# Run the Rust-beside-PyTorch benchmark and keep what it printed with what is needed to judge
# it: the exact command, the commit (and whether the work tree differed from it), the CPU,
# and what else was running on the cores just before and just after (load average and the
# busiest processes), since the paired alternation makes the ratio fairer on a shared machine
# but not immune to it.
#
#     bench/pytorch/save-run.sh [DIR] [-- BENCH ARGS...]
#
# DIR defaults to results/bench-pytorch/<UTC date and time>; BENCH ARGS default to --reps 15.
# Writes DIR/{run.txt (command, commit, machine, load), table.txt, bench.json}.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
DIR="results/bench-pytorch/$(date -u +%Y-%m-%dT%H%M%SZ)"
if [[ $# -gt 0 && "$1" != "--" ]]; then
    DIR="$1"
    shift
fi
[[ "${1:-}" == "--" ]] && shift
ARGS=("$@")
[[ ${#ARGS[@]} -eq 0 ]] && ARGS=(--reps 15)
mkdir -p "$DIR"

# Build first, so that the "before" snapshot shows the machine as the measurement found it.
nice -n 5 cargo build --release -p macaw-core --example bench

# The busiest processes, command lines cut short (other jobs' arguments are not our business
# beyond what they are).
snapshot() {
    echo "uptime: $(uptime)"
    ps -eo pcpu,ni,etime,comm --sort=-pcpu | head -n 12
}

CMD=(nice -n 5 cargo run --release -p macaw-core --example bench -- "${ARGS[@]}" --json "$DIR/bench.json")
{
    echo "command: ${CMD[*]}"
    echo "commit: $(git rev-parse HEAD)"
    if git diff --quiet HEAD -- core/src core/Cargo.toml core/examples bench/pytorch Cargo.lock; then
        echo "work tree: the benchmark's inputs (core/, bench/pytorch/, Cargo.lock) as committed"
    else
        echo "work tree: differs from the commit in: $(git diff --name-only HEAD -- core/src core/Cargo.toml core/examples bench/pytorch Cargo.lock | tr '\n' ' ')"
    fi
    echo "cpu: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores"
    echo "torch: $(.venv-torch/bin/python -c 'import torch; print(torch.__version__)' 2>/dev/null || echo absent)"
    echo "started: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
    echo "--- before"
    snapshot
} > "$DIR/run.txt"

"${CMD[@]}" | tee "$DIR/table.txt"

{
    echo "--- after"
    snapshot
    echo "ended: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
} >> "$DIR/run.txt"
echo "saved in $DIR"
