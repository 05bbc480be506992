//! The crawler's policy, the same on a microcontroller and on the host.
//!
//! Data flows observation -> [`StateStack`] -> network ([`Mlp`]) -> [`Action`] -> [`TrackCommand`].
//! Nothing here allocates; encoding weights files needs the `alloc` feature.
#![no_std]

#[cfg(feature = "alloc")]
extern crate alloc;

pub mod action;
pub mod observation;
pub mod stack;

pub use action::{ACTION_TABLE, Action, N_ACTIONS, TRACK_SPEED_RAD_S, TrackCommand};
pub use nalgebra;
pub use observation::{OBS_LEN, Observation};
pub use stack::{INPUT_LEN, STACK_LEN, StateStack};
