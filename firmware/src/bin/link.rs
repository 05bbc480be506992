//! The live firmware: answers observation frames on the board's UART with the policy's action
//! (policy-core's `link` protocol). No semihosting, so it runs on a board without a debugger.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use crawler_firmware::board::{self, SerialPort};
use crawler_firmware::embedded;
use policy_core::link::{self, FrameReader, Responder};

#[entry]
fn main() -> ! {
    let mut board = board::init();
    // The build validated these weights; a failure here means corrupted flash: halt (panic).
    let policy = match embedded::policy() {
        Ok(policy) => policy,
        Err(_) => panic!("embedded weights rejected"),
    };
    let mut responder = Responder::new(policy, embedded::identity());
    let mut reader = FrameReader::new();
    let mut reply_frame = [0u8; link::MAX_FRAME_LEN];
    loop {
        let byte = board.serial.read_byte();
        if let Some(frame) = reader.push(byte) {
            let reply = responder.respond(frame);
            // Every reply fits a frame (policy-core tests the worst case).
            if let Ok(len) = link::encode(&reply, &mut reply_frame) {
                board.serial.write_all(&reply_frame[..len]);
            }
        }
    }
}

/// Halts: no further replies, so the host's watchdog sees the link die and stops the tracks.
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    cortex_m::asm::udf()
}
