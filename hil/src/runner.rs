//! The policy under test: policy-core in this process, or the firmware answering over its serial
//! link, in QEMU or on a flashed board's serial port. A board must report the policy file's
//! weights before it is trusted. The runner has its own thread so the simulation can wait for it
//! (lockstep) or keep going while it thinks (real time).

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use firmware_host::client::{BoardStatus, ClientError, LinkClient};
use firmware_host::board::Board;
use firmware_host::qemu::{QemuError, QemuLink, image_path};
use firmware_host::serial::{self, SerialError, SerialPort};
use policy_core::{Action, Observation};

use host_trainer::controller::Controller;
use host_trainer::trained::{PolicyFile, TrainedController};

/// Status requests (a link read timeout apart) sent while the firmware boots (its UART drops
/// bytes until it is enabled).
const HANDSHAKE_ATTEMPTS: usize = 60;
/// How long a firmware reply may take. A decision is a few ms in QEMU on a host; in QEMU inside
/// the vcan VM (emulation in emulation) on a loaded machine 0.3-0.5 s on average and up to 1.3 s
/// were measured.
const FIRMWARE_REPLY_TIMEOUT: Duration = Duration::from_secs(20);

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RunnerKind {
    /// policy-core in this process.
    Host,
    /// The firmware image in QEMU, over its serial link.
    Firmware,
    /// A flashed board on a serial port (`--port`).
    Serial,
}

#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error(transparent)]
    Qemu(#[from] QemuError),
    #[error("firmware serial link: {0}")]
    Link(#[from] ClientError),
    #[error("cannot read firmware image {path}: {source}")]
    ReadImage { path: PathBuf, source: std::io::Error },
    #[error(
        "firmware image {image} does not embed the weights of {policy}: rebuild it with \
         CRAWLER_WEIGHTS={policy} firmware/build.sh {board} {precision}"
    )]
    WrongWeights { image: PathBuf, policy: PathBuf, board: &'static str, precision: &'static str },
    #[error("the {board} firmware is not built in {precision} (its flash is too small for f32 weights)")]
    UnsupportedPrecision { board: &'static str, precision: &'static str },
    #[error(transparent)]
    Serial(#[from] SerialError),
    #[error(
        "the board runs firmware {version} with weights {board_weights:#010x}, not those of {policy} \
         ({policy_weights:#010x}): flash them with `cd firmware && CRAWLER_WEIGHTS={policy} cargo --config \
         .cargo/probe-rs.toml run --release --features {board},{precision} --bin link`",
        version = .firmware_version.map(|part| part.to_string()).join(".")
    )]
    BoardWeights {
        firmware_version: [u8; 3],
        board_weights: u32,
        policy: PathBuf,
        policy_weights: u32,
        board: &'static str,
        precision: &'static str,
    },
}

pub enum PolicyRunner {
    /// Boxed: the policy with its state stack (about 1.3 KB) is much larger than a QEMU link.
    Host(Box<TrainedController<'static>>),
    Firmware(QemuLink),
    Serial(LinkClient<Box<dyn SerialPort>>),
}

impl PolicyRunner {
    pub fn host(policy: &PolicyFile) -> Self {
        PolicyRunner::Host(Box::new(policy.controller()))
    }

    /// Starts the board's link image for the policy's precision (`image` overrides where it is
    /// looked for) after checking it embeds exactly the policy file's bytes.
    pub fn firmware(policy: &PolicyFile, board: Board, image: Option<&Path>) -> Result<(Self, BoardStatus), RunnerError> {
        let precision = policy.precision();
        let precision_name = precision.name();
        if !board.precisions().contains(&precision) {
            return Err(RunnerError::UnsupportedPrecision { board: board.name(), precision: precision_name });
        }
        let image = image.map_or_else(|| image_path(board, precision, "link"), Path::to_path_buf);
        if !image.exists() {
            return Err(QemuError::MissingImage(image).into());
        }
        let read = |path: &Path| std::fs::read(path).map_err(|source| RunnerError::ReadImage { path: path.to_path_buf(), source });
        let elf = read(&image)?;
        let weights = read(policy.path())?;
        if !contains(&elf, &weights) {
            return Err(RunnerError::WrongWeights {
                image,
                policy: policy.path().to_path_buf(),
                board: board.name(),
                precision: precision_name,
            });
        }
        let mut link = QemuLink::start(&image)?;
        let status = connect(&mut link.client, policy, board)?;
        Ok((PolicyRunner::Firmware(link), status))
    }

    /// The board on `port`, once it reports the policy file's weights.
    pub fn serial(policy: &PolicyFile, board: Board, port: &Path, baud: u32) -> Result<(Self, BoardStatus), RunnerError> {
        let mut client = serial::open(port, baud)?;
        let status = connect(&mut client, policy, board)?;
        Ok((PolicyRunner::Serial(client), status))
    }

    /// Empties the state stack for a new episode.
    pub fn reset(&mut self) -> Result<(), RunnerError> {
        match self {
            PolicyRunner::Host(controller) => controller.reset(),
            PolicyRunner::Firmware(link) => link.client.reset()?,
            PolicyRunner::Serial(client) => client.reset()?,
        }
        Ok(())
    }

    pub fn act(&mut self, observation: &Observation) -> Result<Action, RunnerError> {
        match self {
            PolicyRunner::Host(controller) => Ok(controller.act(observation)),
            PolicyRunner::Firmware(link) => Ok(link.client.act(*observation)?),
            PolicyRunner::Serial(client) => Ok(client.act(*observation)?),
        }
    }
}

/// Handshakes with a board, checks it runs the policy file's weights, then allows a decision the
/// firmware's reply time.
fn connect<S: std::io::Read + std::io::Write>(client: &mut LinkClient<S>, policy: &PolicyFile, board: Board) -> Result<BoardStatus, RunnerError> {
    let status = client.handshake(HANDSHAKE_ATTEMPTS)?;
    check_board(&status, policy, board)?;
    client.set_reply_timeout(FIRMWARE_REPLY_TIMEOUT);
    Ok(status)
}

/// A board is trusted only with the policy file's weights.
fn check_board(status: &BoardStatus, policy: &PolicyFile, board: Board) -> Result<(), RunnerError> {
    if status.identity.weights_id == policy.weights_id() {
        return Ok(());
    }
    Err(RunnerError::BoardWeights {
        firmware_version: status.identity.firmware_version,
        board_weights: status.identity.weights_id,
        // Absolute: the flash command runs in firmware/.
        policy: std::fs::canonicalize(policy.path()).unwrap_or_else(|_| policy.path().to_path_buf()),
        policy_weights: policy.weights_id(),
        board: board.name(),
        precision: policy.precision().name(),
    })
}

fn contains(haystack: &[u8], needle: &[u8]) -> bool {
    !needle.is_empty() && haystack.windows(needle.len()).any(|window| window == needle)
}

/// One answer of the runner.
#[derive(Debug)]
pub struct Decision {
    pub action: Result<Action, String>,
    /// Wall time the runner took (for the firmware: the serial round trip and QEMU's emulation).
    pub latency: Duration,
}

/// The runner on its thread. Stopping it drops the runner: the firmware's QEMU is killed.
pub struct RunnerThread {
    requests: Option<Sender<Observation>>,
    replies: Receiver<Decision>,
    handle: Option<JoinHandle<()>>,
}

impl RunnerThread {
    pub fn spawn(mut runner: PolicyRunner) -> Self {
        let (requests, inbox) = mpsc::channel::<Observation>();
        let (outbox, replies) = mpsc::channel();
        let handle = std::thread::spawn(move || {
            for observation in inbox {
                let started = Instant::now();
                let action = runner.act(&observation).map_err(|e| e.to_string());
                let failed = action.is_err();
                if outbox.send(Decision { action, latency: started.elapsed() }).is_err() || failed {
                    return;
                }
            }
        });
        RunnerThread { requests: Some(requests), replies, handle: Some(handle) }
    }

    pub fn is_running(&self) -> bool {
        self.requests.is_some()
    }

    /// Asks for a decision; `false` once the runner has been stopped or has died.
    pub fn request(&self, observation: Observation) -> bool {
        self.requests.as_ref().is_some_and(|requests| requests.send(observation).is_ok())
    }

    /// Waits for the next decision (lockstep); `None` if the runner is gone.
    pub fn wait(&self) -> Option<Decision> {
        self.replies.recv().ok()
    }

    /// The next decision if one has arrived (real time).
    pub fn try_take(&self) -> Option<Decision> {
        self.replies.try_recv().ok()
    }

    /// Stops the runner mid-episode: no further decisions, the runner (and QEMU) dropped.
    pub fn stop(&mut self) {
        self.requests = None;
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

impl Drop for RunnerThread {
    fn drop(&mut self) {
        self.stop();
    }
}
