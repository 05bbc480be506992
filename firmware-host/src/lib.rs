//! Host side of the firmware.
//!
//! - [`board`]: the board table (`firmware/boards.toml`).
//! - [`fixtures`]: the weights and golden files an image embeds (shared with the firmware's build).
//! - [`client`]: the serial-link client, over any byte stream (a QEMU socket, a UART adapter).
//! - [`qemu`]: runs firmware images in QEMU (self-test, or with the link on a Unix socket or a
//!   pseudo-terminal).
//! - [`serial`]: a flashed board's serial port.
//! - [`image`]: flash and RAM use of a firmware ELF.

pub mod board;
pub mod client;
pub mod fixtures;
pub mod image;
pub mod qemu;
#[cfg(feature = "serial")]
pub mod serial;
