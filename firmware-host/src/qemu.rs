//! Runs firmware images in QEMU through `firmware/qemu-run.sh`, the same runner `cargo run`
//! uses, so the machine options are defined once.

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use policy_core::Precision;

use crate::board::Board;

use crate::client::LinkClient;

/// The repository root (this crate lives one level below it).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Where `firmware/build.sh` puts an image's ELF: `binary` is `selftest` or `link`.
pub fn image_path(board: Board, precision: Precision, binary: &str) -> PathBuf {
    repo_root()
        .join("firmware/target/images")
        .join(format!("{}-{}", board.name(), precision.name()))
        .join(binary)
}

/// Builds every image with `firmware/build.sh all` (a no-op in seconds when they are up to date).
pub fn build_images() -> Result<(), QemuError> {
    let status = Command::new(repo_root().join("firmware/build.sh")).arg("all").status().map_err(QemuError::Spawn)?;
    if status.success() { Ok(()) } else { Err(QemuError::Build(status)) }
}

fn runner(elf: &Path, serial: &str) -> Command {
    let mut command = Command::new(repo_root().join("firmware/qemu-run.sh"));
    command
        .arg(elf)
        .env("CRAWLER_QEMU_SERIAL", serial)
        .stdin(Stdio::null());
    command
}

#[derive(Debug, thiserror::Error)]
pub enum QemuError {
    #[error("{0} does not exist: build it with firmware/build.sh")]
    MissingImage(PathBuf),
    #[error("firmware/build.sh all failed ({0})")]
    Build(std::process::ExitStatus),
    #[error("starting QEMU: {0}")]
    Spawn(std::io::Error),
    #[error("QEMU still running after {0:?}; killed")]
    Timeout(Duration),
    #[error("connecting to QEMU's serial socket: {0}")]
    Connect(std::io::Error),
    #[error("QEMU running {image} exited ({status}) before opening its serial socket")]
    ExitedBeforeSocket { image: PathBuf, status: std::process::ExitStatus },
    #[error("QEMU running {image} opened no serial socket within {waited:?}; killed")]
    NoSocket { image: PathBuf, waited: Duration },
    #[error("QEMU running {image} named no pseudo-terminal within {waited:?}; killed")]
    NoPty { image: PathBuf, waited: Duration },
}

/// The outcome of a self-test run.
#[derive(Debug, Clone)]
pub struct SelfTest {
    /// QEMU's exit status was 0 (the firmware called semihosting exit with success).
    pub passed: bool,
    /// `key=value` fields of the firmware's `SELFTEST` summary line.
    pub summary: BTreeMap<String, String>,
    /// Everything the firmware printed.
    pub output: String,
}

impl SelfTest {
    pub fn number(&self, key: &str) -> Option<u64> {
        self.summary.get(key)?.parse().ok()
    }
}

/// Runs a self-test image to its end.
pub fn run_selftest(elf: &Path, timeout: Duration) -> Result<SelfTest, QemuError> {
    if !elf.exists() {
        return Err(QemuError::MissingImage(elf.to_path_buf()));
    }
    let mut child = runner(elf, "null")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(QemuError::Spawn)?;
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().map_err(QemuError::Spawn)? {
            break status;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            return Err(QemuError::Timeout(timeout));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut output = String::new();
    for pipe in [
        child.stdout.take().map(|p| Box::new(p) as Box<dyn Read>),
        child.stderr.take().map(|p| Box::new(p) as Box<dyn Read>),
    ]
    .into_iter()
    .flatten()
    {
        let mut pipe = pipe;
        let _ = pipe.read_to_string(&mut output);
    }
    let summary = output
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("SELFTEST ").filter(|s| s.contains('=')))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|kv| kv.split_once('='))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .unwrap_or_default();
    Ok(SelfTest {
        passed: status.success(),
        summary,
        output,
    })
}

/// How long QEMU may take to open its serial socket. On a host it takes about 50 ms; nested in
/// the TCG-emulated vcan VM, where QEMU and its libraries are read over 9p without a page cache,
/// 9-26 s were measured.
pub const SOCKET_WAIT: Duration = Duration::from_secs(120);
/// The socket's read timeout: one handshake attempt's window, and how long `read_reply` waits
/// unless the client is given a longer reply timeout.
pub const LINK_READ_TIMEOUT: Duration = Duration::from_millis(500);

/// A link image running in QEMU with its UART on a Unix socket. Killed when dropped.
pub struct QemuLink {
    child: Child,
    pub client: LinkClient<UnixStream>,
    _socket_dir: tempfile::TempDir,
}

impl QemuLink {
    pub fn start(elf: &Path) -> Result<Self, QemuError> {
        if !elf.exists() {
            return Err(QemuError::MissingImage(elf.to_path_buf()));
        }
        let socket_dir = tempfile::tempdir().map_err(QemuError::Spawn)?;
        let socket = socket_dir.path().join("uart.sock");
        // QEMU listens and holds the guest until we connect.
        let serial = format!("unix:{},server=on,wait=on", socket.display());
        let mut child = runner(elf, &serial)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(QemuError::Spawn)?;
        let stream = match wait_for_socket(&mut child, &socket, elf) {
            Ok(stream) => stream,
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(e);
            }
        };
        stream
            .set_read_timeout(Some(LINK_READ_TIMEOUT))
            .map_err(QemuError::Connect)?;
        Ok(Self {
            child,
            client: LinkClient::new(stream),
            _socket_dir: socket_dir,
        })
    }
}

/// Connects to QEMU's socket once it listens, for as long as QEMU runs (up to SOCKET_WAIT).
fn wait_for_socket(child: &mut Child, socket: &Path, elf: &Path) -> Result<UnixStream, QemuError> {
    let start = Instant::now();
    loop {
        match UnixStream::connect(socket) {
            Ok(stream) => return Ok(stream),
            // Not created yet, or created but not listening yet.
            Err(e) if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::ConnectionRefused) => {}
            Err(e) => return Err(QemuError::Connect(e)),
        }
        if let Some(status) = child.try_wait().map_err(QemuError::Spawn)? {
            return Err(QemuError::ExitedBeforeSocket { image: elf.to_path_buf(), status });
        }
        if start.elapsed() > SOCKET_WAIT {
            return Err(QemuError::NoSocket { image: elf.to_path_buf(), waited: start.elapsed() });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl Drop for QemuLink {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A link image running in QEMU with its UART on a pseudo-terminal: a real serial device path,
/// opened like a flashed board's `/dev/ttyACM0`. Killed when dropped.
pub struct QemuPty {
    child: Child,
    /// The terminal QEMU connected the UART to, e.g. `/dev/pts/3`.
    pub port: PathBuf,
}

impl QemuPty {
    pub fn start(elf: &Path) -> Result<Self, QemuError> {
        if !elf.exists() {
            return Err(QemuError::MissingImage(elf.to_path_buf()));
        }
        let mut child = runner(elf, "pty").stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().map_err(QemuError::Spawn)?;
        let stdout = child.stdout.take().expect("piped stdout");
        let (found, port) = std::sync::mpsc::channel();
        // QEMU prints "char device redirected to /dev/pts/N (label serial0)"; the thread reads on
        // until QEMU exits, so QEMU never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in std::io::BufRead::lines(std::io::BufReader::new(stdout)).map_while(Result::ok) {
                if let Some(rest) = line.strip_prefix("char device redirected to ") {
                    let _ = found.send(PathBuf::from(rest.split_whitespace().next().unwrap_or_default()));
                }
            }
        });
        match port.recv_timeout(SOCKET_WAIT) {
            Ok(port) => Ok(Self { child, port }),
            Err(_) => {
                let _ = child.kill();
                let status = child.wait().map_err(QemuError::Spawn)?;
                match status.code() {
                    Some(_) => Err(QemuError::ExitedBeforeSocket { image: elf.to_path_buf(), status }),
                    None => Err(QemuError::NoPty { image: elf.to_path_buf(), waited: SOCKET_WAIT }),
                }
            }
        }
    }
}

impl Drop for QemuPty {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qemu_that_exits_before_listening_is_an_error_naming_the_image_not_a_wait() {
        let dir = tempfile::tempdir().unwrap();
        // qemu-run.sh cannot tell this image's board from its path and exits at once.
        let image = dir.path().join("no-such-board").join("link");
        std::fs::create_dir_all(image.parent().unwrap()).unwrap();
        std::fs::write(&image, b"not an ELF").unwrap();
        let started = Instant::now();
        let error = QemuLink::start(&image).err().expect("QEMU cannot start for an unknown board");
        assert!(matches!(&error, QemuError::ExitedBeforeSocket { image: named, .. } if *named == image), "{error}");
        assert!(started.elapsed() < SOCKET_WAIT / 2, "waited {:?}", started.elapsed());
    }
}
