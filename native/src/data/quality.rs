//! How good a task's offline data is, on the scale of the task itself: the return of uniform
//! random actions on the task (the floor), and the best and top-10 % trajectory returns of
//! its buffer (what the data can teach). `data info --quality` prints them per task, and
//! `report`'s normalised score, (R_adapted - R_random) / (R_best - R_random), uses the
//! random and best returns so that families with different scales read side by side.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::format::TaskData;
use crate::envs::{self, EnvName, Family, MujocoEnv, EPISODE_LEN};
use crate::record::{record_episode, SimplePolicy};

/// Random-action episodes averaged for [`TaskQuality::random`] unless asked otherwise.
pub const RANDOM_EPISODES: usize = 10;

/// The data quality of one task's buffer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskQuality {
    /// Task family.
    pub env: String,
    /// Task id.
    pub task: usize,
    /// Whole trajectories in the buffer.
    pub trajectories: usize,
    /// Mean return of uniform random actions over [`RANDOM_EPISODES`] episodes (seeds
    /// 0, 1, ...), `None` for families without a MuJoCo environment here.
    pub random: Option<f64>,
    /// Return of the buffer's best trajectory.
    pub best: f64,
    /// Mean return of the buffer's best tenth of trajectories (at least one).
    pub top10: f64,
}

/// Best and top-10 % mean of trajectory returns (`None` for no trajectories).
pub fn best_and_top10(returns: &[f64]) -> Option<(f64, f64)> {
    if returns.is_empty() {
        return None;
    }
    let mut sorted = returns.to_vec();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let k = (sorted.len() / 10).max(1);
    let top = sorted[..k].iter().sum::<f64>() / k as f64;
    Some((sorted[0], top))
}

/// Mean return of uniform random actions on `task` of `env` over `episodes` full episodes
/// (reset seeds 0..episodes; an episode that terminates early counts what it earned).
pub fn random_return(
    models_dir: &Path,
    env: MujocoEnv,
    task: usize,
    episodes: usize,
) -> anyhow::Result<f64> {
    let mut e = envs::make(env, models_dir, task)?;
    let mut total = 0.0;
    for seed in 0..episodes.max(1) {
        total += record_episode(e.as_mut(), seed as u64, EPISODE_LEN, SimplePolicy::Random)?
            .total_reward;
    }
    Ok(total / episodes.max(1) as f64)
}

/// The quality of one task file; the random return is simulated for MuJoCo families.
pub fn task_quality(
    models_dir: &Path,
    data: &TaskData,
    episodes: usize,
) -> anyhow::Result<TaskQuality> {
    let returns = data.trajectory_returns();
    let (best, top10) = best_and_top10(&returns).ok_or_else(|| {
        anyhow::anyhow!(
            "{} task {}: the buffer holds no whole trajectory",
            data.meta.env,
            data.meta.task
        )
    })?;
    let env: EnvName = data.meta.env.parse()?;
    // A random-action return needs an environment of its own: the MuJoCo families'.
    let random = match env.family() {
        Family::Mujoco(m) => Some(random_return(models_dir, m, data.meta.task, episodes)?),
        Family::MetaWorld => None,
    };
    Ok(TaskQuality {
        env: data.meta.env.clone(),
        task: data.meta.task,
        trajectories: returns.len(),
        random,
        best,
        top10,
    })
}

/// The table `data info --quality` prints: one line per task.
pub fn quality_lines(rows: &[TaskQuality]) -> Vec<String> {
    let mut lines = vec![format!(
        "{:<14} {:>5} {:>6}  {:>9} {:>9} {:>9}",
        "env", "task", "trajs", "random", "top10%", "best"
    )];
    for q in rows {
        lines.push(format!(
            "{:<14} {:>5} {:>6}  {:>9} {:>9.1} {:>9.1}",
            q.env,
            q.task,
            q.trajectories,
            q.random.map_or("-".into(), |r| format!("{r:.1}")),
            q.top10,
            q.best
        ));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_and_top_tenth() {
        let r: Vec<f64> = (0..20).map(|i| i as f64).collect();
        // 20 trajectories: the top tenth is the best two, 19 and 18.
        assert_eq!(best_and_top10(&r), Some((19.0, 18.5)));
        // Fewer than ten: the top "tenth" is the best one.
        assert_eq!(best_and_top10(&[3.0, -1.0, 7.0]), Some((7.0, 7.0)));
        assert_eq!(best_and_top10(&[]), None);
    }
}
