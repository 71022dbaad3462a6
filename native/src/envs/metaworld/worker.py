"""Meta-World worker of macaw's `native` crate.

`native` starts one of these per core (`python -u -c <this file> <benchmark seed> <slots>`)
and speaks a compact binary protocol with it over stdin/stdout. The worker owns `slots`
environment slots; every request carries data for all of them, so one round trip steps
every environment the worker owns.

Frames (all integers and floats little-endian):
  request:  op u8, length u32, payload
  response: status u8 (0 ok, 1 error), length u32, payload (on error: a UTF-8 message)

Ops:
  HELLO (0):  -> version u32, obs_dim u32, act_dim u32, train u32, test u32, setups u32,
                 then the class names, UTF-8, one per line (train classes, then test)
  RESET (1):  per slot: task u32, setup u32, seed u64
              -> per slot: observation (obs_dim f64)
  STEP (2):   per slot: action (act_dim f32)
              -> per slot: observation (obs_dim f64), reward f64, success f64
  EXPERT (3): -> per slot: the scripted expert's action for the current observation with
                 the goal filled in (ML45 hides it from the agent), act_dim f64, not clipped
  ECHO (4):   any number of f32 -> the same numbers as f64 (tests the codec)
  CLOSE (5):  -> empty; the worker exits

Task t < train is setup `setup` of train class t; t >= train is test class t - train. The
setups are those of `metaworld.ML45(seed)` (50 per class), cached under
`sys.prefix/macaw-cache/` because building ML45 takes most of a minute.
"""

import os
import pickle
import struct
import sys
import tempfile
import traceback

VERSION = 1
HELLO, RESET, STEP, EXPERT, ECHO, CLOSE = range(6)


def read_exact(stream, n):
    buf = b""
    while len(buf) < n:
        chunk = stream.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return buf


def send(out, status, payload):
    out.write(struct.pack("<BI", status, len(payload)))
    out.write(payload)
    out.flush()


def load_setups(seed):
    """{class name: [Task]} for train and test classes of ML45(seed), and the class order."""
    cache_dir = os.path.join(sys.prefix, "macaw-cache")
    path = os.path.join(cache_dir, "ml45-seed%d.pkl" % seed)
    if os.path.exists(path):
        with open(path, "rb") as f:
            return pickle.load(f)
    import metaworld

    ml = metaworld.ML45(seed=seed)
    train = list(ml.train_classes)
    test = list(ml.test_classes)
    setups = {n: [t for t in ml.train_tasks if t.env_name == n] for n in train}
    setups.update({n: [t for t in ml.test_tasks if t.env_name == n] for n in test})
    cached = {"train": train, "test": test, "setups": setups}
    os.makedirs(cache_dir, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=cache_dir)
    with os.fdopen(fd, "wb") as f:
        pickle.dump(cached, f)
    os.replace(tmp, path)
    return cached


class Slot:
    """One environment slot: an environment per class (made on first use), the current one."""

    def __init__(self, classes):
        self.classes = classes
        self.envs = {}
        self.experts = {}
        self.env = None
        self.expert = None
        self.obs = None

    def expert_action(self):
        # ML45 hides the goal from the agent (the last 3 numbers are zero): the task is to
        # be inferred from rewards. The scripted experts need it, so they see it.
        full = self.obs.copy()
        full[36:39] = self.env._get_pos_goal()
        return self.expert.get_action(full)

    def reset(self, name, task, seed):
        if name not in self.envs:
            from metaworld.policies import ENV_POLICY_MAP

            self.envs[name] = self.classes[name]()
            self.experts[name] = ENV_POLICY_MAP[name]()
        self.env = self.envs[name]
        self.expert = self.experts[name]
        self.env.set_task(task)
        self.obs, _ = self.env.reset(seed=seed)
        return self.obs


def main():
    seed, nslots = int(sys.argv[1]), int(sys.argv[2])
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    # Everything the libraries print goes to stderr: stdout carries frames only.
    sys.stdout = sys.stderr
    try:
        import warnings

        import numpy as np

        warnings.filterwarnings("ignore")
        import metaworld  # noqa: F401
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    except Exception as e:  # the package is missing or broken
        send(out, 1, ("cannot import metaworld: %s" % e).encode())
        return 1
    cached = load_setups(seed)
    names = cached["train"] + cached["test"]
    setups = [cached["setups"][n] for n in names]
    slots = [Slot(ALL_V3_ENVIRONMENTS) for _ in range(nslots)]
    obs_dim, act_dim = 39, 4

    while True:
        header = read_exact(inp, 5)
        if header is None:
            return 0  # native closed the pipe
        op, n = struct.unpack("<BI", header)
        payload = read_exact(inp, n)
        if payload is None:
            return 0
        try:
            if op == HELLO:
                counts = struct.pack(
                    "<6I", VERSION, obs_dim, act_dim, len(cached["train"]),
                    len(cached["test"]), len(setups[0]))
                send(out, 0, counts + "\n".join(names).encode())
            elif op == RESET:
                rows = struct.iter_unpack("<IIQ", payload)
                obs = []
                for slot, (task, setup, s) in zip(slots, rows):
                    if task >= len(names):
                        raise ValueError("no task %d: there are %d" % (task, len(names)))
                    if setup >= len(setups[task]):
                        raise ValueError("task %d has no setup %d" % (task, setup))
                    obs.append(slot.reset(names[task], setups[task][setup], s))
                send(out, 0, np.asarray(obs, dtype="<f8").tobytes())
            elif op == STEP:
                actions = np.frombuffer(payload, dtype="<f4").reshape(nslots, act_dim)
                rows = []
                for slot, a in zip(slots, actions):
                    if slot.env is None:
                        raise ValueError("step before reset")
                    o, r, _, _, info = slot.env.step(a.astype(np.float64))
                    slot.obs = o
                    rows.append(np.concatenate([o, [r, info["success"]]]))
                send(out, 0, np.asarray(rows, dtype="<f8").tobytes())
            elif op == EXPERT:
                acts = [s.expert_action() for s in slots]
                send(out, 0, np.asarray(acts, dtype="<f8").tobytes())
            elif op == ECHO:
                send(out, 0, np.frombuffer(payload, dtype="<f4").astype("<f8").tobytes())
            elif op == CLOSE:
                send(out, 0, b"")
                return 0
            else:
                raise ValueError("unknown op %d" % op)
        except Exception as e:
            traceback.print_exc(file=sys.stderr)
            send(out, 1, ("%s: %s" % (type(e).__name__, e)).encode())


if __name__ == "__main__":
    sys.exit(main())
