//! The CRC-32 that ends every format here (weights file, golden file, link frame), stored
//! little-endian. It is the one zlib, Ethernet and PNG use.

pub(crate) const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);
/// Bytes of a stored CRC.
pub(crate) const CRC_LEN: usize = 4;

/// The CRC stored in the last [`CRC_LEN`] bytes (`bytes` is at least that long).
pub(crate) fn stored(bytes: &[u8]) -> u32 {
    let tail = &bytes[bytes.len() - CRC_LEN..];
    u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]])
}
