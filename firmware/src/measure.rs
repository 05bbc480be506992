//! Instructions per inference and stack high-water mark, measured on the target.

use crate::board::TickTimer;

/// Counts executed instructions with a board timer when QEMU runs with `-icount shift=0`: then
/// virtual time advances exactly 1 ns per guest instruction and the timer (which QEMU clocks
/// from virtual time) ticks at a fixed number of instructions. That number is calibrated
/// against a loop of known length rather than taken from the board's clock tree. On real
/// silicon the same code measures time, not instructions.
pub struct InstructionCounter<T: TickTimer> {
    timer: T,
    /// Instructions per timer tick, 16.16 fixed point (the M0 has no FPU).
    per_tick_q16: u64,
    /// Instructions spent reading the timer, subtracted from every measurement.
    overhead: u64,
}

/// Runs exactly `2 * iterations` instructions (`subs` + `bne` per iteration).
#[inline(always)]
fn spin(iterations: u32) {
    // SAFETY: a register-only countdown loop.
    unsafe {
        core::arch::asm!("2:", "subs r0, r0, #1", "bne 2b", inout("r0") iterations => _, options(nomem, nostack));
    }
}

const SHORT_SPIN: u32 = 20_000;
const LONG_SPIN: u32 = 420_000;

impl<T: TickTimer> InstructionCounter<T> {
    pub fn calibrate(mut timer: T) -> Self {
        let mut measure_spin = |n| {
            let start = timer.ticks();
            spin(n);
            T::elapsed(start, timer.ticks()) as u64
        };
        let short = measure_spin(SHORT_SPIN);
        let long = measure_spin(LONG_SPIN);
        let per_tick_q16 = ((2 * (LONG_SPIN - SHORT_SPIN) as u64) << 16) / (long - short).max(1);
        let overhead = ((short * per_tick_q16) >> 16).saturating_sub(2 * SHORT_SPIN as u64);
        Self { timer, per_tick_q16, overhead }
    }

    /// Instructions per timer tick, x 1000 (for the report).
    pub fn milli_instructions_per_tick(&self) -> u64 {
        (self.per_tick_q16 * 1000) >> 16
    }

    /// Runs `f` and returns its result with the instructions it executed.
    pub fn count<R>(&mut self, f: impl FnOnce() -> R) -> (R, u64) {
        let start = self.timer.ticks();
        let result = f();
        let ticks = T::elapsed(start, self.timer.ticks()) as u64;
        (result, ((ticks * self.per_tick_q16) >> 16).saturating_sub(self.overhead))
    }
}

unsafe extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// Paints the free stack below the caller again, so the next [`stack_high_water_bytes`]
/// measures what runs after this call (plus the frames live above it), not earlier set-up.
/// Nothing else may use the stack meanwhile: the firmware enables no interrupts.
#[inline(always)]
pub fn repaint_stack() {
    /// Clearance below the stack pointer for this inlined function's own spills.
    const MARGIN: usize = 256;
    let sp = cortex_m::register::msp::read() as usize;
    let mut word = &raw const _stack_end as usize;
    while word + 4 + MARGIN <= sp {
        // SAFETY: below the stack pointer (minus the margin) and above the statics: unused RAM.
        unsafe { core::ptr::write_volatile(word as *mut u32, cortex_m_rt::STACK_PAINT_VALUE) };
        word += 4;
    }
}

/// Deepest stack use since reset (or the last [`repaint_stack`]), in bytes: cortex-m-rt's `paint-stack` fills the stack with
/// a pattern before `main`; the lowest word no longer holding it marks the high-water mark.
pub fn stack_high_water_bytes() -> usize {
    let top = &raw const _stack_start as usize;
    let mut word = &raw const _stack_end as usize;
    // SAFETY: every address between the linker's stack bounds is RAM.
    while word < top && unsafe { core::ptr::read_volatile(word as *const u32) } == cortex_m_rt::STACK_PAINT_VALUE {
        word += 4;
    }
    top - word
}
