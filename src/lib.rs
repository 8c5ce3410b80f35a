//! walker: teach a simulated biped to walk with MuJoCo, PPO and the Natural Actor-Critic.
#![deny(unsafe_code)]

pub mod env;
pub mod mujoco;
pub mod rng;
