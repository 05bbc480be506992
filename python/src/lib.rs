//! `crawler_gym._native`: the simulation and the policy files, for Python.
//!
//! The Python package (`crawler_gym/`) wraps these classes in Gymnasium's `Env` and `VectorEnv`.
//! Everything here is the Rust code the CLI runs: `host_trainer::env::Env` for the episodes and
//! `policy_core` for the state stack and the networks, so a trajectory from Python is the one
//! `host-trainer replay` plays for the same seed and actions.

mod arrays;
mod policy;
mod render;
mod world;

use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<world::Scenario>()?;
    m.add_class::<world::Env>()?;
    m.add_class::<world::VecEnv>()?;
    m.add_class::<policy::Policy>()?;
    m.add_function(wrap_pyfunction!(policy::write_weights, m)?)?;
    m.add_function(wrap_pyfunction!(world::episode_seed, m)?)?;
    m.add("N_ACTIONS", policy_core::N_ACTIONS)?;
    m.add("OBS_LEN", policy_core::OBS_LEN)?;
    m.add("STACK_LEN", policy_core::STACK_LEN)?;
    m.add("FIELD_NAMES", policy_core::observation::FIELD_NAMES.to_vec())?;
    let table: Vec<(f32, f32)> = policy_core::ACTION_TABLE.iter().map(|c| (c.right_rad_s, c.left_rad_s)).collect();
    m.add("ACTION_TABLE_RAD_S", table)?;
    Ok(())
}
