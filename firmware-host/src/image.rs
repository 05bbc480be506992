//! Flash and RAM use of a firmware image, read from its ELF sections.

use std::path::Path;

use object::{Object, ObjectSection, SectionFlags, SectionKind};

/// Cortex-M SRAM region (both boards map RAM at 0x2000_0000).
const RAM: core::ops::Range<u64> = 0x2000_0000..0x4000_0000;
const SHF_ALLOC: u64 = 0x2;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct ImageSize {
    /// Bytes stored in flash: vector table, code, read-only data (the weights) and the initial
    /// values of `.data`.
    pub flash_bytes: u64,
    /// Statically allocated RAM: `.data`, `.bss`, `.uninit`. The stack comes on top (measured
    /// separately by painting it).
    pub ram_bytes: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not an ELF file: {source}")]
    Parse { path: String, source: object::Error },
}

pub fn image_size(elf: &Path) -> Result<ImageSize, ImageError> {
    let path = elf.display().to_string();
    let data = std::fs::read(elf).map_err(|source| ImageError::Read {
        path: path.clone(),
        source,
    })?;
    let file = object::File::parse(&*data).map_err(|source| ImageError::Parse { path, source })?;
    let mut size = ImageSize {
        flash_bytes: 0,
        ram_bytes: 0,
    };
    for section in file.sections() {
        let SectionFlags::Elf { sh_flags, .. } = section.flags() else {
            continue;
        };
        if sh_flags.0 & SHF_ALLOC == 0 || section.size() == 0 {
            continue;
        }
        let in_ram = RAM.contains(&section.address());
        // NOBITS sections (.bss, .uninit) occupy no flash; .data is in both.
        if section.kind() != SectionKind::UninitializedData {
            size.flash_bytes += section.size();
        }
        if in_ram {
            size.ram_bytes += section.size();
        }
    }
    Ok(size)
}
