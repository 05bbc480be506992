//! The boards the firmware is built for: `firmware/boards.toml`, the one board table, which the
//! build and run scripts read too.

use std::collections::BTreeMap;

use policy_core::Precision;

/// A board the firmware supports. What it is (target, QEMU machine, precisions) is its row of
/// the board table, `firmware/boards.toml`, which the build and run scripts read too.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Board {
    Stm32f405,
    Nrf51822,
}

/// One board's row of `firmware/boards.toml`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardSpec {
    pub summary: String,
    /// The Rust target it is built for.
    pub target: String,
    /// QEMU's `-machine` that emulates it.
    pub qemu_machine: String,
    #[serde(deserialize_with = "precision_names")]
    pub precisions: Vec<Precision>,
    /// The core has the DSP extension's SMLAD (the int8 weights are embedded widened to i16).
    pub smlad: bool,
}

/// Precisions by `Precision::name` ("int8", "f32").
fn precision_names<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<Vec<Precision>, D::Error> {
    let names: Vec<String> = serde::Deserialize::deserialize(deserializer)?;
    names
        .iter()
        .map(|name| {
            [Precision::Int8, Precision::F32].into_iter().find(|p| p.name() == name).ok_or_else(|| serde::de::Error::custom(format!("unknown precision {name:?}: int8 or f32")))
        })
        .collect()
}

const BOARD_TABLE: &str = include_str!("../../firmware/boards.toml");

/// The board table, parsed once.
pub fn board_table() -> &'static BTreeMap<String, BoardSpec> {
    static TABLE: std::sync::OnceLock<BTreeMap<String, BoardSpec>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| toml::from_str(BOARD_TABLE).unwrap_or_else(|e| panic!("firmware/boards.toml: {e}")))
}

impl Board {
    pub const ALL: [Board; 2] = [Board::Stm32f405, Board::Nrf51822];

    /// The name of its row in the board table, board module, cargo feature and image folder.
    pub fn name(self) -> &'static str {
        match self {
            Board::Stm32f405 => "stm32f405",
            Board::Nrf51822 => "nrf51822",
        }
    }

    /// Its row of the board table.
    pub fn spec(self) -> &'static BoardSpec {
        board_table().get(self.name()).unwrap_or_else(|| panic!("firmware/boards.toml has no [{}]", self.name()))
    }

    pub fn target(self) -> &'static str {
        &self.spec().target
    }

    /// The precisions it is built in.
    pub fn precisions(self) -> &'static [Precision] {
        &self.spec().precisions
    }
}

impl std::str::FromStr for Board {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Board::ALL.into_iter().find(|b| b.name() == name).ok_or_else(|| {
            let names: Vec<&str> = Board::ALL.iter().map(|b| b.name()).collect();
            format!("unknown board {name:?}: expected one of {}", names.join(", "))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_board_table_has_a_row_for_every_board_and_no_other() {
        let names: Vec<&str> = board_table().keys().map(String::as_str).collect();
        let mut boards: Vec<&str> = Board::ALL.iter().map(|b| b.name()).collect();
        boards.sort_unstable();
        assert_eq!(names, boards);
        assert_eq!(Board::Nrf51822.precisions(), [Precision::Int8]);
        assert_eq!("stm32f405".parse::<Board>(), Ok(Board::Stm32f405));
        assert!("esp32".parse::<Board>().unwrap_err().contains("stm32f405, nrf51822"));
    }
}
