//! The f32 dot product of a weight row (little-endian f32 bytes) with the activations, and an
//! FPU kernel for Cortex-M4F/M7 (VLDM + VMLA) that gives the same bits.
//!
//! The summation order is fixed: `LANES` partial sums over the chunks, the tail added in order,
//! then a fixed pairwise tree. VMLA.F32 is a chained (not fused) multiply-add: it rounds the
//! product, then the sum, exactly like `acc += w * x` in Rust, so the FPU kernel is bit-identical
//! (the self-test compares every Q-value with the host's).

use crate::weights::f32_at;

/// Partial sums per row.
pub const LANES: usize = 16;

/// Sixteen independent partial sums: the compiler vectorises them, and the summation order (hence
/// the result, bit for bit) is the same on every target.
pub fn dot_portable(row: &[u8], x: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = x.len() / LANES;
    for c in 0..chunks {
        // Fixed-size arrays: the loop body has no bounds checks and becomes vector loads.
        let (Ok(w), Ok(x)) =
            (<&[u8; 4 * LANES]>::try_from(&row[c * 4 * LANES..(c + 1) * 4 * LANES]), <&[f32; LANES]>::try_from(&x[c * LANES..(c + 1) * LANES]))
        else {
            continue;
        };
        let w: [f32; LANES] = core::array::from_fn(|k| f32::from_le_bytes([w[4 * k], w[4 * k + 1], w[4 * k + 2], w[4 * k + 3]]));
        for k in 0..LANES {
            acc[k] += w[k] * x[k];
        }
    }
    let mut tail = 0.0;
    for (i, x) in x.iter().enumerate().skip(chunks * LANES) {
        tail += f32_at(row, i) * x;
    }
    // A fixed pairwise tree, the same on every target.
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for k in 0..width {
            acc[k] += acc[k + width];
        }
    }
    acc[0] + tail
}

/// The dot product with the fastest kernel this target has.
pub fn dot(row: &[u8], x: &[f32]) -> f32 {
    #[cfg(all(target_arch = "arm", target_feature = "fpregs", target_feature = "mclass"))]
    return fpu::dot(row, x);
    #[cfg(not(all(target_arch = "arm", target_feature = "fpregs", target_feature = "mclass")))]
    dot_portable(row, x)
}

#[cfg(all(target_arch = "arm", target_feature = "fpregs", target_feature = "mclass"))]
pub mod fpu {
    use super::LANES;
    use crate::weights::f32_at;

    const _: () = assert!(LANES == 16, "the FPU kernel holds 16 partial sums in s16-s31");

    /// FPU kernel: VLDM loads when the row is word-aligned (then every row of the layer is, as
    /// rows are 4 x d_in bytes), LDR + VMOV when it is not (VLDM would fault).
    pub fn dot(row: &[u8], x: &[f32]) -> f32 {
        assert!(row.len() == 4 * x.len(), "dot: the row must hold x.len() f32 values");
        let chunks = x.len() / LANES;
        let mut lanes = 0.0;
        if chunks > 0 {
            // SAFETY: `chunks * LANES` values are read from both slices, which hold at least that
            // many; the aligned variant is only used on a 4-aligned row (x is a &[f32]: aligned).
            lanes = unsafe {
                if (row.as_ptr() as usize) % 4 == 0 { lanes_aligned(row.as_ptr(), x.as_ptr(), chunks) } else { lanes_unaligned(row.as_ptr(), x.as_ptr(), chunks) }
            };
        }
        let mut tail = 0.0;
        for (i, x) in x.iter().enumerate().skip(chunks * LANES) {
            tail += f32_at(row, i) * x;
        }
        lanes + tail
    }

    // Rust's `sreg` operands need the double-precision `vfp2` feature, which the M4F lacks, so
    // the kernel saves and restores every S register it uses itself and passes the partial sums
    // through a core register.
    macro_rules! kernel {
        ($name:ident, $load_weights:expr, $($scratch:ident),*) => {
            /// The partial sums after `dot_portable`'s pairwise tree (done in registers).
            unsafe fn $name(row: *const u8, x: *const f32, chunks: usize) -> f32 {
                let sum: u32;
                // SAFETY: the caller guarantees the reads are in bounds (and aligned for VLDM);
                // s0-s31 are restored before the block ends.
                unsafe {
                    core::arch::asm!(
                        "vpush {{s16-s31}}",
                        "vpush {{s0-s15}}",
                        "vldmia {zeros}, {{s16-s31}}",
                        "2:",
                        "vldmia {x}!, {{s0-s7}}",
                        $load_weights,
                        "vmla.f32 s16, s8, s0", "vmla.f32 s17, s9, s1", "vmla.f32 s18, s10, s2", "vmla.f32 s19, s11, s3",
                        "vmla.f32 s20, s12, s4", "vmla.f32 s21, s13, s5", "vmla.f32 s22, s14, s6", "vmla.f32 s23, s15, s7",
                        "vldmia {x}!, {{s0-s7}}",
                        $load_weights,
                        "vmla.f32 s24, s8, s0", "vmla.f32 s25, s9, s1", "vmla.f32 s26, s10, s2", "vmla.f32 s27, s11, s3",
                        "vmla.f32 s28, s12, s4", "vmla.f32 s29, s13, s5", "vmla.f32 s30, s14, s6", "vmla.f32 s31, s15, s7",
                        "subs {n}, {n}, #1",
                        "bne 2b",
                        // The tree: width 8, 4, 2, 1.
                        "vadd.f32 s16, s16, s24", "vadd.f32 s17, s17, s25", "vadd.f32 s18, s18, s26", "vadd.f32 s19, s19, s27",
                        "vadd.f32 s20, s20, s28", "vadd.f32 s21, s21, s29", "vadd.f32 s22, s22, s30", "vadd.f32 s23, s23, s31",
                        "vadd.f32 s16, s16, s20", "vadd.f32 s17, s17, s21", "vadd.f32 s18, s18, s22", "vadd.f32 s19, s19, s23",
                        "vadd.f32 s16, s16, s18", "vadd.f32 s17, s17, s19",
                        "vadd.f32 s16, s16, s17",
                        "vmov {sum}, s16",
                        "vpop {{s0-s15}}",
                        "vpop {{s16-s31}}",
                        x = inout(reg) x => _,
                        w = inout(reg) row => _,
                        n = inout(reg) chunks => _,
                        zeros = in(reg) ZEROS.as_ptr(),
                        sum = out(reg) sum,
                        $($scratch = out(reg) _,)*
                    );
                }
                f32::from_bits(sum)
            }
        };
    }

    /// The partial sums' starting values, loaded with one VLDM.
    static ZEROS: [f32; LANES] = [0.0; LANES];

    kernel!(lanes_aligned, "vldmia {w}!, {{s8-s15}}",);
    // Two LDRs (which may be unaligned) and one VMOV per pair of weights.
    kernel!(
        lanes_unaligned,
        concat!(
            "ldr {t}, [{w}], #4\n", "ldr {u}, [{w}], #4\n", "vmov s8, s9, {t}, {u}\n",
            "ldr {t}, [{w}], #4\n", "ldr {u}, [{w}], #4\n", "vmov s10, s11, {t}, {u}\n",
            "ldr {t}, [{w}], #4\n", "ldr {u}, [{w}], #4\n", "vmov s12, s13, {t}, {u}\n",
            "ldr {t}, [{w}], #4\n", "ldr {u}, [{w}], #4\n", "vmov s14, s15, {t}, {u}\n",
        ),
        t,
        u
    );
}
