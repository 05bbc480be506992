//! Any frame through every protocol's decoder: no panic, and whatever decodes re-encodes to a
//! frame that decodes to the same message.
#![no_main]

use can_bridge::frame::extended_id;
use can_bridge::{RawFrame, cia402, native, odrive};
use libfuzzer_sys::fuzz_target;

/// Bytes -> frame: 2 id bytes (top bit: extended), then up to 8 data bytes.
fn frame_of(data: &[u8]) -> Option<RawFrame> {
    let (id, payload) = data.split_first_chunk::<2>()?;
    let raw = u16::from_le_bytes(*id);
    let payload = &payload[..payload.len().min(8)];
    Some(if raw & 0x8000 != 0 {
        RawFrame::with_id(extended_id(u32::from(raw & 0x7FFF) << 14 | 0x1234), payload)
    } else {
        RawFrame::standard(raw & 0x7FF, payload)
    })
}

fuzz_target!(|data: &[u8]| {
    let Some(frame) = frame_of(data) else { return };
    if let Ok(message) = native::Message::decode(&frame) {
        assert_eq!(native::Message::decode(&message.encode()), Ok(message));
    }
    if let Ok(message) = odrive::Message::decode(&frame) {
        // Floats may be NaN: compare the re-encoded bytes instead of the values.
        let again = message.encode();
        assert_eq!(odrive::Message::decode(&again).map(|m| m.encode()), Ok(again));
    }
    if let Ok(message) = cia402::Message::decode(&frame) {
        assert_eq!(cia402::Message::decode(&message.encode()), Ok(message));
    }
});
