//! Self-test: replays the embedded golden file through the policy, compares every action and
//! Q-value with the host's, measures instructions per decision and the stack high-water mark,
//! reports over semihosting and exits QEMU with status 0 only if everything matched.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use crawler_firmware::board::{self, CPU, NAME};
use crawler_firmware::embedded::{self, GOLDEN_ORIGIN, PRECISION, TARGET, WEIGHTS_ORIGIN};
use crawler_firmware::measure::{InstructionCounter, repaint_stack, stack_high_water_bytes};
use policy_core::golden::Golden;
use policy_core::N_ACTIONS;

/// Mismatching steps printed in full; the rest are only counted.
const PRINTED_MISMATCHES: u32 = 5;

fn fail(what: &dyn core::fmt::Display) -> ! {
    hprintln!("SELFTEST FAILED: {}", what);
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}

#[entry]
fn main() -> ! {
    let board = board::init();
    hprintln!("crawler firmware self-test: board {} ({}), {} weights: {}", NAME, CPU, PRECISION, WEIGHTS_ORIGIN);
    hprintln!("golden file: {}", GOLDEN_ORIGIN);
    let mut policy = embedded::policy().unwrap_or_else(|e| fail(&e));
    hprintln!("widened hidden-layer weights (SMLAD kernel): {} bytes", embedded::widened().len());
    let golden = Golden::from_bytes(embedded::golden()).unwrap_or_else(|e| fail(&e));
    golden.check_weights(embedded::weights()).unwrap_or_else(|e| fail(&e));
    let mut counter = InstructionCounter::calibrate(board.timer);
    #[cfg(target_feature = "dsp")]
    check_dsp_kernel();
    #[cfg(not(target_feature = "dsp"))]
    check_m0_kernel();
    #[cfg(target_feature = "fpregs")]
    check_fpu_kernel();
    // The stack figure is for the policy, not for the checks above.
    repaint_stack();

    let (mut steps, mut mismatches, mut q_mismatches) = (0u32, 0u32, 0u32);
    // Over the steps that ran the network (a rejected observation skips it).
    let (mut forwards, mut total, mut min, mut max) = (0u64, 0u64, u64::MAX, 0u64);
    for step in golden.steps() {
        if step.episode_start {
            policy.reset();
        }
        let rejected_before = policy.rejected_observations();
        let (action, instructions) = counter.count(|| policy.act(&step.observation));
        if policy.rejected_observations() == rejected_before {
            forwards += 1;
            total += instructions;
            min = min.min(instructions);
            max = max.max(instructions);
        }
        let q = policy.network().q_values(policy.stack().input()).unwrap_or([f32::NAN; N_ACTIONS]);
        // Bit for bit, except that any NaN equals any NaN: IEEE 754 leaves a generated NaN's sign
        // and payload open (x86 makes 0xFFC00000, ARM 0x7FC00000); the argmax skips NaN alike.
        let q_equal = q.iter().zip(&step.q_values).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
        if action != step.action || !q_equal {
            if mismatches + q_mismatches < PRINTED_MISMATCHES {
                hprintln!("step {}: firmware {:?} q {:?}", steps, action, q);
                hprintln!("step {}: host     {:?} q {:?}", steps, step.action, step.q_values);
            }
            if action != step.action {
                mismatches += 1;
            } else {
                q_mismatches += 1;
            }
        }
        steps += 1;
    }
    let mean = if forwards > 0 { total / forwards } else { 0 };
    hprintln!(
        "SELFTEST board={} target={} precision={} golden_steps={} golden_mismatches={} q_mismatches={} \
         rejected_observations={} instructions_per_inference={} instructions_min={} instructions_max={} \
         milli_instructions_per_tick={} stack_bytes={}",
        NAME,
        TARGET,
        PRECISION,
        steps,
        mismatches,
        q_mismatches,
        policy.rejected_observations(),
        mean,
        min,
        max,
        counter.milli_instructions_per_tick(),
        stack_high_water_bytes()
    );
    if steps == 0 || steps != golden.header().steps {
        fail(&"the golden file replayed no steps or fewer than its header declares");
    }
    if mismatches > 0 || q_mismatches > 0 {
        fail(&"the firmware disagrees with the host");
    }
    hprintln!("SELFTEST PASSED");
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}

/// The SMLAD kernels against the portable ones on shapes that exercise every path (passes of
/// three or two rows, left-over rows, inputs beyond the unrolled loops, no loop at all, odd
/// widths) and on extreme values (weights -128/127, activations -32767..=32767): the int8
/// kernel, the widened one (given the same weights as i16) and the output layer's i16 x i16 dot
/// product in i64 (weights -32768..=32767).
#[cfg(target_feature = "dsp")]
#[inline(never)] // its buffers must not sit in main's frame, under the measured stack
fn check_dsp_kernel() {
    use policy_core::int8_kernel::{dsp, matvec_portable};
    const SHAPES: [(usize, usize); 8] = [(130, 16), (128, 9), (256, 4), (16, 3), (17, 5), (6, 3), (7, 2), (1, 1)];
    /// Word-aligned like the network's buffers, so the LDM paths run rather than the fallbacks.
    #[repr(align(4))]
    struct Aligned<T>(T);
    let mut next = xorshift(0x2545_F491);
    let mut weights = Aligned([0u8; 130 * 16]);
    let mut widened = Aligned([0u8; 2 * 130 * 16]);
    let mut x = Aligned([0i16; 256]);
    let (mut cases, mut differences) = (0u32, 0u32);
    for (d_in, d_out) in SHAPES {
        for _ in 0..4 {
            let (weights, widened, x) = (&mut weights.0[..d_in * d_out], &mut widened.0[..2 * d_in * d_out], &mut x.0[..d_in]);
            for (w, wide) in weights.iter_mut().zip(widened.chunks_exact_mut(2)) {
                *w = extreme_weight(next());
                wide.copy_from_slice(&(*w as i8 as i16).to_le_bytes());
            }
            x.iter_mut().for_each(|a| *a = extreme_activation(next()));
            let (mut fast, mut wide, mut portable) = ([0i32; 16], [0i32; 16], [0i32; 16]);
            dsp::matvec(weights, x, &mut fast[..d_out]);
            dsp::matvec_widened(widened, x, &mut wide[..d_out]);
            matvec_portable(weights, x, &mut portable[..d_out]);
            cases += 1;
            differences += (fast != portable || wide != portable) as u32;
            // The output layer's product, on the widened buffer refilled with any i16.
            for b in widened.iter_mut() {
                *b = next() as u8;
            }
            let row = &widened[..2 * d_in];
            let plain: i64 = row.chunks_exact(2).zip(x.iter()).map(|(w, &x)| i16::from_le_bytes([w[0], w[1]]) as i64 * x as i64).sum();
            let fits = d_in % 2 == 0;
            differences += (dsp::dot_i16(row, x) != fits.then_some(plain)) as u32;
        }
    }
    hprintln!("SMLAD kernels vs portable kernels: {} cases, {} differ", cases, differences);
    if differences > 0 {
        fail(&"an SMLAD kernel differs from the portable kernel");
    }
}

/// A 32-bit xorshift generator: the checks' test data, the same on every run.
fn xorshift(mut seed: u32) -> impl FnMut() -> u32 {
    move || {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        seed
    }
}

/// An i8 weight (as its byte) from a random word: -128, 127, -127 or any.
fn extreme_weight(v: u32) -> u8 {
    [0x80, 0x7F, 0x81, v as u8][(v >> 8) as usize % 4]
}

/// An activation from a random word: -32767, 32767, 0 or any in between.
fn extreme_activation(v: u32) -> i16 {
    [-32767, 32767, 0, ((v % 65535) as i32 - 32767) as i16][(v >> 20) as usize % 4]
}

/// The Cortex-M0 kernel against the portable one on shapes that exercise every path (pairs of
/// rows, an odd last row, inputs beyond the 4-input loop, no loop at all, unaligned rows) and on
/// extreme values.
#[cfg(not(target_feature = "dsp"))]
#[inline(never)] // as for check_dsp_kernel
fn check_m0_kernel() {
    use policy_core::int8_kernel::{m0, matvec_portable};
    const SHAPES: [(usize, usize); 8] = [(130, 16), (128, 9), (256, 4), (16, 3), (17, 5), (6, 3), (3, 2), (1, 1)];
    let mut next = xorshift(0x2545_F491);
    let mut weights = [0u8; 130 * 16 + 1];
    let mut x = [0i16; 256];
    let (mut cases, mut differences) = (0u32, 0u32);
    for (d_in, d_out) in SHAPES {
        for offset in 0..2 {
            let (weights, x) = (&mut weights[offset..offset + d_in * d_out], &mut x[..d_in]);
            weights.iter_mut().for_each(|w| *w = extreme_weight(next()));
            x.iter_mut().for_each(|a| *a = extreme_activation(next()));
            let (mut fast, mut portable) = ([0i32; 16], [0i32; 16]);
            m0::matvec(weights, x, &mut fast[..d_out]);
            matvec_portable(weights, x, &mut portable[..d_out]);
            cases += 1;
            differences += (fast != portable) as u32;
        }
    }
    hprintln!("M0 kernel vs portable kernel: {} cases, {} differ", cases, differences);
    if differences > 0 {
        fail(&"the M0 kernel differs from the portable kernel");
    }
}

/// The VLDM/VMLA kernel against the portable one: aligned and unaligned rows, lengths with and
/// without a tail, values from subnormal to large.
#[cfg(target_feature = "fpregs")]
#[inline(never)] // as for check_dsp_kernel
fn check_fpu_kernel() {
    use policy_core::f32_kernel::{dot_portable, fpu};
    const LENGTHS: [usize; 7] = [130, 128, 16, 17, 33, 5, 0];
    let mut next = xorshift(0x9E37_79B9);
    let mut value = move || {
        let v = next();
        let magnitude = [1e-40f32, 1e-3, 1.0, 3e4][(v >> 30) as usize];
        (((v & 0xFFFF) as f32 / 32768.0) - 1.0) * magnitude
    };
    let mut bytes = [0u8; 4 * 130 + 3];
    let mut x = [0f32; 130];
    let (mut cases, mut differences) = (0u32, 0u32);
    for len in LENGTHS {
        for offset in 0..4 {
            for v in &mut x[..len] {
                *v = value();
            }
            for i in 0..len {
                bytes[offset + 4 * i..offset + 4 * i + 4].copy_from_slice(&value().to_le_bytes());
            }
            let row = &bytes[offset..offset + 4 * len];
            let (fast, portable) = (fpu::dot(row, &x[..len]), dot_portable(row, &x[..len]));
            cases += 1;
            differences += (fast.to_bits() != portable.to_bits()) as u32;
        }
    }
    hprintln!("VMLA kernel vs portable kernel: {} cases, {} differ", cases, differences);
    if differences > 0 {
        fail(&"the VMLA kernel differs from the portable kernel");
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    fail(&info.message())
}
