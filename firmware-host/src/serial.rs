//! A flashed board on a real serial port: the STM32's USB CDC (`/dev/ttyACM0`), a USB-UART adapter
//! (`/dev/ttyUSB0`), or QEMU's UART on a pseudo-terminal ([`crate::qemu::QemuPty`]).

use std::path::{Path, PathBuf};
use std::time::Duration;

pub use serialport::SerialPort;

use crate::client::LinkClient;

/// The link's default rate (8N1).
pub const DEFAULT_BAUD: u32 = 115_200;
/// One read's wait: a handshake attempt's window, and the step in which a reply timeout is counted.
pub const READ_TIMEOUT: Duration = Duration::from_millis(500);

#[derive(Debug, thiserror::Error)]
#[error("cannot open serial port {port} at {baud} baud: {source}")]
pub struct SerialError {
    pub port: PathBuf,
    pub baud: u32,
    #[source]
    pub source: serialport::Error,
}

/// The link client on the port, raw 8N1 at `baud`, reads timing out after [`READ_TIMEOUT`].
pub fn open(port: &Path, baud: u32) -> Result<LinkClient<Box<dyn SerialPort>>, SerialError> {
    let serial = serialport::new(port.to_string_lossy(), baud)
        .timeout(READ_TIMEOUT)
        .open()
        .map_err(|source| SerialError { port: port.to_path_buf(), baud, source })?;
    Ok(LinkClient::new(serial))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_port_is_an_error_naming_it() {
        let port = Path::new("/dev/no-such-tty");
        let message = open(port, DEFAULT_BAUD).err().expect("no such device").to_string();
        assert!(message.contains("/dev/no-such-tty") && message.contains("115200"), "{message}");
    }
}
