//! MuJoCo: the library check, model loading and a small simulation wrapper.
//!
//! The library is MuJoCo 3.17.0 (the version mujoco-rs 7.0.0 binds), installed into
//! `.mujoco/lib` by `scripts/setup-mujoco.sh` and linked with an rpath by `native/build.rs`.
//! Everything here returns typed errors; nothing is passed to MuJoCo that could make it
//! stop the process (MuJoCo ends the program on its own errors).

use std::path::{Path, PathBuf};
use std::sync::Once;

use mujoco_rs::mujoco_c::{mjVERSION_HEADER, mj_version};
use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
use mujoco_rs::wrappers::mj_logging::{MjLogMessage, MjtLogLevel};

/// The MuJoCo version this crate is built and checked against.
pub const MUJOCO_VERSION: &str = "3.17.0";

/// Environment variable that overrides the folder with the MJCF files.
pub const MODELS_DIR_VAR: &str = "MACAW_MJCF_DIR";

/// Errors from the MuJoCo layer.
#[derive(Debug, thiserror::Error)]
pub enum MujocoError {
    /// The linked library is not [`MUJOCO_VERSION`].
    #[error(
        "the linked MuJoCo library is version {found}, but this build needs {MUJOCO_VERSION}: \
         delete .mujoco/ and run scripts/setup-mujoco.sh, then rebuild"
    )]
    WrongVersion {
        /// Version string of the linked library.
        found: String,
    },
    /// The MJCF file does not exist.
    #[error(
        "model file {} not found: pass --models-dir or set {MODELS_DIR_VAR} to the folder \
         holding half_cheetah.xml, ant.xml and walker2d.xml (models/mjcf in the repository)",
        path.display()
    )]
    ModelNotFound {
        /// The path that was looked for.
        path: PathBuf,
    },
    /// MuJoCo rejected the MJCF file.
    #[error("MuJoCo could not load {}: {message}", path.display())]
    LoadFailed {
        /// The MJCF file.
        path: PathBuf,
        /// MuJoCo's error message.
        message: String,
    },
    /// MuJoCo could not allocate the simulation data.
    #[error("MuJoCo could not allocate simulation data for {model}")]
    Allocation {
        /// The name given to [`Sim::new`].
        model: String,
    },
    /// The model has no body of the requested name.
    #[error("model {model} has no body named '{body}'")]
    MissingBody {
        /// The name given to [`Sim::new`].
        model: String,
        /// The body name that was looked up.
        body: String,
    },
}

/// The version string reported by the linked library.
pub fn linked_version() -> String {
    mujoco_rs::mujoco_version().to_string()
}

/// Checks that the linked library is the one this crate was written for. mujoco-rs itself
/// panics on a mismatch; calling this first turns that into an error with the fix.
pub fn check_library() -> Result<(), MujocoError> {
    // SAFETY: mj_version is a pure query without arguments.
    let found = unsafe { mj_version() } as u32;
    if found != mjVERSION_HEADER || linked_version() != MUJOCO_VERSION {
        return Err(MujocoError::WrongVersion {
            found: linked_version(),
        });
    }
    Ok(())
}

/// The folder with the MJCF models: `$MACAW_MJCF_DIR` if set, otherwise the repository's
/// `models/mjcf` (found from this crate's source location).
pub fn default_models_dir() -> PathBuf {
    match std::env::var_os(MODELS_DIR_VAR) {
        Some(dir) => PathBuf::from(dir),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mjcf"),
    }
}

static LOG_SETUP: Once = Once::new();

/// MuJoCo's warnings and errors go to stderr instead of MuJoCo's default (stdout plus a
/// MUJOCO_LOG.TXT in the working directory); info and debug messages are dropped, and so is
/// the one known, harmless warning of our models (the gym HalfCheetah's `settotalmass`,
/// kept so that the model stays identical to gym's).
fn log_handler(msg: &MjLogMessage) {
    let level = msg.level();
    if level != MjtLogLevel::mjLOG_WARNING && level != MjtLogLevel::mjLOG_ERROR {
        return;
    }
    let subject = msg.subject();
    if level == MjtLogLevel::mjLOG_WARNING && subject.contains("settotalmass") {
        return;
    }
    let body = msg.body().unwrap_or("");
    eprintln!("MuJoCo {:?}: {subject} {body}", msg.level());
}

fn init_logging() {
    LOG_SETUP.call_once(|| {
        // SAFETY: every use of MuJoCo in this crate goes through `load_model`, which runs
        // this Once first, so no other thread is inside MuJoCo while the handler is set.
        unsafe { mujoco_rs::logging::set_log_handler(log_handler) };
    });
}

/// Loads an MJCF file after checking that it exists and that the library is the right one.
pub fn load_model(path: &Path) -> Result<MjModel, MujocoError> {
    if !path.is_file() {
        return Err(MujocoError::ModelNotFound {
            path: path.to_path_buf(),
        });
    }
    check_library()?;
    init_logging();
    MjModel::from_xml(path).map_err(|e| MujocoError::LoadFailed {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// One simulation: a model (owned, so that task parameters can be written into it) and its
/// data, stepped `frame_skip` physics steps per environment step.
#[derive(Debug)]
pub struct Sim {
    data: MjData<Box<MjModel>>,
    frame_skip: usize,
    name: String,
}

impl Sim {
    /// Wraps `model` with freshly allocated data; `name` labels its errors.
    pub fn new(model: MjModel, frame_skip: usize, name: &str) -> Result<Self, MujocoError> {
        let data = MjData::try_new(Box::new(model)).map_err(|_| MujocoError::Allocation {
            model: name.to_string(),
        })?;
        Ok(Self {
            data,
            frame_skip,
            name: name.to_string(),
        })
    }

    /// The label given to [`Sim::new`].
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The model, including any task parameters written into it.
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }
    /// Mutable model access for writing parameters in place (masses, friction, ...).
    ///
    /// Only value arrays may be changed through this; sizes and index tables must stay as
    /// they are (see `MjData::model_mut`).
    pub(crate) fn model_values_mut(&mut self) -> &mut MjModel {
        // SAFETY: callers only overwrite numeric parameter arrays element by element
        // (body_mass, body_inertia, geom_friction, dof_damping); no size, address or index
        // changes, so the data stays consistent with the model.
        unsafe { self.data.model_mut() }
    }
    /// The simulation data (state, contacts, derived quantities).
    pub fn data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }
    /// Number of generalised coordinates (length of `qpos`).
    pub fn nq(&self) -> usize {
        self.model().ffi().nq as usize
    }
    /// Number of degrees of freedom (length of `qvel`).
    pub fn nv(&self) -> usize {
        self.model().ffi().nv as usize
    }
    /// Number of actuators (length of the controls).
    pub fn nu(&self) -> usize {
        self.model().ffi().nu as usize
    }
    /// Physics steps per environment step.
    pub fn frame_skip(&self) -> usize {
        self.frame_skip
    }
    /// Physics timestep in seconds.
    pub fn timestep(&self) -> f64 {
        self.model().opt().timestep
    }
    /// Duration of one environment step: timestep * frame_skip.
    pub fn dt(&self) -> f64 {
        self.timestep() * self.frame_skip as f64
    }
    /// Generalised coordinates of the current state.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }
    /// Generalised velocities of the current state.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }
    /// The model's reference configuration (`qpos0`), which resets add noise to.
    pub fn qpos0(&self) -> &[f64] {
        self.model().qpos0()
    }
    /// Index of the body named `body`, or [`MujocoError::MissingBody`].
    pub fn body_id(&self, body: &str) -> Result<usize, MujocoError> {
        self.model()
            .name_to_id(MjtObjBase::mjOBJ_BODY, body)
            .ok_or_else(|| MujocoError::MissingBody {
                model: self.name.clone(),
                body: body.to_string(),
            })
    }
    /// Cartesian position of a body's frame (what gym's `get_body_com` returns).
    pub fn body_xpos(&self, body: usize) -> [f64; 3] {
        self.data.xpos()[body]
    }

    /// Starts from a given state the way gymnasium's `reset` + `set_state` do:
    /// `mj_resetData`, write qpos and qvel, `mj_forward`. The caller checks the lengths.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
    }

    /// Writes the controls (f32 -> f64) and runs `frame_skip` calls of `mj_step`.
    /// The caller checks the length and finiteness of `ctrl`.
    pub fn step(&mut self, ctrl: &[f32]) {
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(ctrl) {
            *c = f64::from(a);
        }
        for _ in 0..self.frame_skip {
            self.data.step();
        }
    }

    /// Computes `cacc`, `cfrc_int` and `cfrc_ext` for the current state (MuJoCo 2 and
    /// later no longer do this inside `mj_step`).
    pub fn rne_post_constraint(&mut self) {
        self.data.rne_post_constraint();
    }

    /// External (contact) force on each body: 6 values, torque then force, in MuJoCo's
    /// com-based coordinates; filled by [`Sim::rne_post_constraint`].
    pub fn cfrc_ext(&self) -> &[[f64; 6]] {
        self.data.cfrc_ext()
    }
}
