"""Reference trajectories from gymnasium for native/tests/gym_reference.rs.

For HalfCheetah, Ant and Walker2d (gymnasium's own model files; for Walker2d the classic
v2-v4 `walker2d.xml`, not `walker2d_v5.xml`) at macaw's timing (frame skip 5; the Walker
with timestep 0.004 and frame skip 4, as the reference's rand_param_envs): start from a
perturbed initial state, apply a fixed sequence of random actions with gymnasium's own
`step` (which runs mj_step frame-skip times and then mj_rnePostConstraint), and record
qpos/qvel after every step. From gymnasium's states it also computes, independently of the
Rust code, the observations, rewards and terminations of the MACAW task families as the
facts state them. Task parameters that the Rust side draws (the Ant direction, the Walker
parameter multipliers) come in through --params.

Usage: python gym_reference.py --params params.json --out reference.json
"""

import argparse
import json
import os
import warnings

import numpy as np

warnings.filterwarnings("ignore")
import gymnasium as gym  # noqa: E402

STEPS = 200
FRAME_SKIP = 5
# Walker-Params runs at the timing of the rand_param_envs commit the reference pins: timestep
# 0.004 (gymnasium's walker2d.xml says 0.002) and frame skip 4, dt 0.016.
WALKER_TIMESTEP = 0.004
WALKER_FRAME_SKIP = 4


def assets():
    return os.path.join(os.path.dirname(gym.__file__), "envs", "mujoco", "assets")


def make(kind):
    if kind == "half_cheetah":
        env = gym.make("HalfCheetah-v5", frame_skip=FRAME_SKIP)
    elif kind == "ant":
        env = gym.make("Ant-v5", frame_skip=FRAME_SKIP)
    elif kind == "walker2d":
        env = gym.make(
            "Walker2d-v5",
            xml_file=os.path.join(assets(), "walker2d.xml"),
            frame_skip=WALKER_FRAME_SKIP,
        )
        env.unwrapped.model.opt.timestep = WALKER_TIMESTEP
    else:
        raise ValueError(kind)
    return env.unwrapped


def run(kind, seed, qpos_noise, qvel_noise, params):
    u = make(kind)
    u.reset(seed=seed)
    if kind == "walker2d":
        s = params["walker_scales"]
        m = u.model
        m.body_mass[:] = m.body_mass * np.array(s["body_mass"])
        m.body_inertia[:] = m.body_inertia * np.array(s["body_inertia"])
        m.dof_damping[:] = m.dof_damping * np.array(s["dof_damping"])
        m.geom_friction[:] = m.geom_friction * np.array(s["geom_friction"])
    rng = np.random.default_rng(seed)
    qpos0 = u.init_qpos + rng.uniform(-qpos_noise, qpos_noise, u.model.nq)
    qvel0 = u.init_qvel + rng.uniform(-qvel_noise, qvel_noise, u.model.nv)
    u.set_state(qpos0, qvel0)
    nu = u.model.nu
    # float32 values, so the Rust side (f32 actions) applies exactly the same controls.
    actions = rng.uniform(-1.0, 1.0, (STEPS, nu)).astype(np.float32)
    dt = u.dt
    out = {
        "qpos0": qpos0.tolist(),
        "qvel0": qvel0.tolist(),
        "dt": dt,
        "actions": actions.astype(np.float64).tolist(),
        "qpos": [],
        "qvel": [],
        "obs": [],
        "terminated": [],
        "rewards": {},
        "contact_cost": [],
    }
    rewards = {}
    for t in range(STEPS):
        a = actions[t].astype(np.float64)
        x_before = float(u.data.qpos[0])
        com_before = np.array(u.get_body_com("torso"))
        u.step(a)
        qpos = u.data.qpos.copy()
        qvel = u.data.qvel.copy()
        com = np.array(u.get_body_com("torso"))
        sq = float(np.sum(np.square(a)))
        if kind == "half_cheetah":
            v_x = (qpos[0] - x_before) / dt
            rewards.setdefault("cheetah_dir", []).append(params["cheetah_dir"] * v_x - 0.05 * sq)
            rewards.setdefault("cheetah_vel", []).append(
                -abs(v_x - params["cheetah_vel_goal"]) - 0.05 * sq
            )
            obs = np.concatenate([qpos[1:], qvel, com])
            term = False
        elif kind == "ant":
            v_xy = (com - com_before)[:2] / dt
            th = params["ant_angle"]
            contact = 0.5 * 1e-3 * float(np.sum(np.square(np.clip(u.data.cfrc_ext, -1, 1))))
            out["contact_cost"].append(contact)
            r = v_xy[0] * np.cos(th) + v_xy[1] * np.sin(th) - 0.5 * sq - contact + 1.0
            rewards.setdefault("ant_dir", []).append(float(r))
            obs = np.concatenate([qpos[2:], qvel])
            state = np.concatenate([qpos, qvel])
            term = not (np.isfinite(state).all() and 0.2 <= qpos[2] <= 1.0)
        else:
            r = (qpos[0] - x_before) / dt + 1.0 - 1e-3 * sq
            rewards.setdefault("walker_params", []).append(float(r))
            obs = np.concatenate([qpos[1:], np.clip(qvel, -10, 10)])
            h, ang = qpos[1], qpos[2]
            term = not (0.8 < h < 2.0 and -1.0 < ang < 1.0)
        out["qpos"].append(qpos.tolist())
        out["qvel"].append(qvel.tolist())
        out["obs"].append(obs.tolist())
        out["terminated"].append(bool(term))
    out["rewards"] = {k: [float(x) for x in v] for k, v in rewards.items()}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--params", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    with open(args.params) as f:
        params = json.load(f)
    import mujoco

    result = {
        "mujoco_version": mujoco.__version__,
        "gymnasium_version": gym.__version__,
        "half_cheetah": run("half_cheetah", 11, 0.1, 0.1, params),
        "ant": run("ant", 12, 0.1, 0.1, params),
        "walker2d": run("walker2d", 13, 0.005, 0.005, params),
    }
    with open(args.out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
