//! The crawler policy on a Cortex-M microcontroller: board-independent parts shared by the
//! `selftest` and `link` binaries. Board support lives in [`board`].
#![no_std]

pub mod board;
pub mod embedded;
pub mod measure;
