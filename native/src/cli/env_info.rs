//! `native env-info`: each family's dimensions, timing, tasks and train/test split.

use std::path::Path;

use anyhow::Result;
use clap::Args;
use serde_json::json;

use super::values::env_parser;
use crate::envs::{self, EnvName, MujocoEnv};
use crate::mujoco;

/// Arguments of `native env-info`.
#[derive(Args, Debug, Clone)]
pub struct EnvInfoArgs {
    /// Only this family.
    #[arg(long, value_parser = env_parser())]
    pub env: Option<EnvName>,
    /// Print the task parameters of every task too.
    #[arg(long)]
    pub tasks: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `native env-info`.
pub fn run(dir: &Path, a: &EnvInfoArgs) -> Result<()> {
    let names = match a.env {
        Some(e) => vec![e.mujoco()?],
        None => MujocoEnv::ALL.to_vec(),
    };
    let mut out = Vec::new();
    for name in names {
        let env = envs::make(name, dir, 0)?;
        let split = env.split();
        let mut info = json!({
            "env": name.as_str(),
            "model_file": name.model_file(),
            "obs_dim": env.obs_dim(),
            "act_dim": env.act_dim(),
            "nq": env.nq(),
            "nv": env.nv(),
            "frame_skip": name.frame_skip(),
            "dt": env.dt(),
            "episode_len": envs::EPISODE_LEN,
            "num_tasks": env.num_tasks(),
            "train_tasks": split.train,
            "test_tasks": split.test,
        });
        if a.tasks {
            let params = (0..env.num_tasks())
                .map(|t| env.task_params_of(t))
                .collect::<Result<Vec<_>, _>>()?;
            info["task_params"] = serde_json::to_value(params)?;
        }
        out.push(info);
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("MuJoCo {}", mujoco::linked_version());
    for e in &out {
        println!(
            "{:<16} obs {:>2}  act {}  nq {:>2}  nv {:>2}  frame skip {}  dt {}  episode {}  tasks {}",
            e["env"].as_str().unwrap_or(""),
            e["obs_dim"],
            e["act_dim"],
            e["nq"],
            e["nv"],
            e["frame_skip"],
            e["dt"],
            e["episode_len"],
            e["num_tasks"],
        );
        println!("{:<16} train {}", "", e["train_tasks"]);
        println!("{:<16} test  {}", "", e["test_tasks"]);
        if let Some(p) = e.get("task_params").and_then(|p| p.as_array()) {
            for (t, v) in p.iter().enumerate() {
                println!("{:<16} task {t}: {v}", "");
            }
        }
    }
    Ok(())
}
