#!/usr/bin/env python3
"""Copy a finished run's summary into results/<name>/ for `native report` (standard library only).

From the run folder: config.json, eval.csv and steps.csv (every k-th row when it has more than
--max-rows, the last row always kept). Beside them: eval.json (the final `native eval --json`)
and run.json: family, method, seed, meta-steps, the commands, the commit, the machine, and the
wall and CPU seconds read from a `/usr/bin/time -v` log of the training command.

Usage:
  scripts/save-run.py --run runs/cheetah-vel-macaw-seed0 --eval-json eval-seed0.json \
      --time-log train-seed0.err --name cheetah-vel-macaw-seed0 --method macaw \
      --commit 6446ca8 --machine "2-core AMD EPYC VM, shared with builds" \
      --command "native meta-train --seed 0" --command "native eval --rollouts 10 --json" \
      --quality-json quality.json
"""

import argparse
import csv
import json
import os
import re
import shutil
import sys


def parse_time_log(path):
    """Wall and CPU seconds from GNU time's -v output."""
    text = open(path, encoding="utf-8", errors="replace").read()
    user = re.search(r"User time \(seconds\): ([0-9.]+)", text)
    system = re.search(r"System time \(seconds\): ([0-9.]+)", text)
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([0-9:.]+)", text)
    if not (user and system and wall):
        sys.exit(f"save-run: {path} is not a /usr/bin/time -v log")
    seconds = 0.0
    for part in wall.group(1).split(":"):
        seconds = seconds * 60 + float(part)
    return seconds, float(user.group(1)) + float(system.group(1))


def subsample_csv(src, dst, max_rows):
    with open(src, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    if len(body) > max_rows:
        k = -(-len(body) // max_rows)
        kept = body[::k]
        if kept[-1] != body[-1]:
            kept.append(body[-1])
        body = kept
    with open(dst, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        w.writerows(body)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="the run folder (config.json, eval.csv, steps.csv)")
    p.add_argument("--eval-json", required=True, help="output of `native eval --json` for the run's model")
    p.add_argument("--time-log", required=True, help="/usr/bin/time -v log of the training command")
    p.add_argument("--name", required=True, help="folder name under --results")
    p.add_argument("--method", required=True, help="macaw, mt-ft, meta-bc, pearl, ...")
    p.add_argument("--commit", required=True, help="commit the binary was built from")
    p.add_argument("--machine", required=True, help="the machine and what else shared its cores")
    p.add_argument("--command", action="append", default=[], help="a command of the run (repeat)")
    p.add_argument("--results", default="results", help="results folder (default: results)")
    p.add_argument("--max-rows", type=int, default=1000, help="steps.csv rows kept at most")
    p.add_argument("--force", action="store_true", help="replace an existing summary of that name")
    p.add_argument("--quality-json", help="output of `native data info --quality --json` for the data "
                   "(the per-test-task random and best returns of the normalised score)")
    p.add_argument("--data", help="a short label of the offline data (e.g. 16k), when the family has runs on "
                   "other data too: `native report` gives them rows and figures of their own")
    a = p.parse_args()

    config = json.load(open(os.path.join(a.run, "config.json"), encoding="utf-8"))
    out = os.path.join(a.results, a.name)
    if os.path.exists(out) and not a.force:
        sys.exit(f"save-run: {out} exists: pass --force to replace it")
    # Everything is checked before anything is written, so a bad input leaves no half summary.
    try:
        result = json.load(open(a.eval_json, encoding="utf-8"))
    except (OSError, ValueError) as e:
        sys.exit(f"save-run: {a.eval_json} is not the JSON of `native eval --json`: {e}")
    tasks = config["test_tasks"]
    for key in ("adapted_per_task", "unadapted_per_task"):
        if len(result.get(key, [])) != len(tasks):
            sys.exit(f"save-run: {a.eval_json}: {key} should have one return per test task {tasks}")
    wall, cpu = parse_time_log(a.time_log)
    meta = {
        "family": config["env"],
        "method": a.method,
        "seed": config["seed"],
        "steps": config["steps"],
        "commands": a.command,
        "commit": a.commit,
        "machine": a.machine,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
    }
    if a.quality_json:
        rows = {q["task"]: q for q in json.load(open(a.quality_json, encoding="utf-8"))}
        missing = [t for t in tasks if t not in rows or rows[t].get("random") is None]
        if missing:
            sys.exit(f"save-run: {a.quality_json} has no random and best returns for test tasks {missing}")
        meta["random_per_task"] = [rows[t]["random"] for t in tasks]
        meta["best_per_task"] = [rows[t]["best"] for t in tasks]
    if a.data:
        meta["data"] = a.data
    os.makedirs(out, exist_ok=True)
    shutil.copyfile(os.path.join(a.run, "config.json"), os.path.join(out, "config.json"))
    shutil.copyfile(os.path.join(a.run, "eval.csv"), os.path.join(out, "eval.csv"))
    subsample_csv(os.path.join(a.run, "steps.csv"), os.path.join(out, "steps.csv"), a.max_rows)
    shutil.copyfile(a.eval_json, os.path.join(out, "eval.json"))
    with open(os.path.join(out, "run.json"), "w", encoding="utf-8") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    print(f"save-run: wrote {out}")


if __name__ == "__main__":
    main()
