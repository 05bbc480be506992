//! Any bytes: the decoder returns a network or a typed error, and a decoded network runs.
//! Inputs whose first byte is odd are wrapped in the magic and a valid CRC, so the fuzzer
//! explores the body's decoding and validation rather than stopping at the integrity check.
#![no_main]

use libfuzzer_sys::fuzz_target;
use policy_core::Network;
use policy_core::weights::MAGIC;

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

fn check(bytes: &[u8]) {
    if let Ok(net) = Network::from_bytes(bytes) {
        let input = vec![0.5f32; net.input_len()];
        let _ = net.act(&input);
    }
}

fuzz_target!(|data: &[u8]| {
    match data.split_first() {
        Some((mode, body)) if mode & 1 == 1 => {
            let mut file = MAGIC.to_vec();
            file.extend_from_slice(body);
            let crc = CRC.checksum(&file);
            file.extend_from_slice(&crc.to_le_bytes());
            check(&file);
        }
        _ => check(data),
    }
});
