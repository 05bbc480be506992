//! Golden files: observations with the actions the host's policy took, for replay on a target.
//!
//! Layout: `postcard(GoldenHeader) ++ postcard(GoldenStep) x header.steps ++ CRC-32 LE` of
//! everything before it. The header names the weights file (by its CRC-32) the actions came
//! from, so a golden file replayed against other weights is refused rather than "failing".
//! Steps are decoded one at a time from the borrowed bytes: replay needs no RAM for the file.

use crate::checksum::{self, CRC_LEN, CRC32};
use crate::weights::weights_id;
use serde::{Deserialize, Serialize};

use crate::action::{Action, N_ACTIONS};
use crate::observation::Observation;
use crate::weights::Precision;

pub const GOLDEN_MAGIC: [u8; 4] = *b"CRGF";
pub const GOLDEN_VERSION: u16 = 1;

/// Where the observations came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum GoldenSource {
    /// Deterministic pseudo-random observations (no simulator involved).
    Synthetic { seed: u64 },
    /// Episodes of the simulator, recorded by `host-trainer golden`.
    Simulated { seed: u64, episodes: u32 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GoldenHeader {
    pub magic: [u8; 4],
    pub version: u16,
    pub precision: Precision,
    /// The weights file that produced the actions ([`weights_id`]).
    pub weights_id: u32,
    pub steps: u32,
    pub source: GoldenSource,
}

/// One control step: the observation the policy saw and what the host's policy made of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GoldenStep {
    /// The policy was reset (new episode) before this observation.
    pub episode_start: bool,
    pub observation: Observation,
    /// `Policy::act`'s answer.
    pub action: Action,
    /// `Network::q_values` of the state stack after the step, to compare bit for bit (for int8
    /// networks: the exact integer outputs times the output scale).
    pub q_values: [f32; N_ACTIONS],
}

/// Why a golden file was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoldenError {
    Truncated { len: usize },
    CrcMismatch { stored: u32, computed: u32 },
    /// The header or step `step` does not decode.
    Malformed { step: Option<u32> },
    BadMagic { found: [u8; 4] },
    UnsupportedVersion { found: u16, supported: u16 },
    /// Bytes left after the declared number of steps.
    TrailingBytes { count: usize },
    /// The file was recorded with other weights.
    WrongWeights { golden: u32, embedded: u32 },
}

impl core::fmt::Display for GoldenError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Truncated { len } => write!(f, "golden file truncated: {len} bytes"),
            Self::CrcMismatch { stored, computed } => write!(f, "golden file corrupted: CRC-32 stored {stored:#010x}, computed {computed:#010x}"),
            Self::Malformed { step: None } => write!(f, "golden file header does not decode"),
            Self::Malformed { step: Some(s) } => write!(f, "golden file step {s} does not decode"),
            Self::BadMagic { found } => write!(f, "not a golden file: magic {found:02x?}, expected {GOLDEN_MAGIC:02x?} (\"CRGF\")"),
            Self::UnsupportedVersion { found, supported } => write!(f, "golden format version {found}, this build reads {supported}"),
            Self::TrailingBytes { count } => write!(f, "golden file has {count} bytes after its last step"),
            Self::WrongWeights { golden, embedded } => {
                write!(f, "golden file was recorded with weights {golden:#010x}, these weights are {embedded:#010x}")
            }
        }
    }
}

impl core::error::Error for GoldenError {}

/// A checked golden file, borrowed.
#[derive(Debug, Clone, Copy)]
pub struct Golden<'a> {
    header: GoldenHeader,
    steps: &'a [u8],
}

impl<'a> Golden<'a> {
    /// Checks the CRC, the header, and that every step decodes.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, GoldenError> {
        if bytes.len() < CRC_LEN {
            return Err(GoldenError::Truncated { len: bytes.len() });
        }
        let body = &bytes[..bytes.len() - CRC_LEN];
        let stored = checksum::stored(bytes);
        let computed = CRC32.checksum(body);
        if stored != computed {
            return Err(GoldenError::CrcMismatch { stored, computed });
        }
        let (header, steps): (GoldenHeader, _) = postcard::take_from_bytes(body).map_err(|_| GoldenError::Malformed { step: None })?;
        if header.magic != GOLDEN_MAGIC {
            return Err(GoldenError::BadMagic { found: header.magic });
        }
        if header.version != GOLDEN_VERSION {
            return Err(GoldenError::UnsupportedVersion { found: header.version, supported: GOLDEN_VERSION });
        }
        let golden = Golden { header, steps };
        let mut rest = steps;
        for step in 0..header.steps {
            rest = postcard::take_from_bytes::<GoldenStep>(rest).map_err(|_| GoldenError::Malformed { step: Some(step) })?.1;
        }
        if !rest.is_empty() {
            return Err(GoldenError::TrailingBytes { count: rest.len() });
        }
        Ok(golden)
    }

    pub fn header(&self) -> &GoldenHeader {
        &self.header
    }

    /// Refuses weights other than the ones the file was recorded with.
    pub fn check_weights(&self, weights_file: &[u8]) -> Result<(), GoldenError> {
        let embedded = weights_id(weights_file);
        if embedded == self.header.weights_id { Ok(()) } else { Err(GoldenError::WrongWeights { golden: self.header.weights_id, embedded }) }
    }

    /// The steps in order. `from_bytes` decoded them all once, so this never fails.
    pub fn steps(&self) -> impl Iterator<Item = GoldenStep> + 'a {
        let mut rest = self.steps;
        (0..self.header.steps).map_while(move |_| {
            let (step, tail) = postcard::take_from_bytes::<GoldenStep>(rest).ok()?;
            rest = tail;
            Some(step)
        })
    }
}

/// Writes a golden file.
#[cfg(feature = "alloc")]
pub fn encode(precision: Precision, weights_file: &[u8], source: GoldenSource, steps: &[GoldenStep]) -> alloc::vec::Vec<u8> {
    let header = GoldenHeader {
        magic: GOLDEN_MAGIC,
        version: GOLDEN_VERSION,
        precision,
        weights_id: weights_id(weights_file),
        steps: steps.len() as u32,
        source,
    };
    // Serialising plain numbers and enums into a Vec cannot fail.
    let mut bytes = postcard::to_allocvec(&header).unwrap_or_default();
    for step in steps {
        bytes.extend(postcard::to_allocvec(step).unwrap_or_default());
    }
    let crc = CRC32.checksum(&bytes);
    bytes.extend_from_slice(&crc.to_le_bytes());
    bytes
}

/// Records a golden file while the host's policy drives: in a simulator loop, call
/// [`start_episode`](Self::start_episode) at every reset and [`act`](Self::act) for every
/// observation (its answer is the action to apply), then [`finish`](Self::finish).
#[cfg(feature = "alloc")]
pub struct Recorder<'a> {
    weights_file: &'a [u8],
    policy: crate::policy::Policy<'a, { crate::stack::STACK_LEN }>,
    steps: alloc::vec::Vec<GoldenStep>,
    episode_start: bool,
}

#[cfg(feature = "alloc")]
impl<'a> Recorder<'a> {
    pub fn new(weights_file: &'a [u8]) -> Result<Self, crate::weights::WeightsError> {
        let policy = crate::policy::Policy::from_bytes(weights_file)?;
        Ok(Self { weights_file, policy, steps: alloc::vec::Vec::new(), episode_start: true })
    }

    pub fn start_episode(&mut self) {
        self.policy.reset();
        self.episode_start = true;
    }

    pub fn act(&mut self, observation: &Observation) -> Action {
        let action = self.policy.act(observation);
        // The constructor checked the widths, so q_values cannot fail.
        let q_values = self.policy.network().q_values(self.policy.stack().input()).unwrap_or([f32::NAN; N_ACTIONS]);
        self.steps.push(GoldenStep { episode_start: core::mem::take(&mut self.episode_start), observation: *observation, action, q_values });
        action
    }

    pub fn finish(self, source: GoldenSource) -> alloc::vec::Vec<u8> {
        encode(self.policy.network().precision(), self.weights_file, source, &self.steps)
    }
}

#[cfg(all(test, feature = "alloc"))]
mod tests {
    use super::*;

    fn steps() -> [GoldenStep; 3] {
        core::array::from_fn(|k| GoldenStep {
            episode_start: k == 0,
            observation: Observation::from_array(core::array::from_fn(|i| (k * 13 + i) as f32 * 0.1)),
            action: Action::ALL[k * 3],
            q_values: core::array::from_fn(|i| i as f32 - k as f32),
        })
    }

    #[test]
    fn round_trip_and_weights_check() {
        let weights = b"CRWL pretend weights";
        let bytes = encode(Precision::Int8, weights, GoldenSource::Synthetic { seed: 5 }, &steps());
        let golden = Golden::from_bytes(&bytes).unwrap();
        assert_eq!(golden.header().steps, 3);
        assert!(golden.steps().eq(steps()));
        golden.check_weights(weights).unwrap();
        assert!(matches!(golden.check_weights(b"other"), Err(GoldenError::WrongWeights { .. })));
    }

    #[test]
    fn corruption_and_truncation_are_refused() {
        let bytes = encode(Precision::F32, b"w", GoldenSource::Synthetic { seed: 1 }, &steps());
        let mut bad = bytes.clone();
        bad[10] ^= 0x40;
        assert!(matches!(Golden::from_bytes(&bad), Err(GoldenError::CrcMismatch { .. })));
        assert!(matches!(Golden::from_bytes(&bytes[..bytes.len() - 9]), Err(GoldenError::CrcMismatch { .. })));
        assert!(matches!(Golden::from_bytes(&bytes[..2]), Err(GoldenError::Truncated { len: 2 })));
    }
}
