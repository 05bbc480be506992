//! The firmware images in QEMU: self-tests against the host's golden actions (with the
//! measurements written to target/reports/firmware.json), and the serial link under bad frames.
//! The images are (re)built once per run with `firmware/build.sh all`, so the tests always run
//! the current code.

use std::time::Duration;

use firmware_host::client::ClientError;
use firmware_host::fixtures::{select_weights, synthetic_observations};
use firmware_host::image::image_size;
use firmware_host::board::Board;
use firmware_host::qemu::{QemuLink, build_images, image_path, repo_root, run_selftest};
use policy_core::link::{self, FrameError, Reply};
use policy_core::weights::weights_id;
use policy_core::{Network, Policy, Precision, STACK_LEN};

const SELFTEST_TIMEOUT: Duration = Duration::from_secs(120);
/// The nRF51822 budget for the int8 image: room to spare on a 256 KB / 16 KB part.
const NRF51_FLASH_BUDGET_BYTES: u64 = 96 * 1024;
const NRF51_RAM_BUDGET_BYTES: u64 = 8 * 1024;

/// Builds the images once for all tests of this run.
fn build_once() {
    static BUILT: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    if let Err(e) = BUILT.get_or_init(|| build_images().map_err(|e| e.to_string())) {
        panic!("{e}");
    }
}

fn images() -> Vec<(Board, Precision)> {
    Board::ALL
        .iter()
        .flat_map(|&b| b.precisions().iter().map(move |&p| (b, p)))
        .collect()
}

#[test]
fn selftests_match_the_host_and_report_measurements() {
    build_once();
    let mut report = Vec::new();
    for (board, precision) in images() {
        let name = format!("{}-{}", board.name(), precision.name());
        let run = run_selftest(&image_path(board, precision, "selftest"), SELFTEST_TIMEOUT)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        print!("{}", run.output);
        let number = |key: &str| {
            run.number(key)
                .unwrap_or_else(|| panic!("{name}: no {key} in the summary:\n{}", run.output))
        };
        let (steps, mismatches, q_mismatches) = (
            number("golden_steps"),
            number("golden_mismatches"),
            number("q_mismatches"),
        );
        assert!(steps > 0, "{name}: no golden steps replayed");
        assert_eq!(
            mismatches, 0,
            "{name}: {mismatches} of {steps} actions differ from the host's"
        );
        // Both kernels are bit-exact: int8 by construction, f32 because policy-core fixes the
        // summation order and the M4F's single-precision adds and multiplies round like x86 SSE.
        assert_eq!(
            q_mismatches, 0,
            "{name}: Q-values differ bit-wise from the host's"
        );
        assert!(
            run.passed,
            "{name}: QEMU exited with failure:\n{}",
            run.output
        );

        let link = image_size(&image_path(board, precision, "link")).unwrap();
        let selftest = image_size(&image_path(board, precision, "selftest")).unwrap();
        let stack_bytes = number("stack_bytes");
        if board == Board::Nrf51822 {
            assert!(
                link.flash_bytes <= NRF51_FLASH_BUDGET_BYTES,
                "{name}: {} bytes of flash",
                link.flash_bytes
            );
            assert!(
                link.ram_bytes + stack_bytes <= NRF51_RAM_BUDGET_BYTES,
                "{name}: {} bytes of RAM + {stack_bytes} of stack",
                link.ram_bytes
            );
        }
        report.push(serde_json::json!({
            "board": board.name(),
            "target": board.target(),
            "precision": precision.name(),
            "flash_bytes": link.flash_bytes,
            "ram_bytes": link.ram_bytes,
            "stack_bytes": stack_bytes,
            "instructions_per_inference": number("instructions_per_inference"),
            "golden_steps": steps,
            "golden_mismatches": mismatches,
            "selftest_flash_bytes": selftest.flash_bytes,
            "instructions_per_mac_x1000": number("instructions_per_inference") * 1000 / macs(precision),
        }));
    }
    let report = serde_json::Value::from(report);
    reports::write("firmware", &report).unwrap();
    println!("{}", serde_json::to_string_pretty(&report).unwrap());
}

fn macs(precision: Precision) -> u64 {
    let weights = select_weights(&repo_root(), precision).unwrap();
    Network::from_bytes(&weights.bytes).unwrap().macs() as u64
}

/// A frame that must be refused, and the errors that may name why (only the kind where the
/// exact value depends on the bytes).
type BadFrame = (&'static str, Vec<u8>, fn(&FrameError) -> bool);

fn bad_frames(valid: &[u8]) -> Vec<BadFrame> {
    let body = &valid[..valid.len() - 1];
    let mut corrupted = body.to_vec();
    corrupted[body.len() / 2] ^= 0x10;
    if corrupted[body.len() / 2] == 0 {
        corrupted[body.len() / 2] = 0x7F;
    }
    let mut unknown_message = [0u8; 16];
    // Variant 9 of `Request` does not exist: a correct CRC around an undecodable message.
    let mut raw = vec![9u8];
    raw.extend_from_slice(&crc32(&raw).to_le_bytes());
    let n = cobs_encode(&raw, &mut unknown_message);
    let cases: Vec<BadFrame> = vec![
        ("oversized", vec![0x41; link::MAX_ENCODED_LEN * 4], |e| {
            *e == FrameError::Oversized
        }),
        ("truncated", body[..body.len() - 7].to_vec(), |e| {
            matches!(e, FrameError::CrcMismatch { .. } | FrameError::BadStuffing)
        }),
        ("corrupted", corrupted, |e| {
            matches!(e, FrameError::CrcMismatch { .. } | FrameError::BadStuffing)
        }),
        ("garbage", vec![0x03, 0xFF, 0xFF, 0x01, 0x02], |e| {
            matches!(
                e,
                FrameError::Short { .. } | FrameError::BadStuffing | FrameError::CrcMismatch { .. }
            )
        }),
        ("bad stuffing", vec![0x20, 1, 2, 3], |e| {
            *e == FrameError::BadStuffing
        }),
        ("unknown message", unknown_message[..n].to_vec(), |e| {
            *e == FrameError::Malformed
        }),
    ];
    cases
        .into_iter()
        .map(|(name, mut bytes, check)| {
            bytes.push(link::DELIMITER);
            (name, bytes, check)
        })
        .collect()
}

fn crc32(bytes: &[u8]) -> u32 {
    // The link's CRC-32 (ISO-HDLC), computed independently of policy-core.
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn cobs_encode(data: &[u8], out: &mut [u8]) -> usize {
    assert!(data.len() < 254 && !data.is_empty());
    let mut code_at = 0;
    let mut n = 1;
    for &b in data {
        if b == 0 {
            out[code_at] = (n - code_at) as u8;
            code_at = n;
            n += 1;
        } else {
            out[n] = b;
            n += 1;
        }
    }
    out[code_at] = (n - code_at) as u8;
    n
}

fn link_survives_bad_frames(board: Board, precision: Precision) {
    build_once();
    let name = format!("{}-{}", board.name(), precision.name());
    let weights = select_weights(&repo_root(), precision).unwrap();
    let mut host = Policy::<STACK_LEN>::from_bytes(&weights.bytes).unwrap();
    let network = Network::from_bytes(&weights.bytes).unwrap();
    let observations = synthetic_observations(&network, 0x11_4C, 2, 12);

    let mut qemu = QemuLink::start(&image_path(board, precision, "link"))
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let client = &mut qemu.client;
    let before = client
        .handshake(20)
        .unwrap_or_else(|e| panic!("{name}: no answer on the serial link: {e}"));
    assert_eq!(before.identity.weights_id, weights_id(&weights.bytes), "{name}: the board reports other weights");
    // QEMU on a loaded machine can take seconds over a long frame: a slow answer is no failure here.
    client.set_reply_timeout(Duration::from_secs(20));

    let (mut sent_bad, mut sent_nan) = (0u32, 0u32);
    for (k, &(episode_start, observation)) in observations.iter().enumerate() {
        if episode_start {
            client.reset().unwrap();
            host.reset();
        }
        // Before every observation, one kind of broken frame: it must be refused, counted, and
        // leave the state stack alone (the next action still matches a host that never saw it).
        let mut valid = [0u8; link::MAX_FRAME_LEN];
        let len = link::encode(
            &link::Request::Act {
                seq: 1,
                observation,
            },
            &mut valid,
        )
        .unwrap();
        let cases = bad_frames(&valid[..len]);
        let (what, bytes, expected) = &cases[k % cases.len()];
        client.send_raw(bytes).unwrap();
        match client.read_reply() {
            Ok(Reply::Error { error, bad_frames }) => {
                sent_bad += 1;
                assert!(
                    expected(&error),
                    "{name}: {what} frame refused with {error:?}"
                );
                assert_eq!(
                    bad_frames,
                    before.link.bad_frames + sent_bad,
                    "{name}: bad frame count after {what}"
                );
            }
            other => panic!("{name}: {what} frame answered with {other:?}"),
        }
        sent_nan += !observation.is_finite() as u32;
        let action = client
            .act(observation)
            .unwrap_or_else(|e| panic!("{name}: step {k} after a {what} frame: {e}"));
        assert_eq!(
            action,
            host.act(&observation),
            "{name}: step {k} after a {what} frame"
        );
    }
    let after = client.status().unwrap();
    assert_eq!(after.link.bad_frames, before.link.bad_frames + sent_bad);
    assert_eq!(
        after.link.rejected_observations,
        before.link.rejected_observations + sent_nan
    );
    assert!(
        sent_nan > 0,
        "the observations should include a NaN reading"
    );
    // A silent board is a timeout, not a hang.
    client.set_reply_timeout(Duration::ZERO);
    client.send_raw(&[0x41]).unwrap();
    assert!(matches!(client.read_reply(), Err(ClientError::Timeout)));
    println!(
        "{name}: {} observations, {sent_bad} bad frames refused, {sent_nan} NaN observations answered Stop",
        observations.len()
    );
}

#[test]
fn stm32f405_int8_link_survives_bad_frames() {
    link_survives_bad_frames(Board::Stm32f405, Precision::Int8);
}

#[test]
fn stm32f405_f32_link_survives_bad_frames() {
    link_survives_bad_frames(Board::Stm32f405, Precision::F32);
}

#[test]
fn nrf51822_int8_link_survives_bad_frames() {
    link_survives_bad_frames(Board::Nrf51822, Precision::Int8);
}
