//! A physics-free task family for tests and the quick start: a point in the plane must reach
//! one of many goals on a circle. The goal is not observed (observation = position), so the
//! policy has to infer it from the rewards in the task's offline data. Behaviour data comes
//! from a scripted controller whose noise falls over its "lifetime", so each buffer holds
//! poor to good behaviour, like the replay buffer of a learning agent.

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

use crate::actor::{Actor, Adapter};
use crate::batch::{sample_meta_batch, MetaBatch, TaskBatch, TaskBuffer, Trajectory};
use crate::error::MacawError;

/// The point-robot goal family.
#[derive(Clone, Debug, PartialEq)]
pub struct PointGoal {
    /// Number of goals (tasks), evenly spaced on the circle.
    pub tasks: usize,
    /// Radius of the circle.
    pub radius: f32,
    /// Displacement per unit action per step.
    pub speed: f32,
    /// Steps per episode.
    pub horizon: usize,
}

impl Default for PointGoal {
    fn default() -> Self {
        Self {
            tasks: 40,
            radius: 1.0,
            speed: 0.1,
            horizon: 20,
        }
    }
}

/// Observation size (position).
pub const OBS_DIM: usize = 2;
/// Action size (velocity command in [-1, 1]^2).
pub const ACT_DIM: usize = 2;

impl PointGoal {
    /// The goal of a task.
    pub fn goal(&self, task: usize) -> [f32; 2] {
        let angle = std::f32::consts::TAU * task as f32 / self.tasks as f32;
        [self.radius * angle.cos(), self.radius * angle.sin()]
    }

    /// Held-out tasks: every fourth.
    pub fn test_tasks(&self) -> Vec<usize> {
        (0..self.tasks).filter(|t| t % 4 == 2).collect()
    }

    /// Training tasks: the others.
    pub fn train_tasks(&self) -> Vec<usize> {
        (0..self.tasks).filter(|t| t % 4 != 2).collect()
    }

    /// One step: new position and reward (minus the distance to the goal after the step).
    pub fn step(&self, task: usize, pos: [f32; 2], action: &[f32]) -> ([f32; 2], f32) {
        let g = self.goal(task);
        let a = [action[0].clamp(-1.0, 1.0), action[1].clamp(-1.0, 1.0)];
        let p = [pos[0] + self.speed * a[0], pos[1] + self.speed * a[1]];
        let d = ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2)).sqrt();
        (p, -d)
    }

    /// Return of one deterministic episode from the origin.
    pub fn rollout(&self, task: usize, actor: &mut Actor) -> Result<f32, MacawError> {
        let mut pos = [0.0f32; 2];
        let mut ret = 0.0;
        let mut act = [0.0f32; 2];
        for _ in 0..self.horizon {
            actor.act_into(&pos, &mut act)?;
            let (p, r) = self.step(task, pos, &act);
            pos = p;
            ret += r;
        }
        Ok(ret)
    }

    /// Offline data of one task: `trajectories` episodes of a scripted controller that heads
    /// for the goal with a probability, and otherwise in a random direction, that rises from
    /// 0 to 1 over the episodes, plus Gaussian action noise of standard deviation 0.3.
    pub fn behaviour_buffer(
        &self,
        task: usize,
        trajectories: usize,
        gamma: f64,
        seed: u64,
    ) -> TaskBuffer {
        let mut rng = rand::rngs::StdRng::seed_from_u64(
            seed ^ (task as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let mut buf = TaskBuffer::new(OBS_DIM, ACT_DIM);
        let g = self.goal(task);
        for j in 0..trajectories {
            let skill = j as f32 / (trajectories.max(2) - 1) as f32;
            let mut pos = [
                0.05 * rng.sample::<f32, _>(StandardNormal),
                0.05 * rng.sample::<f32, _>(StandardNormal),
            ];
            let wander: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let mut traj = Trajectory::default();
            for _ in 0..self.horizon {
                let to_goal = [g[0] - pos[0], g[1] - pos[1]];
                let dist = (to_goal[0].powi(2) + to_goal[1].powi(2)).sqrt().max(1e-6);
                let gain = (dist / self.speed).min(1.0);
                let dir = if rng.random::<f32>() < skill {
                    [gain * to_goal[0] / dist, gain * to_goal[1] / dist]
                } else {
                    [wander.cos(), wander.sin()]
                };
                let noise: [f32; 2] = [
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                ];
                let a = [
                    (dir[0] + 0.3 * noise[0]).clamp(-1.0, 1.0),
                    (dir[1] + 0.3 * noise[1]).clamp(-1.0, 1.0),
                ];
                let (p, r) = self.step(task, pos, &a);
                traj.obs.push(pos.to_vec());
                traj.actions.push(a.to_vec());
                traj.rewards.push(r);
                pos = p;
            }
            traj.last_obs = pos.to_vec();
            buf.push(&traj, gamma)
                .expect("well-formed synthetic trajectory");
        }
        buf
    }
}

/// The quick start: meta-train on the training goals, then compare on the held-out goals the
/// adapted policy, the unadapted meta-policy and a multi-task policy trained on the same data.
#[derive(Clone, Debug)]
pub struct QuickStart {
    /// Task family.
    pub family: PointGoal,
    /// MACAW configuration (small networks; see [`QuickStart::default`]).
    pub config: crate::config::MacawConfig,
    /// Meta-training steps.
    pub meta_steps: usize,
    /// Training steps of the multi-task baseline (each on the same number of tasks).
    pub multitask_steps: usize,
    /// Behaviour episodes per task.
    pub trajectories_per_task: usize,
    /// Seed of data, initialisation and sampling.
    pub seed: u64,
}

impl Default for QuickStart {
    fn default() -> Self {
        let mut config = crate::config::MacawConfig::default();
        config.net.hidden = vec![32, 32];
        config.net.head_hidden = vec![16];
        config.net.latent_dim = 16;
        config.inner.batch_size = 64;
        config.outer.batch_size = 64;
        config.inner.step_size_init = 1e-2;
        config.outer.value_lr = 1e-3;
        config.outer.policy_lr = 1e-3;
        config.outer.adaptation_lr = 1e-3;
        Self {
            family: PointGoal::default(),
            config,
            meta_steps: 600,
            multitask_steps: 600,
            trajectories_per_task: 50,
            seed: 0,
        }
    }
}

/// Mean returns on the held-out tasks.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct QuickStartReport {
    /// Adapted MACAW policy (one value and one policy step on each test task's data).
    pub adapted: f32,
    /// The meta-policy without adaptation.
    pub unadapted: f32,
    /// Multi-task policy trained on the pooled training data.
    pub multitask: f32,
    /// Adapted return per test task.
    pub adapted_per_task: Vec<f32>,
    /// The last meta-step's losses.
    pub last_step: crate::meta::MetaReport,
}

/// The offline data of a quick start: one buffer per task of the family, and the training
/// tasks' buffers.
#[derive(Clone, Debug)]
pub struct QuickStartData {
    /// Every task's buffer, indexed by task.
    pub buffers: Vec<TaskBuffer>,
    /// The training tasks' buffers, in the order of [`PointGoal::train_tasks`].
    pub train: Vec<TaskBuffer>,
}

/// The CPU backend the quick start runs on.
type B = crate::backend::Cpu;

impl QuickStart {
    /// Behaviour data of every task (`trajectories_per_task` episodes each).
    pub fn offline_data(&self) -> QuickStartData {
        let f = &self.family;
        let gamma = self.config.loss.gamma;
        let buffers: Vec<TaskBuffer> = (0..f.tasks)
            .map(|t| f.behaviour_buffer(t, self.trajectories_per_task, gamma, self.seed))
            .collect();
        let train = f
            .train_tasks()
            .iter()
            .map(|&t| buffers[t].clone())
            .collect();
        QuickStartData { buffers, train }
    }

    /// A freshly initialised model and the meta-learner that trains it.
    pub fn new_model(
        &self,
    ) -> Result<(crate::model::MacawModel<B>, crate::meta::MetaLearner<B>), MacawError> {
        let model = crate::model::MacawModel::<B>::init(
            "point-goal",
            OBS_DIM,
            ACT_DIM,
            self.config.clone(),
            self.seed,
            &Default::default(),
        )?;
        let learner = crate::meta::MetaLearner::new(
            model.layout.clone(),
            self.config.clone(),
            model.params.clone(),
        )?;
        Ok((model, learner))
    }

    /// The generator of every minibatch (meta-training, the baseline, the evaluation batches).
    pub fn sampling_rng(&self) -> rand::rngs::StdRng {
        rand::rngs::StdRng::seed_from_u64(self.seed.wrapping_add(1))
    }

    /// One meta-batch of the training tasks at the configuration's sizes: `tasks_per_step`
    /// tasks, an inner and an outer batch for each.
    pub fn sample(
        &self,
        data: &QuickStartData,
        rng: &mut rand::rngs::StdRng,
    ) -> Result<MetaBatch, MacawError> {
        let c = &self.config;
        sample_meta_batch(
            &data.train,
            c.outer.tasks_per_step,
            c.inner.batch_size,
            c.outer.batch_size,
            rng,
        )
    }

    /// The multi-task baseline: one policy and value function trained for
    /// `multitask_steps` on the training tasks' outer batches, with `model`'s layout.
    pub fn multitask_baseline(
        &self,
        data: &QuickStartData,
        model: &crate::model::MacawModel<B>,
        rng: &mut rand::rngs::StdRng,
    ) -> Result<crate::model::MacawModel<B>, MacawError> {
        let device = Default::default();
        let mut mt = crate::baseline::MultiTaskLearner::<B>::new(
            model.layout.clone(),
            self.config.clone(),
            crate::params::Params::init(&model.layout, self.seed, &device),
        );
        for _ in 0..self.multitask_steps {
            let MetaBatch { outer, .. } = self.sample(data, rng)?;
            mt.step(&TaskBatch::<B>::from_host(&outer, &device)?);
        }
        Ok(crate::model::MacawModel {
            params: mt.params.clone(),
            ..model.clone()
        })
    }

    /// Mean returns on the held-out tasks: `model` adapted on an inner batch of each task's
    /// data, `model` unadapted, and `multitask`; `last` is the last meta-step's report.
    pub fn evaluate(
        &self,
        data: &QuickStartData,
        model: &crate::model::MacawModel<B>,
        multitask: &crate::model::MacawModel<B>,
        last: crate::meta::MetaReport,
        rng: &mut rand::rngs::StdRng,
    ) -> Result<QuickStartReport, MacawError> {
        let f = &self.family;
        let n_in = self.config.inner.batch_size;
        let (mut adapted, mut unadapted, mut multitask_sum) = (Vec::new(), 0.0, 0.0);
        let adapter = Adapter::new(model.clone());
        let mut meta_actor = Actor::meta(model);
        let mut mt_actor = Actor::meta(multitask);
        let test = f.test_tasks();
        for &t in &test {
            let buffer = &data.buffers[t];
            let batch = buffer.gather(&buffer.uniform_indices(n_in, rng));
            let mut actor = adapter.adapt(&batch)?;
            adapted.push(f.rollout(t, &mut actor)?);
            unadapted += f.rollout(t, &mut meta_actor)?;
            multitask_sum += f.rollout(t, &mut mt_actor)?;
        }
        let n = test.len() as f32;
        Ok(QuickStartReport {
            adapted: adapted.iter().sum::<f32>() / n,
            unadapted: unadapted / n,
            multitask: multitask_sum / n,
            adapted_per_task: adapted,
            last_step: last,
        })
    }
}
