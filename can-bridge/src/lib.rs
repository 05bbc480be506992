//! Track commands to motor controllers over CAN.
//!
//! Data flows [`TrackCommand`] -> [`Master`] (bridge side of a protocol) -> CAN frames ->
//! [`Drives`] (drive side, what a simulator or a drive plays) -> sprocket angular velocity, and
//! feedback frames back the other way. Every frame layout is defined once, in its protocol module
//! ([`native`], [`odrive`], [`cia402`]), as a `Message` enum with `encode`/`decode`.
//!
//! Without default features the crate is `no_std` (firmware reuses the frames and the state
//! machines). The `socketcan` feature adds the Linux transport ([`bus`]), the bridge loop
//! ([`bridge`]), config files and command sources.
#![cfg_attr(not(feature = "std"), no_std)]

pub mod cia402;
pub mod config;
pub mod dbc;
pub mod drive;
pub mod drives;
pub mod frame;
pub mod master;
pub mod native;
pub mod odrive;

#[cfg(feature = "socketcan")]
pub mod bench;
#[cfg(feature = "socketcan")]
pub mod bridge;
#[cfg(feature = "socketcan")]
pub mod bus;
#[cfg(feature = "socketcan")]
pub mod command;
#[cfg(feature = "socketcan")]
pub mod monitor;

pub use config::{BusConfig, ConfigError, DriveSafety, ProtocolKind, SideConfig};
pub use drive::{DriveState, Feedback, Setpoint, Side, StopReason};
pub use drives::Drives;
pub use frame::{DecodeError, Frames, RawFrame};
pub use master::Master;
pub use policy_core::{ACTION_TABLE, Action, TrackCommand};
