#!/usr/bin/env bash
# Meta-step times of data-parallel meta-training on this machine (docs/scale-out.md): the host
# engine, the tensor engine, two local peers and two processes on 127.0.0.1, each for 60
# meta-steps of Cheetah-Dir's standard configuration, timed from steps.csv over steps 10-59.
# Needs the Cheetah-Dir data in data/cheetah-dir (`native collect --env cheetah-dir`) and a
# release build with the feature: `cargo build -p native --release --features collective`.
# Usage: scripts/bench-scale-out.sh [ROUNDS] [OUT]   (default 2 rounds, out: runs/bench-scale-out/)
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-2}
out=${2:-runs/bench-scale-out}
native=target/release/native
export LD_LIBRARY_PATH="$PWD/.mujoco/lib:${LD_LIBRARY_PATH:-}"
[ -x "$native" ] || { echo "bench-scale-out: build $native with --features collective first" >&2; exit 1; }
[ -d data/cheetah-dir ] || { echo "bench-scale-out: data/cheetah-dir is missing (native collect --env cheetah-dir)" >&2; exit 1; }
rm -rf "$out" && mkdir -p "$out"
cfg="$out/config.json"
python3 - "$cfg" <<'P'
import json, subprocess, sys
# Cheetah-Dir's standard configuration as meta-train writes it, logging every step.
subprocess.run(["target/release/native", "meta-train", "--env", "cheetah-dir", "--steps", "1",
                "--no-collect", "--run", sys.argv[1] + ".run"], check=True,
               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
c = json.load(open(sys.argv[1] + ".run/config.json"))
c["log_every"] = 1
json.dump(c, open(sys.argv[1], "w"), indent=1)
P
rm -rf "$cfg.run"
common=(meta-train --no-collect --config "$cfg" --steps 60 --eval-every 60)
rate() {
    python3 - "$1/steps.csv" <<'P'
import csv, sys
t = {int(r["step"]): float(r["seconds"]) for r in csv.DictReader(open(sys.argv[1]))}
print(f"{(t[59] - t[10]) / 49 * 1000:.1f} ms per meta-step")
P
}
port=$((42000 + RANDOM % 1000))
for r in $(seq 1 "$rounds"); do
    "$native" "${common[@]}" --run "$out/host-$r" >/dev/null 2>"$out/host-$r.err"
    echo "round $r host engine, one process: $(rate "$out/host-$r")"
    "$native" "${common[@]}" --engine tensor --run "$out/tensor-$r" >/dev/null 2>"$out/tensor-$r.err"
    echo "round $r tensor engine, one process: $(rate "$out/tensor-$r")"
    "$native" "${common[@]}" --peers 2 --run "$out/peers-$r" >/dev/null 2>"$out/peers-$r.err"
    echo "round $r tensor engine, 2 local peers: $(rate "$out/peers-$r")"
    nodes=(--nodes 2 --coordinator "127.0.0.1:$port" --run "$out/nodes-$r")
    "$native" "${common[@]}" "${nodes[@]}" --node 0 --node-address "127.0.0.1:$((port + 1))" \
        >/dev/null 2>"$out/nodes0-$r.err" &
    "$native" "${common[@]}" "${nodes[@]}" --node 1 --node-address "127.0.0.1:$((port + 2))" \
        >/dev/null 2>"$out/nodes1-$r.err"
    wait
    echo "round $r tensor engine, 2 processes on 127.0.0.1: $(rate "$out/nodes-$r")"
    port=$((port + 3))
done
