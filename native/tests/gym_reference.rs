//! Our environments against gymnasium (MuJoCo 3.17.0 in both): from the same start state the
//! same actions must give the same trajectory (qpos, qvel within 1e-5 over 200 steps), and
//! our observations, rewards (Ant's contact cost included) and terminations must equal the
//! facts' formulas evaluated on gymnasium's states (native/tests/python/gym_reference.py).
//!
//! Needs the check venv: scripts/setup-python-check.sh.

use std::path::{Path, PathBuf};
use std::process::Command;

use native::envs::{self, MujocoEnv, TaskParams};
use serde_json::{json, Value};

const STATE_TOL: f64 = 1e-5;
const REWARD_TOL: f64 = 1e-6;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn models() -> PathBuf {
    repo_root().join("models/mjcf")
}

fn python() -> PathBuf {
    let py = repo_root().join(".venv-check/bin/python");
    assert!(
        py.is_file(),
        "{} not found: run scripts/setup-python-check.sh (creates .venv-check with \
         gymnasium and mujoco==3.17.0) before cargo test",
        py.display()
    );
    py
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("array").iter().map(floats).collect()
}

/// Runs the Python reference once for all three models.
fn reference(params: &Value) -> Value {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("gym_reference");
    std::fs::create_dir_all(&dir).unwrap();
    let params_path = dir.join("params.json");
    let out_path = dir.join("reference.json");
    std::fs::write(&params_path, params.to_string()).unwrap();
    let _ = std::fs::remove_file(&out_path);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/gym_reference.py");
    let status = Command::new(python())
        .arg(&script)
        .arg("--params")
        .arg(&params_path)
        .arg("--out")
        .arg(&out_path)
        .current_dir(&dir) // MuJoCo's Python bindings may leave a MUJOCO_LOG.TXT here
        .status()
        .expect("could not start the venv python");
    assert!(status.success(), "{} failed", script.display());
    let text = std::fs::read_to_string(&out_path).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        v["mujoco_version"], "3.17.0",
        "the venv must have mujoco==3.17.0"
    );
    v
}

struct Report {
    state: f64,
    reward: f64,
    obs: f64,
}

/// Replays gymnasium's start state and actions on our environment and compares.
fn compare(env: &mut dyn envs::Env, r: &Value, reward_key: &str) -> Report {
    let qpos0 = floats(&r["qpos0"]);
    let qvel0 = floats(&r["qvel0"]);
    let actions = rows(&r["actions"]);
    let qpos = rows(&r["qpos"]);
    let qvel = rows(&r["qvel"]);
    let obs = rows(&r["obs"]);
    let rewards = floats(&r["rewards"][reward_key]);
    let terminated: Vec<bool> = r["terminated"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_bool().unwrap())
        .collect();
    assert_eq!(actions.len(), 200);
    assert!(
        (env.dt() - r["dt"].as_f64().unwrap()).abs() < 1e-15,
        "dt differs"
    );

    env.set_state(&qpos0, &qvel0).unwrap();
    let mut rep = Report {
        state: 0.0,
        reward: 0.0,
        obs: 0.0,
    };
    for t in 0..actions.len() {
        let a: Vec<f32> = actions[t].iter().map(|&x| x as f32).collect();
        assert!(a.iter().zip(&actions[t]).all(|(&x, &y)| f64::from(x) == y));
        let s = env.step(&a).unwrap();
        rep.reward = rep.reward.max((s.reward - rewards[t]).abs());
        for (&o, &g) in s.obs.iter().zip(&obs[t]) {
            rep.obs = rep.obs.max((f64::from(o) - g).abs() / g.abs().max(1.0));
        }
        assert_eq!(
            s.terminated, terminated[t],
            "{reward_key}: termination at step {t}"
        );
        assert_eq!(s.obs.len(), obs[t].len());
        for (a, b) in env.qpos().iter().zip(&qpos[t]) {
            rep.state = rep.state.max((a - b).abs());
        }
        for (a, b) in env.qvel().iter().zip(&qvel[t]) {
            rep.state = rep.state.max((a - b).abs());
        }
    }
    eprintln!(
        "{reward_key}: max |dstate| {:e}, max |dreward| {:e}, max rel |dobs| {:e}",
        rep.state, rep.reward, rep.obs
    );
    rep
}

#[test]
fn trajectories_rewards_and_observations_match_gymnasium() {
    let dir = models();
    let mut cheetah_vel = envs::make(MujocoEnv::CheetahVel, &dir, 3).unwrap();
    let mut cheetah_dir = envs::make(MujocoEnv::CheetahDir, &dir, 1).unwrap();
    let mut ant = envs::make(MujocoEnv::AntDir, &dir, 6).unwrap();
    let mut walker = envs::make(MujocoEnv::WalkerParams, &dir, 12).unwrap();

    let TaskParams::Velocity { goal_velocity } = cheetah_vel.task_params() else {
        panic!("cheetah-vel has velocity tasks")
    };
    let TaskParams::Direction { direction } = cheetah_dir.task_params() else {
        panic!("cheetah-dir has direction tasks")
    };
    let TaskParams::Angle { angle } = ant.task_params() else {
        panic!("ant-dir has angle tasks")
    };
    let TaskParams::Physics(scales) = walker.task_params() else {
        panic!("walker-params has physics tasks")
    };
    let params = json!({
        "cheetah_vel_goal": goal_velocity,
        "cheetah_dir": direction,
        "ant_angle": angle,
        "walker_scales": scales,
    });
    let reference = reference(&params);

    let reports = [
        compare(
            cheetah_vel.as_mut(),
            &reference["half_cheetah"],
            "cheetah_vel",
        ),
        compare(
            cheetah_dir.as_mut(),
            &reference["half_cheetah"],
            "cheetah_dir",
        ),
        compare(ant.as_mut(), &reference["ant"], "ant_dir"),
        compare(walker.as_mut(), &reference["walker2d"], "walker_params"),
    ];
    for (rep, name) in
        reports
            .iter()
            .zip(["cheetah-vel", "cheetah-dir", "ant-dir", "walker-params"])
    {
        assert!(
            rep.state <= STATE_TOL,
            "{name}: state differs by {:e}",
            rep.state
        );
        assert!(
            rep.reward <= REWARD_TOL,
            "{name}: reward differs by {:e}",
            rep.reward
        );
        // Observations are f32: relative rounding about 6e-8.
        assert!(
            rep.obs <= 1e-6,
            "{name}: observation differs by {:e}",
            rep.obs
        );
    }

    // The contact cost is really exercised: gymnasium's cfrc_ext is non-zero on many steps,
    // and our rewards agree with a formula that includes it.
    let contact = floats(&reference["ant"]["contact_cost"]);
    let nonzero = contact.iter().filter(|&&c| c > 1e-6).count();
    assert!(nonzero > 20, "only {nonzero} steps with a contact cost");
    // The walker trajectory covers termination and the randomised model matters: the
    // reference terminates somewhere in the 200 steps.
    let term = reference["walker2d"]["terminated"].as_array().unwrap();
    assert!(term.iter().any(|b| b.as_bool() == Some(true)));
}
