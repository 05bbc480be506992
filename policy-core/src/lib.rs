//! The crawler's policy, the same on a microcontroller and on the host.
//!
//! Data flows [`Observation`] -> [`StateStack`] -> [`Network`] -> [`Action`] -> [`TrackCommand`];
//! [`Policy`] ties the steps together. Nothing here allocates: a [`Network`] borrows its arrays
//! from the weights file. Writing weights files and quantising needs the `alloc` feature.
#![no_std]

#[cfg(feature = "alloc")]
extern crate alloc;

pub mod action;
mod checksum;
#[cfg(feature = "alloc")]
pub mod encode;
pub mod f32_kernel;
pub mod golden;
pub mod int8_kernel;
pub mod link;
pub mod mirror;
pub mod network;
pub mod observation;
pub mod policy;
pub mod stack;
pub mod stand_in;
pub mod weights;

pub use action::{ACTION_TABLE, Action, N_ACTIONS, Side, TRACK_SPEED_RAD_S, TrackCommand};
#[cfg(feature = "alloc")]
pub use encode::{DenseLayer, FloatNetwork, QuantiseError};
pub use nalgebra;
pub use mirror::Symmetry;
pub use network::{InputLengthError, Network, WeightsCopyError, WidenedError};
pub use observation::{OBS_LEN, Observation};
pub use policy::Policy;
pub use stack::{INPUT_LEN, STACK_LEN, StateStack};
pub use weights::{Field, Precision, WeightsError};
