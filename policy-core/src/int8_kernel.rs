//! The int8 layer product `acc[j] = sum_i w[j * d_in + i] * x[i]` (wrapping i32), with a DSP
//! kernel for Cortex-M4/M7 (ARMv7E-M) and a portable one everywhere else.
//!
//! The DSP kernel uses SMLAD (two 16 x 16 multiply-accumulates per instruction). The i16
//! activations are what SMLAD wants; the i8 weights are widened in pairs by SXTB16, which takes
//! bytes 0 and 2 (or, rotated, 1 and 3) of a word, so the activations are first reordered into
//! the pairs (x0, x2), (x1, x3) of every group of four. Three output rows are computed per pass
//! to share each activation load. Integer sums are exact, so both kernels give identical bits
//! (the self-test checks that on the target).

/// Portable kernel: any target, any shape.
pub fn matvec_portable(weights: &[u8], x: &[i16], acc: &mut [i32]) {
    let d_in = x.len();
    for (j, a) in acc.iter_mut().enumerate() {
        *a = dot_i8(&weights[j * d_in..(j + 1) * d_in], x);
    }
}

/// Sixteen lanes of partial sums, like `dot_f32`; i16 x i16 products are what SIMD units (and
/// the Cortex-M4's SMLAD) multiply in pairs. No lane can overflow: |w| <= 127, |x| <= 255 and at
/// most MAX_WIDTH / 16 terms per lane.
pub fn dot_i8(row: &[u8], x: &[i16]) -> i32 {
    const LANES: usize = 16;
    let mut acc = [0i32; LANES];
    let chunks = x.len() / LANES;
    for (w, x) in row.chunks_exact(LANES).zip(x.chunks_exact(LANES)) {
        let (Ok(w), Ok(x)) = (<&[u8; LANES]>::try_from(w), <&[i16; LANES]>::try_from(x)) else { continue };
        let w: [i16; LANES] = core::array::from_fn(|k| w[k] as i8 as i16);
        for k in 0..LANES {
            acc[k] += w[k] as i32 * x[k] as i32;
        }
    }
    let tail: i32 = (chunks * LANES..x.len()).map(|i| row[i] as i8 as i32 * x[i] as i32).sum();
    acc.iter().sum::<i32>() + tail
}

/// The layer product with the fastest kernel this target has. `weights` holds `acc.len()` rows
/// of `x.len()` i8 values (as bytes), output-major.
pub fn matvec(weights: &[u8], x: &[i16], acc: &mut [i32]) {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    dsp::matvec(weights, x, acc);
    #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
    matvec_portable(weights, x, acc);
}

#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
pub mod dsp {
    use crate::weights::MAX_WIDTH;

    /// Inputs per loop iteration: four groups of four.
    const STEP: usize = 16;
    const ROWS_PER_PASS: usize = 3;

    /// SMLAD kernel. Panics if the slices do not have the documented shapes.
    pub fn matvec(weights: &[u8], x: &[i16], acc: &mut [i32]) {
        let (d_in, d_out) = (x.len(), acc.len());
        assert!(d_in <= MAX_WIDTH && weights.len() == d_in * d_out, "matvec: weights are not acc.len() rows of x.len()");
        // (x0, x2), (x1, x3) per group of four, as SXTB16 pairs the weights.
        let mut pairs = [0u32; MAX_WIDTH / 2];
        let body = d_in / STEP * STEP;
        for g in 0..body / 4 {
            let q = &x[4 * g..4 * g + 4];
            pairs[2 * g] = (q[0] as u16 as u32) | (q[2] as u16 as u32) << 16;
            pairs[2 * g + 1] = (q[1] as u16 as u32) | (q[3] as u16 as u32) << 16;
        }
        let iterations = body / STEP;
        let tail = |j: usize| -> i32 {
            if body == d_in {
                return 0;
            }
            let row = &weights[j * d_in + body..(j + 1) * d_in];
            row.iter().zip(&x[body..]).map(|(&w, &x)| (w as i8 as i32) * (x as i32)).fold(0i32, i32::wrapping_add)
        };
        let mut j = 0;
        while j + ROWS_PER_PASS <= d_out {
            let sums = if iterations > 0 {
                // SAFETY: rows j..j+3 lie inside `weights` (checked above), each is read for
                // `body` bytes, and `pairs` holds `body / 2` words; LDR may be unaligned on
                // ARMv7-M, LDRD reads the 4-aligned `pairs`.
                unsafe { rows3(weights.as_ptr().add(j * d_in), d_in, pairs.as_ptr(), iterations) }
            } else {
                [0; ROWS_PER_PASS]
            };
            for (r, s) in sums.iter().enumerate() {
                acc[j + r] = s.wrapping_add(tail(j + r));
            }
            j += ROWS_PER_PASS;
        }
        while j < d_out {
            // SAFETY: as above, for one row.
            let sum = if iterations > 0 { unsafe { row1(weights.as_ptr().add(j * d_in), pairs.as_ptr(), iterations) } } else { 0 };
            acc[j] = sum.wrapping_add(tail(j));
            j += 1;
        }
    }

    /// Three rows at `row0`, `row0 + stride`, `row0 + 2 * stride`; `iterations` x 16 inputs.
    unsafe fn rows3(row0: *const u8, stride: usize, pairs: *const u32, iterations: usize) -> [i32; 3] {
        let (mut a0, mut a1, mut a2) = (0i32, 0i32, 0i32);
        // One group of four inputs for the three rows: row 1 at [p + stride], row 2 at [q],
        // row 0 at [p]; the last two loads step their pointers by four bytes.
        macro_rules! group {
            () => {
                concat!(
                    "ldrd {xa}, {xb}, [{xp}], #8\n",
                    "ldr {w}, [{p}, {s}]\n",
                    "sxtb16 {t}, {w}\n",
                    "smlad {a1}, {t}, {xa}, {a1}\n",
                    "sxtb16 {t}, {w}, ror #8\n",
                    "smlad {a1}, {t}, {xb}, {a1}\n",
                    "ldr {w}, [{q}], #4\n",
                    "sxtb16 {t}, {w}\n",
                    "smlad {a2}, {t}, {xa}, {a2}\n",
                    "sxtb16 {t}, {w}, ror #8\n",
                    "smlad {a2}, {t}, {xb}, {a2}\n",
                    "ldr {w}, [{p}], #4\n",
                    "sxtb16 {t}, {w}\n",
                    "smlad {a0}, {t}, {xa}, {a0}\n",
                    "sxtb16 {t}, {w}, ror #8\n",
                    "smlad {a0}, {t}, {xb}, {a0}\n",
                )
            };
        }
        // SAFETY: the caller guarantees the reads are in bounds.
        unsafe {
            core::arch::asm!(
                "2:",
                group!(),
                group!(),
                group!(),
                group!(),
                "subs {n}, {n}, #1",
                "bne 2b",
                xa = out(reg) _,
                xb = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                xp = inout(reg) pairs => _,
                p = inout(reg) row0 => _,
                q = inout(reg) row0.add(2 * stride) => _,
                s = in(reg) stride,
                n = inout(reg) iterations => _,
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                a2 = inout(reg) a2,
                options(nostack, readonly),
            );
        }
        [a0, a1, a2]
    }

    /// One row, for the rows left over after the passes of three.
    unsafe fn row1(row: *const u8, pairs: *const u32, iterations: usize) -> i32 {
        let mut a0 = 0i32;
        macro_rules! group {
            () => {
                concat!(
                    "ldrd {xa}, {xb}, [{xp}], #8\n",
                    "ldr {w}, [{p}], #4\n",
                    "sxtb16 {t}, {w}\n",
                    "smlad {a0}, {t}, {xa}, {a0}\n",
                    "sxtb16 {t}, {w}, ror #8\n",
                    "smlad {a0}, {t}, {xb}, {a0}\n",
                )
            };
        }
        // SAFETY: the caller guarantees the reads are in bounds.
        unsafe {
            core::arch::asm!(
                "2:",
                group!(),
                group!(),
                group!(),
                group!(),
                "subs {n}, {n}, #1",
                "bne 2b",
                xa = out(reg) _,
                xb = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                xp = inout(reg) pairs => _,
                p = inout(reg) row => _,
                n = inout(reg) iterations => _,
                a0 = inout(reg) a0,
                options(nostack, readonly),
            );
        }
        a0
    }
}

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;

    /// xorshift: deterministic test data without a dependency.
    fn data(seed: u64, n: usize) -> impl Iterator<Item = u64> {
        let mut s = seed | 1;
        (0..n).map(move |_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        })
    }

    #[test]
    fn portable_matches_the_textbook_sum_for_extreme_values() {
        for (d_in, d_out) in [(130, 128), (128, 9), (1, 1), (7, 5)] {
            let weights: std::vec::Vec<u8> = data(d_in as u64, d_in * d_out).map(|v| [0x80, 0x81, 0x7F, v as u8][(v >> 8) as usize % 4]).collect();
            let x: std::vec::Vec<i16> = data(3, d_in).map(|v| [-127, 127, 255, (v % 511) as i16 - 255][(v >> 9) as usize % 4]).collect();
            let mut acc = std::vec![0; d_out];
            matvec_portable(&weights, &x, &mut acc);
            for (j, a) in acc.iter().enumerate() {
                let expected: i64 = (0..d_in).map(|i| weights[j * d_in + i] as i8 as i64 * x[i] as i64).sum();
                assert_eq!(*a as i64, expected);
            }
        }
    }
}
