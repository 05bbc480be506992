//! Board support: one module per board, selected by a cargo feature. Each provides the same
//! items (`NAME`, `CPU`, `init() -> Board` with a `serial` and a `timer`), so the application
//! code in `lib.rs` and `bin/` never touches a register.

#[cfg(all(feature = "stm32f405", feature = "nrf51822"))]
compile_error!("enable exactly one board feature: stm32f405 or nrf51822");

#[cfg(feature = "nrf51822")]
mod nrf51822;
#[cfg(feature = "stm32f405")]
mod stm32f405;

#[cfg(feature = "nrf51822")]
pub use nrf51822::{Board, CPU, NAME, init};
#[cfg(feature = "stm32f405")]
pub use stm32f405::{Board, CPU, NAME, init};

/// A blocking byte-wise UART.
pub trait SerialPort {
    fn read_byte(&mut self) -> u8;
    fn write_byte(&mut self, byte: u8);

    fn write_all(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_byte(b);
        }
    }
}

/// A free-running counter of `BITS` bits at a fixed rate.
pub trait TickTimer {
    const BITS: u32;

    fn ticks(&mut self) -> u32;

    /// Ticks from `start` to `end`, across one wrap.
    fn elapsed(start: u32, end: u32) -> u32 {
        let mask = if Self::BITS >= 32 { u32::MAX } else { (1 << Self::BITS) - 1 };
        end.wrapping_sub(start) & mask
    }
}

/// A memory-mapped 32-bit register at `base + offset`.
#[derive(Clone, Copy)]
pub(crate) struct Reg(pub usize);

impl Reg {
    pub fn read(self) -> u32 {
        // SAFETY: the board modules only build `Reg`s for documented peripheral registers.
        unsafe { core::ptr::read_volatile(self.0 as *const u32) }
    }

    pub fn write(self, value: u32) {
        // SAFETY: as for `read`.
        unsafe { core::ptr::write_volatile(self.0 as *mut u32, value) }
    }

    /// Only the STM32's shared clock and pin registers need read-modify-write.
    #[cfg(feature = "stm32f405")]
    pub fn modify(self, f: impl FnOnce(u32) -> u32) {
        self.write(f(self.read()))
    }
}
