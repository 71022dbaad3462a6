//! The task families' numbers for the demo page, taken from the core: the page simulates
//! Cheetah-Vel and Cheetah-Dir ([`macaw_core::families`]) and draws the point-goal family
//! ([`macaw_core::synthetic::PointGoal`]) with these, not with copies, so that it cannot drift
//! from the environments native trains and evaluates on.

use macaw_core::families::{cheetah, EPISODE_LEN};
use macaw_core::synthetic::PointGoal;

#[cfg(target_family = "wasm")]
use wasm_bindgen::prelude::*;

/// The families as JSON, for `JSON.parse` in the page:
///
/// - `cheetah`: what Cheetah-Vel and Cheetah-Dir share: `obsDim`, `actDim`, `frameSkip`,
///   `episodeLen`, `ctrlCost` (the weight of |a|^2 in the reward), `resetQposNoise`,
///   `resetQvelStd`;
/// - `cheetahVel`: `numTasks`, `testTasks` (the held-out split) and `goalVelocities` (per
///   task, in m/s);
/// - `cheetahDir`: `numTasks`, `testTasks` (both tasks) and `directions` (per task, +1 or -1);
/// - `pointGoal`: `tasks`, `radius`, `speed`, `horizon` of the default family and its
///   `testTasks`.
#[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = taskFamilies))]
pub fn task_families() -> String {
    let point = PointGoal::default();
    serde_json::json!({
        "cheetah": {
            "obsDim": cheetah::OBS_DIM,
            "actDim": cheetah::ACT_DIM,
            "frameSkip": cheetah::FRAME_SKIP,
            "episodeLen": EPISODE_LEN,
            "ctrlCost": cheetah::CTRL_COST,
            "resetQposNoise": cheetah::RESET_QPOS_NOISE,
            "resetQvelStd": cheetah::RESET_QVEL_STD,
        },
        "cheetahVel": {
            "numTasks": cheetah::NUM_VEL_TASKS,
            "testTasks": cheetah::VEL_TEST,
            "goalVelocities": (0..cheetah::NUM_VEL_TASKS)
                .map(cheetah::goal_velocity)
                .collect::<Vec<_>>(),
        },
        "cheetahDir": {
            "numTasks": cheetah::NUM_DIR_TASKS,
            "testTasks": (0..cheetah::NUM_DIR_TASKS).collect::<Vec<_>>(),
            "directions": (0..cheetah::NUM_DIR_TASKS)
                .map(cheetah::direction)
                .collect::<Vec<_>>(),
        },
        "pointGoal": {
            "tasks": point.tasks,
            "radius": point.radius,
            "speed": point.speed,
            "horizon": point.horizon,
            "testTasks": point.test_tasks(),
        },
    })
    .to_string()
}
