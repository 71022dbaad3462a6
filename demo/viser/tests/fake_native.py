"""Stands in for the native binary in the tests: `fake_native.py eval --model M [--env E]
--tasks K,.. [--rollouts N] --out DIR` copies the fixture pair of each task into DIR
under native eval's names; FAKE_NATIVE_EXIT makes it fail, FAKE_NATIVE_SKIP writes
nothing."""

import argparse
import os
import shutil
import sys
from pathlib import Path

FIXTURES = Path(__file__).resolve().parent / "fixtures"

p = argparse.ArgumentParser()
p.add_argument("command")
p.add_argument("--model", required=True)
p.add_argument("--env", default=None)
p.add_argument("--tasks", default="3")
p.add_argument("--rollouts", default=None)
p.add_argument("--out", required=True)
a = p.parse_args()
assert a.command == "eval", a.command
assert Path(a.model).is_file(), a.model
print("fake native eval", " ".join(sys.argv[1:]))
if os.environ.get("FAKE_NATIVE_EXIT"):
    sys.exit(int(os.environ["FAKE_NATIVE_EXIT"]))
if os.environ.get("FAKE_NATIVE_SKIP"):
    sys.exit(0)
for k in a.tasks.split(","):
    for f in FIXTURES.glob(f"*-task{k}-*.json"):
        if a.env is None or f.name.startswith(a.env + "-"):
            shutil.copy(f, Path(a.out) / f.name)
