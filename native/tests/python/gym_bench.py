"""gymnasium's speed on this machine, for `native bench-envs --gym`.

Per model (frame skip 5, the same as macaw's families), environment steps per second of
gymnasium's own `step` (unwrapped env, uniform random actions, reset every 200 steps) and of
bare `mujoco.mj_step(m, d, nstep=5)` from Python with the action written to `ctrl`; the
best of --repeat rounds.
Prints one JSON object keyed by the macaw family that uses the model.
"""

import argparse
import json
import os
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")
import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402

FRAME_SKIP = 5
# Walker-Params runs at the timing of the rand_param_envs commit the reference pins: timestep
# 0.004 (gymnasium's walker2d.xml says 0.002) and frame skip 4, dt 0.016.
WALKER_TIMESTEP = 0.004
WALKER_FRAME_SKIP = 4
EPISODE = 200


def make(kind):
    if kind == "walker2d":
        assets = os.path.join(os.path.dirname(gym.__file__), "envs", "mujoco", "assets")
        env = gym.make("Walker2d-v5", xml_file=os.path.join(assets, "walker2d.xml"), frame_skip=WALKER_FRAME_SKIP)
        env.unwrapped.model.opt.timestep = WALKER_TIMESTEP
    elif kind == "ant":
        env = gym.make("Ant-v5", frame_skip=FRAME_SKIP)
    else:
        env = gym.make("HalfCheetah-v5", frame_skip=FRAME_SKIP)
    return env.unwrapped


def timed(seconds, episode):
    start = time.perf_counter()
    steps = 0
    rounds = 0
    while time.perf_counter() - start < seconds or rounds == 0:
        episode(rounds)
        steps += EPISODE
        rounds += 1
    return steps / (time.perf_counter() - start)


def bench(kind, seconds, repeat):
    u = make(kind)
    u.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (4096, u.model.nu))

    def env_episode(r):
        u.reset(seed=r)
        for t in range(EPISODE):
            u.step(actions[(r * EPISODE + t) % 4096])

    m, d = u.model, mujoco.MjData(u.model)

    def bare_episode(r):
        mujoco.mj_resetData(m, d)
        for t in range(EPISODE):
            d.ctrl[:] = actions[(r * EPISODE + t) % 4096]
            mujoco.mj_step(m, d, nstep=u.frame_skip)

    env_rate = bare_rate = 0.0
    for _ in range(max(1, repeat)):
        env_rate = max(env_rate, timed(seconds, env_episode))
        bare_rate = max(bare_rate, timed(seconds, bare_episode))
    return {"env": env_rate, "bare": bare_rate}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    out = {
        "gymnasium_version": gym.__version__,
        "cheetah-vel": bench("half_cheetah", args.seconds, args.repeat),
        "ant-dir": bench("ant", args.seconds, args.repeat),
        "walker-params": bench("walker2d", args.seconds, args.repeat),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
