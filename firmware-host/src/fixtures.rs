//! The weights and golden files a firmware image embeds, chosen the same way by the firmware's
//! build script and by the host tests, so both sides always agree on which network runs.
//!
//! Weights: `$CRAWLER_WEIGHTS` if set, else the shipped trained policy, else a deterministic
//! random network of the paper's shape. Golden: `$CRAWLER_GOLDEN` if set (e.g. written by
//! `host-trainer golden` from a simulated episode), else steps recorded from deterministic
//! synthetic observations with the host's policy-core.

use std::fmt;
use std::path::{Path, PathBuf};

use policy_core::golden::{self, GoldenSource};
use policy_core::stand_in::{PAPER_SIZES, Rng};
use policy_core::{FloatNetwork, Network, OBS_LEN, Observation, Precision, STACK_LEN};
/// Seed of the stand-in network used until a trained policy ships.
pub const TEST_NETWORK_SEED: u64 = 0x5EED_F1A7;
/// Seed of the synthetic golden observations.
pub const SYNTHETIC_GOLDEN_SEED: u64 = 0x0B5E_12FA;
/// Synthetic golden size: 4 episodes of 60 control steps (6 s each at 10 Hz).
pub const SYNTHETIC_EPISODES: usize = 4;
pub const SYNTHETIC_STEPS_PER_EPISODE: usize = 60;
/// Calibration stacks for quantising the stand-in network.
const CALIBRATION_INPUTS: usize = 512;

pub const WEIGHTS_ENV: &str = "CRAWLER_WEIGHTS";
pub const GOLDEN_ENV: &str = "CRAWLER_GOLDEN";

#[derive(Debug, thiserror::Error)]
pub enum FixtureError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a valid weights file: {error}")]
    InvalidWeights {
        path: PathBuf,
        error: policy_core::WeightsError,
    },
    #[error("{path} holds {found:?} weights but a {wanted:?} image was asked for")]
    WrongPrecision {
        path: PathBuf,
        found: Precision,
        wanted: Precision,
    },
    #[error(
        "{path} holds weights for a stack of {found} observations, the firmware runs {STACK_LEN}"
    )]
    WrongStack { path: PathBuf, found: usize },
    #[error("{path} is not a valid golden file: {error}")]
    InvalidGolden {
        path: PathBuf,
        error: golden::GoldenError,
    },
    #[error("quantising the stand-in network failed: {0:?}")]
    Quantise(policy_core::QuantiseError),
}

/// Where the embedded weights came from (printed by the build and by the firmware).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WeightsOrigin {
    Env(PathBuf),
    Shipped(PathBuf),
    Generated { seed: u64 },
}

impl fmt::Display for WeightsOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Env(p) => write!(f, "{} (from ${WEIGHTS_ENV})", p.display()),
            Self::Shipped(p) => write!(f, "{} (the shipped policy)", p.display()),
            Self::Generated { seed } => write!(
                f,
                "generated random test network, seed {seed:#x} (no trained policy shipped yet)"
            ),
        }
    }
}

#[derive(Debug, Clone)]
pub struct Weights {
    pub bytes: Vec<u8>,
    pub precision: Precision,
    pub origin: WeightsOrigin,
}

/// Picks the weights file for a `precision` image (see the module docs for the order).
pub fn select_weights(repo_root: &Path, precision: Precision) -> Result<Weights, FixtureError> {
    let from_file = |path: PathBuf, origin: WeightsOrigin| -> Result<Weights, FixtureError> {
        let bytes = std::fs::read(&path).map_err(|source| FixtureError::Read {
            path: path.clone(),
            source,
        })?;
        let (found, stack_len) = Network::from_bytes(&bytes)
            .map(|n| (n.precision(), n.stack_len()))
            .map_err(|error| FixtureError::InvalidWeights {
                path: path.clone(),
                error,
            })?;
        if found != precision {
            return Err(FixtureError::WrongPrecision {
                path,
                found,
                wanted: precision,
            });
        }
        if stack_len != STACK_LEN {
            return Err(FixtureError::WrongStack {
                path,
                found: stack_len,
            });
        }
        Ok(Weights {
            bytes,
            precision,
            origin,
        })
    };
    if let Some(path) = std::env::var_os(WEIGHTS_ENV).filter(|p| !p.is_empty()) {
        let path = PathBuf::from(path);
        return from_file(path.clone(), WeightsOrigin::Env(path));
    }
    let shipped = repo_root.join(precision.shipped_policy_path());
    if shipped.exists() {
        return from_file(shipped.clone(), WeightsOrigin::Shipped(shipped));
    }
    Ok(Weights {
        bytes: test_network_file(precision, TEST_NETWORK_SEED)?,
        precision,
        origin: WeightsOrigin::Generated {
            seed: TEST_NETWORK_SEED,
        },
    })
}

/// The stand-in network of the paper's shape (policy-core's deterministic generator).
pub fn test_network(seed: u64) -> FloatNetwork {
    FloatNetwork::stand_in(seed, &PAPER_SIZES)
}

/// The stand-in network's weights file in `precision`; int8 is calibrated on stacks of the same
/// synthetic observations the golden file uses.
pub fn test_network_file(precision: Precision, seed: u64) -> Result<Vec<u8>, FixtureError> {
    let net = test_network(seed);
    let f32_file = net.encode().map_err(|error| FixtureError::InvalidWeights {
        path: "<generated>".into(),
        error,
    })?;
    match precision {
        Precision::F32 => Ok(f32_file),
        Precision::Int8 => {
            let network =
                Network::from_bytes(&f32_file).map_err(|error| FixtureError::InvalidWeights {
                    path: "<generated>".into(),
                    error,
                })?;
            let observations =
                synthetic_observations(&network, seed ^ 0xCA11, CALIBRATION_INPUTS / 16, 16);
            let mut stack = policy_core::StateStack::<STACK_LEN>::new();
            let calibration: Vec<Vec<f32>> = observations
                .iter()
                .filter(|(_, o)| o.is_finite())
                .map(|(start, o)| {
                    if *start {
                        stack.reset();
                    }
                    stack.push(o);
                    stack.input().to_vec()
                })
                .collect();
            net.quantise(&calibration).map_err(FixtureError::Quantise)
        }
    }
}

/// Deterministic observations shaped like episodes: each value follows a slow random walk
/// around the network's input normalisation (so stacked values are correlated as in a real
/// episode), with an occasional spike beyond the calibrated range (int8 input saturation) and,
/// once per episode, a NaN reading (the policy must answer Stop and not push it).
pub fn synthetic_observations(
    network: &Network<'_>,
    seed: u64,
    episodes: usize,
    steps_per_episode: usize,
) -> Vec<(bool, Observation)> {
    let mut rng = Rng::new(seed);
    let newest = (network.stack_len() - 1) * OBS_LEN;
    let mut out = Vec::with_capacity(episodes * steps_per_episode);
    for _ in 0..episodes {
        let mut z: [f32; OBS_LEN] = core::array::from_fn(|_| rng.normal());
        let nan_step = (rng.next_u64() % steps_per_episode as u64) as usize;
        for step in 0..steps_per_episode {
            for v in z.iter_mut() {
                *v = 0.9 * *v + 0.436 * rng.normal();
            }
            let mut raw: [f32; OBS_LEN] = core::array::from_fn(|f| {
                let (offset, scale) = network.normalisation(newest + f);
                let spike = if rng.next_u64().is_multiple_of(50) { 6.0 } else { 1.0 };
                offset + z[f] * spike / scale
            });
            if step == nan_step && step > 0 {
                raw[(rng.next_u64() % OBS_LEN as u64) as usize] = f32::NAN;
            }
            out.push((step == 0, Observation::from_array(raw)));
        }
    }
    out
}

/// Runs the host's policy over `observations` and writes the golden file.
pub fn record_golden(weights: &[u8], source: GoldenSource, observations: &[(bool, Observation)]) -> Result<Vec<u8>, policy_core::WeightsError> {
    let mut recorder = golden::Recorder::new(weights)?;
    for (episode_start, observation) in observations {
        if *episode_start {
            recorder.start_episode();
        }
        recorder.act(observation);
    }
    Ok(recorder.finish(source))
}

/// Where the embedded golden file came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GoldenOrigin {
    Env(PathBuf),
    /// Simulated episodes shipped beside the shipped policy (`host-trainer golden`).
    Shipped(PathBuf),
    Synthetic { seed: u64 },
}

impl fmt::Display for GoldenOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Env(p) => write!(f, "{} (from ${GOLDEN_ENV})", p.display()),
            Self::Shipped(p) => write!(f, "{} (simulated episodes of the shipped policy)", p.display()),
            Self::Synthetic { seed } => write!(
                f,
                "synthetic observations, seed {seed:#x}, actions from the host's policy-core"
            ),
        }
    }
}

/// `$CRAWLER_GOLDEN` if set, else the shipped policy's `.golden` file beside it, else a synthetic
/// golden file. A file is checked against `weights`: a stale golden file is an error.
pub fn select_golden(weights: &Weights) -> Result<(Vec<u8>, GoldenOrigin), FixtureError> {
    let invalid = |path: &Path, error| FixtureError::InvalidGolden {
        path: path.to_path_buf(),
        error,
    };
    let from_file = |path: PathBuf, origin: GoldenOrigin| {
        let bytes = std::fs::read(&path).map_err(|source| FixtureError::Read {
            path: path.clone(),
            source,
        })?;
        let parsed = golden::Golden::from_bytes(&bytes).map_err(|e| invalid(&path, e))?;
        parsed
            .check_weights(&weights.bytes)
            .map_err(|e| invalid(&path, e))?;
        Ok((bytes, origin))
    };
    if let Some(path) = std::env::var_os(GOLDEN_ENV).filter(|p| !p.is_empty()) {
        let path = PathBuf::from(path);
        return from_file(path.clone(), GoldenOrigin::Env(path));
    }
    if let WeightsOrigin::Shipped(weights_path) = &weights.origin {
        let path = weights_path.with_extension("golden");
        if path.exists() {
            return from_file(path.clone(), GoldenOrigin::Shipped(path));
        }
    }
    let network =
        Network::from_bytes(&weights.bytes).map_err(|error| FixtureError::InvalidWeights {
            path: "<selected>".into(),
            error,
        })?;
    let observations = synthetic_observations(
        &network,
        SYNTHETIC_GOLDEN_SEED,
        SYNTHETIC_EPISODES,
        SYNTHETIC_STEPS_PER_EPISODE,
    );
    let bytes = record_golden(
        &weights.bytes,
        GoldenSource::Synthetic {
            seed: SYNTHETIC_GOLDEN_SEED,
        },
        &observations,
    )
    .map_err(|error| FixtureError::InvalidWeights {
        path: "<selected>".into(),
        error,
    })?;
    Ok((
        bytes,
        GoldenOrigin::Synthetic {
            seed: SYNTHETIC_GOLDEN_SEED,
        },
    ))
}
