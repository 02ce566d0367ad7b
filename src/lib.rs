//! # resdock
//!
//! Demonstration-guided residual reinforcement learning for a contact-rich, millimetre-tolerance
//! assembly task: a KUKA KR210 docking a large structural segment onto a fixed base.
//!
//! This facade crate re-exports the layer crates under short names, so that applications and the
//! examples can depend on one crate:
//!
//! | module | crate | layer |
//! |---|---|---|
//! | [`kinematics`] | `resdock-kinematics` | URDF → serial chain, FK, Jacobian, DLS IK |
//! | [`env`] | `resdock-env` | the MDP traits (`Env`, `VecEnv`, policies), parallel vector env, toy envs |
//! | [`physics`] | `resdock-physics` | the rapier docking scene (KR210 multibody, PD drives, contact) |
//! | [`diffusion`] | `resdock-diffusion` | the diffusion action-chunking base policy |
//! | [`residual`] | `resdock-residual` | what every residual learner shares: composition, evaluation, normaliser, dense passes |
//! | [`ppo`] | `resdock-ppo` | the PPO residual learner |
//! | [`offpolicy`] | `resdock-offpolicy` | off-policy residual learners (TD3 after ResFiT) |
//! | [`task`] | `resdock-task` | the docking MDP, action-hold reward, scripted expert, demonstrations |
//!
//! See `docs/ARCHITECTURE.md` for how the layers fit together.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub use resdock_diffusion as diffusion;
pub use resdock_env as env;
pub use resdock_kinematics as kinematics;
pub use resdock_offpolicy as offpolicy;
pub use resdock_physics as physics;
pub use resdock_ppo as ppo;
pub use resdock_residual as residual;
pub use resdock_task as task;
