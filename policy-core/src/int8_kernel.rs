//! The int8 layer product `acc[j] = sum_i w[j * d_in + i] * x[i]` (wrapping i32), with a DSP
//! kernel for Cortex-M4/M7 (ARMv7E-M), AVX2 / AVX-512 kernels for x86_64 hosts and a portable
//! one everywhere else.
//!
//! The DSP kernel uses SMLAD (two 16 x 16 multiply-accumulates per instruction). The i16
//! activations are what SMLAD wants; the i8 weights are widened in pairs by SXTB16, which takes
//! bytes 0 and 2 (or, rotated, 1 and 3) of a word, so the activations are first reordered into
//! the pairs (x0, x2), (x1, x3) of every group of four. Three output rows are computed per pass
//! to share each activation load. Integer sums are exact, so both kernels give identical bits
//! (the self-test checks that on the target).
//!
//! The Cortex-M0 kernel (ARMv6-M: no SIMD, no DSP, loads with register offsets only) computes
//! four rows per pass in assembly from activations widened once to i32.
//!
//! `matvec_widened` takes the same weights widened to i16 (`Network::attach_widened`): then
//! SMLAD multiplies them as stored, no SXTB16 and no reordering, for twice the weights' memory.

/// Portable kernel: any target, any shape.
pub fn matvec_portable(weights: &[u8], x: &[i16], acc: &mut [i32]) {
    let d_in = x.len();
    for (j, a) in acc.iter_mut().enumerate() {
        *a = dot_i8(&weights[j * d_in..(j + 1) * d_in], x);
    }
}

/// Sixteen lanes of partial sums, like `f32_kernel::dot_portable`; i16 x i16 products are what
/// SIMD units (and the Cortex-M4's SMLAD) multiply in pairs. No lane can overflow: |w| <= 128,
/// |x| <= 32767 and at most MAX_WIDTH / 16 terms per lane (the row sum stays below 2^30).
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
    acc.iter().sum::<i32>().wrapping_add(row_tail(row, x, chunks * LANES))
}

/// Inputs `body..` of one row (`row` is the whole row), in scalar: what a kernel's wide loop
/// leaves over.
#[inline]
fn row_tail(row: &[u8], x: &[i16], body: usize) -> i32 {
    row[body..].iter().zip(&x[body..]).fold(0i32, |sum, (&w, &x)| sum.wrapping_add(w as i8 as i32 * x as i32))
}

/// The layer product with the fastest kernel this target has. `weights` holds `acc.len()` rows
/// of `x.len()` i8 values (as bytes), output-major.
pub fn matvec(weights: &[u8], x: &[i16], acc: &mut [i32]) {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    dsp::matvec(weights, x, acc);
    #[cfg(target_arch = "x86_64")]
    x86::matvec(weights, x, acc);
    #[cfg(all(target_arch = "arm", not(target_feature = "dsp")))]
    m0::matvec(weights, x, acc);
    #[cfg(not(any(target_arch = "arm", target_arch = "x86_64")))]
    matvec_portable(weights, x, acc);
}

/// The layer product with i16 weights (little-endian bytes, `acc.len()` rows of `x.len()`): the
/// int8 weights widened once (see `Network::attach_widened`), so a DSP core multiplies pairs as
/// they lie in memory instead of unpacking bytes. Same wrapping i32 sums as `matvec`.
pub fn matvec_widened(weights: &[u8], x: &[i16], acc: &mut [i32]) {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    dsp::matvec_widened(weights, x, acc);
    #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
    matvec_widened_portable(weights, x, acc);
}

/// Portable `matvec_widened`: any target, any shape.
pub fn matvec_widened_portable(weights: &[u8], x: &[i16], acc: &mut [i32]) {
    let d_in = x.len();
    assert!(weights.len() == 2 * d_in * acc.len(), "matvec_widened: weights are not acc.len() rows of x.len() i16");
    for (a, row) in acc.iter_mut().zip(weights.chunks_exact(2 * d_in.max(1))) {
        *a = row.chunks_exact(2).zip(x).map(|(w, &x)| i16::from_le_bytes([w[0], w[1]]) as i32 * x as i32).fold(0, i32::wrapping_add);
    }
}

/// The Cortex-M0 (ARMv6-M) kernel. A signed byte load takes a register offset only, so one index
/// register walks four rows at once; the activations are widened to i32 first, so each is one
/// word load with an immediate offset, shared by the four rows; the sums live in high registers,
/// whose ADD leaves the flags alone. 58 instructions per 4 inputs of 4 rows: 3.6 per
/// multiply-accumulate (the self-test checks it against the portable kernel on the target).
#[cfg(all(target_arch = "arm", not(target_feature = "dsp")))]
pub mod m0 {
    use core::mem::MaybeUninit;

    use crate::weights::MAX_WIDTH;

    /// Inputs per loop iteration.
    const STEP: usize = 4;
    const ROWS_PER_PASS: usize = 4;

    /// Passes of four rows; a last pass of fewer repeats its last row. Panics if the slices do
    /// not have the documented shapes.
    pub fn matvec(weights: &[u8], x: &[i16], acc: &mut [i32]) {
        let (d_in, d_out) = (x.len(), acc.len());
        assert!(d_in <= MAX_WIDTH && weights.len() == d_in * d_out, "matvec: weights are not acc.len() rows of x.len()");
        // Only the first d_in are written and read: zeroing all of them would cost a thousand
        // instructions per layer.
        let mut wide = [MaybeUninit::<i32>::uninit(); MAX_WIDTH];
        for (w, &v) in wide.iter_mut().zip(x) {
            w.write(v as i32);
        }
        let body = d_in / STEP * STEP;
        let row = |j: usize| &weights[j * d_in..(j + 1) * d_in];
        for (pass, out) in acc.chunks_mut(ROWS_PER_PASS).enumerate() {
            let rows: [&[u8]; ROWS_PER_PASS] = core::array::from_fn(|r| row(pass * ROWS_PER_PASS + r.min(out.len() - 1)));
            // SAFETY: every row holds `d_in >= body` bytes, and the first `d_in` words of `wide`
            // are written.
            let sums = if body > 0 { unsafe { rows4(rows.map(|r| r.as_ptr()), wide.as_ptr().cast(), body) } } else { [0; ROWS_PER_PASS] };
            for ((a, sum), row) in out.iter_mut().zip(sums).zip(rows) {
                *a = sum.wrapping_add(super::row_tail(row, x, body));
            }
        }
    }

    /// Four rows times `x`, `body` (a positive multiple of 4) inputs. The index runs from `-body`
    /// up to 0 against pointers to the rows' ends, so its last increment sets the loop's flags.
    /// r6 and r7 (which asm operands may not name) are saved on the stack.
    unsafe fn rows4(rows: [*const u8; ROWS_PER_PASS], x: *const i32, body: usize) -> [i32; ROWS_PER_PASS] {
        // High registers are clobbers only in Thumb-1 asm: the sums leave through r0-r3.
        let (a0, a1, a2, a3): (i32, i32, i32, i32);
        // One input of the four rows: x in r6, weights in r7, index r5.
        macro_rules! input {
            ($offset:literal) => {
                concat!(
                    "ldr r6, [r4, #", $offset, "]\n",
                    "ldrsb r7, [r0, r5]\n",
                    "muls r7, r6, r7\n",
                    "add r8, r7\n",
                    "ldrsb r7, [r1, r5]\n",
                    "muls r7, r6, r7\n",
                    "add r9, r7\n",
                    "ldrsb r7, [r2, r5]\n",
                    "muls r7, r6, r7\n",
                    "add r10, r7\n",
                    "ldrsb r7, [r3, r5]\n",
                    "muls r7, r6, r7\n",
                    "add r11, r7\n",
                )
            };
        }
        // SAFETY: the caller guarantees `body` bytes of each row and `body` words of `x`; r6 and
        // r7 are restored before the block ends.
        unsafe {
            core::arch::asm!(
                "push {{r6, r7}}",
                "movs r7, #0",
                "mov r8, r7",
                "mov r9, r7",
                "mov r10, r7",
                "mov r11, r7",
                "2:",
                input!("0"),
                "adds r5, r5, #1",
                input!("4"),
                "adds r5, r5, #1",
                input!("8"),
                "adds r5, r5, #1",
                input!("12"),
                "adds r4, r4, #16",
                "adds r5, r5, #1",
                "bne 2b",
                "mov r0, r8",
                "mov r1, r9",
                "mov r2, r10",
                "mov r3, r11",
                "pop {{r6, r7}}",
                inout("r0") rows[0].add(body) => a0,
                inout("r1") rows[1].add(body) => a1,
                inout("r2") rows[2].add(body) => a2,
                inout("r3") rows[3].add(body) => a3,
                inout("r4") x => _,
                inout("r5") (body as isize).wrapping_neg() => _,
                out("r8") _,
                out("r9") _,
                out("r10") _,
                out("r11") _,
                options(readonly),
            );
        }
        [a0, a1, a2, a3]
    }
}

/// x86_64 host kernels. VPMOVSXBW widens the i8 weights to i16 and VPMADDWD multiplies them
/// with the activations, adding adjacent pairs into i32 lanes (AVX2, 16 inputs per step), or
/// VPDPWSSD does both and the accumulation in one instruction (AVX-512 VNNI, 32 inputs per step,
/// chosen at run time, as is AVX2 itself: without it the portable kernel runs). Four rows per pass share each activation load and one transposed
/// reduction. Nothing overflows: a lane pair is at most 2 x 128 x 32767, a row at most
/// MAX_WIDTH x 128 x 32767 < 2^31.
#[cfg(target_arch = "x86_64")]
pub mod x86 {
    use crate::f32_kernel::x86::{Simd, simd};
    use core::arch::x86_64::*;

    const ROWS_PER_PASS: usize = 4;

    /// The layer product with AVX-512 VNNI where the CPU has it, else AVX2, else portable.
    pub fn matvec(weights: &[u8], x: &[i16], acc: &mut [i32]) {
        // SAFETY: each kernel runs only where its instructions were detected.
        match simd() {
            Simd::Avx512 => unsafe { matvec_avx512(weights, x, acc) },
            Simd::Avx2 => unsafe { matvec_avx2(weights, x, acc) },
            Simd::Scalar => super::matvec_portable(weights, x, acc),
        }
    }

    /// One layer kernel per instruction set: passes of `ROWS_PER_PASS` rows, then single rows;
    /// `$lanes` covers the inputs `..$covered(d_in)`, the rest are added in scalar.
    macro_rules! layer_kernel {
        ($(#[$doc:meta])* $name:ident, $feature:literal, $lanes:ident, $covered:path) => {
            $(#[$doc])*
            /// Panics unless `weights` holds `acc.len()` rows of `x.len()` i8.
            ///
            /// # Safety
            #[doc = concat!("Only on a CPU with ", $feature, ".")]
            #[target_feature(enable = $feature)]
            pub fn $name(weights: &[u8], x: &[i16], acc: &mut [i32]) {
                let d_in = x.len();
                assert!(weights.len() == d_in * acc.len(), "matvec: weights are not acc.len() rows of x.len()");
                if d_in == 0 {
                    acc.fill(0);
                    return;
                }
                let body = $covered(d_in);
                let mut rows = weights.chunks_exact(d_in * ROWS_PER_PASS);
                let mut outs = acc.chunks_exact_mut(ROWS_PER_PASS);
                for (w, y) in (&mut rows).zip(&mut outs) {
                    let sums = sum4($lanes::<ROWS_PER_PASS>(w, x, body));
                    for (r, (y, sum)) in y.iter_mut().zip(sums).enumerate() {
                        *y = if body < d_in { sum.wrapping_add(super::row_tail(&w[r * d_in..(r + 1) * d_in], x, body)) } else { sum };
                    }
                }
                for (w, y) in rows.remainder().chunks_exact(d_in).zip(outs.into_remainder()) {
                    let [lanes] = $lanes::<1>(w, x, body);
                    *y = sum1(lanes).wrapping_add(super::row_tail(w, x, body));
                }
            }
        };
    }

    layer_kernel!(
        /// AVX2 (x86-64-v3).
        matvec_avx2,
        "avx2",
        lanes_avx2,
        whole_steps_avx2
    );
    layer_kernel!(
        /// AVX-512 F + BW + VL + VNNI: call only where `has_avx512()`.
        matvec_avx512,
        "avx512f,avx512bw,avx512vl,avx512vnni",
        lanes_avx512,
        all_inputs
    );

    /// The AVX2 kernel steps 16 inputs at a time.
    #[inline]
    fn whole_steps_avx2(d_in: usize) -> usize {
        d_in / 16 * 16
    }

    /// The AVX-512 kernel takes the last partial step with masked loads.
    #[inline]
    fn all_inputs(d_in: usize) -> usize {
        d_in
    }

    /// The `R` rows in `w` times `x[..body]`: per row, eight i32 lanes that sum to the product.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn lanes_avx2<const R: usize>(w: &[u8], x: &[i16], body: usize) -> [__m256i; R] {
        const STEP: usize = 16;
        let d_in = x.len();
        let mut lanes = [_mm256_setzero_si256(); R];
        for i in (0..body).step_by(STEP) {
            // SAFETY: inputs i..i + STEP of x and of each of the R rows of w are in bounds
            // (body <= d_in, w is R rows of d_in); unaligned loads.
            unsafe {
                let xs = _mm256_loadu_si256(x.as_ptr().add(i).cast());
                for (r, lanes) in lanes.iter_mut().enumerate() {
                    let ws = _mm256_cvtepi8_epi16(_mm_loadu_si128(w.as_ptr().add(r * d_in + i).cast()));
                    *lanes = _mm256_add_epi32(*lanes, _mm256_madd_epi16(ws, xs));
                }
            }
        }
        lanes
    }

    /// As `lanes_avx2`, 32 inputs per step, the last (partial) step with masked loads (masked-off
    /// inputs read as 0 and touch no memory); the two halves of each row's 16 lanes are added.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
    fn lanes_avx512<const R: usize>(w: &[u8], x: &[i16], body: usize) -> [__m256i; R] {
        const STEP: usize = 32;
        let d_in = x.len();
        let whole = body / STEP * STEP;
        let mut lanes = [_mm512_setzero_si512(); R];
        for i in (0..whole).step_by(STEP) {
            // SAFETY: as in `lanes_avx2`.
            unsafe {
                let xs = _mm512_loadu_si512(x.as_ptr().add(i).cast());
                for (r, lanes) in lanes.iter_mut().enumerate() {
                    let ws = _mm512_cvtepi8_epi16(_mm256_loadu_si256(w.as_ptr().add(r * d_in + i).cast()));
                    *lanes = _mm512_dpwssd_epi32(*lanes, ws, xs);
                }
            }
        }
        if whole < body {
            let mask: __mmask32 = (1 << (body - whole)) - 1;
            // SAFETY: the mask selects inputs whole..body, in bounds as above.
            unsafe {
                let xs = _mm512_maskz_loadu_epi16(mask, x.as_ptr().add(whole));
                for (r, lanes) in lanes.iter_mut().enumerate() {
                    let ws = _mm512_cvtepi8_epi16(_mm256_maskz_loadu_epi8(mask, w.as_ptr().add(r * d_in + whole).cast()));
                    *lanes = _mm512_dpwssd_epi32(*lanes, ws, xs);
                }
            }
        }
        lanes.map(|v| _mm256_add_epi32(_mm512_castsi512_si256(v), _mm512_extracti64x4_epi64::<1>(v)))
    }

    /// The lane sums of four rows at once (integer sums: any order gives the same bits).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn sum4(v: [__m256i; 4]) -> [i32; 4] {
        // [v0, v1, v2, v3] per 128-bit half, then the halves added.
        let h = _mm256_hadd_epi32(_mm256_hadd_epi32(v[0], v[1]), _mm256_hadd_epi32(v[2], v[3]));
        let s = _mm_add_epi32(_mm256_castsi256_si128(h), _mm256_extracti128_si256::<1>(h));
        [_mm_extract_epi32::<0>(s), _mm_extract_epi32::<1>(s), _mm_extract_epi32::<2>(s), _mm_extract_epi32::<3>(s)]
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn sum1(v: __m256i) -> i32 {
        let s4 = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
        let s2 = _mm_add_epi32(s4, _mm_unpackhi_epi64(s4, s4));
        _mm_cvtsi128_si32(_mm_add_epi32(s2, _mm_shuffle_epi32::<1>(s2)))
    }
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
        let tail = |j: usize| super::row_tail(&weights[j * d_in..(j + 1) * d_in], x, body);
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

    /// Words (of two i16) per row and pass of `rows2`'s unrolled loop: four LDM of four.
    const WIDE_WORDS_PER_ITERATION: usize = 16;

    /// `super::matvec_widened` with SMLAD on the pairs as stored: two rows per pass, each LDM
    /// loads four words of a row or of `x`, so 16 multiply-accumulates cost 11 instructions.
    /// Shapes LDM cannot read (odd `d_in`, rows or `x` not word-aligned) take the portable loop.
    pub fn matvec_widened(weights: &[u8], x: &[i16], acc: &mut [i32]) {
        let (d_in, d_out) = (x.len(), acc.len());
        assert!(weights.len() == 2 * d_in * d_out, "matvec_widened: weights are not acc.len() rows of x.len() i16");
        let word_aligned = |p: *const u8| p as usize % 4 == 0;
        if d_in == 0 || d_in % 2 != 0 || !word_aligned(weights.as_ptr()) || !word_aligned(x.as_ptr().cast()) {
            return super::matvec_widened_portable(weights, x, acc);
        }
        let words = d_in / 2;
        let (iterations, rest) = (words / WIDE_WORDS_PER_ITERATION, words % WIDE_WORDS_PER_ITERATION);
        let row_bytes = 2 * d_in;
        for (rows, sums) in weights.chunks_exact(2 * row_bytes).zip(acc.chunks_exact_mut(2)) {
            // SAFETY: `rows` holds two rows of `row_bytes`, `x` has `words` words, all word-aligned
            // (checked above) as LDM needs.
            let (s0, s1) = unsafe { rows2(rows.as_ptr(), rows.as_ptr().add(row_bytes), x.as_ptr().cast(), iterations, rest) };
            sums[0] = s0;
            sums[1] = s1;
        }
        if let Some(last) = acc.chunks_exact_mut(2).into_remainder().first_mut() {
            let row = weights[weights.len() - row_bytes..].as_ptr();
            // SAFETY: as above; the odd last row is read twice and its second sum dropped.
            *last = unsafe { rows2(row, row, x.as_ptr().cast(), iterations, rest) }.0;
        }
    }

    /// Two rows of i16 pairs against `x`: `iterations` x 16 words, then `rest` single words.
    /// Fourteen registers: r6 and r7 (which asm operands may not name) are saved on the stack.
    unsafe fn rows2(row0: *const u8, row1: *const u8, x: *const u32, iterations: usize, rest: usize) -> (i32, i32) {
        let (a0, a1): (i32, i32);
        macro_rules! block {
            () => {
                concat!(
                    "ldm r12!, {{r3, r4, r5, r6}}\n",
                    "ldm r2!, {{r8, r9, r10, r11}}\n",
                    "smlad r0, r8, r3, r0\n",
                    "smlad r0, r9, r4, r0\n",
                    "smlad r0, r10, r5, r0\n",
                    "smlad r0, r11, r6, r0\n",
                    "ldm lr!, {{r8, r9, r10, r11}}\n",
                    "smlad r1, r8, r3, r1\n",
                    "smlad r1, r9, r4, r1\n",
                    "smlad r1, r10, r5, r1\n",
                    "smlad r1, r11, r6, r1\n",
                )
            };
        }
        // SAFETY: the caller guarantees the reads are in bounds and aligned; r4, r6 and r7 are
        // restored before the block ends (r4 carries `rest` across the main loop).
        unsafe {
            core::arch::asm!(
                "push {{r4, r6, r7}}",
                "movs r7, r3",
                "beq 3f",
                "2:",
                block!(),
                block!(),
                block!(),
                block!(),
                "subs r7, r7, #1",
                "bne 2b",
                "3:",
                "ldr r7, [sp]",
                "cbz r7, 5f",
                "4:",
                "ldr r3, [r12], #4",
                "ldr r8, [r2], #4",
                "smlad r0, r8, r3, r0",
                "ldr r9, [lr], #4",
                "smlad r1, r9, r3, r1",
                "subs r7, r7, #1",
                "bne 4b",
                "5:",
                "pop {{r4, r6, r7}}",
                inout("r0") 0i32 => a0,
                inout("r1") 0i32 => a1,
                inout("r2") row0 => _,
                inout("lr") row1 => _,
                inout("r12") x => _,
                inout("r3") iterations => _,
                inout("r4") rest => _,
                out("r5") _,
                out("r8") _,
                out("r9") _,
                out("r10") _,
                out("r11") _,
                options(readonly),
            );
        }
        (a0, a1)
    }

    /// One row of i16 weights (little-endian bytes) times i16 activations, summed in i64 with
    /// SMLALD: the output layer's product. `None` for shapes LDM cannot read (as above).
    pub fn dot_i16(row: &[u8], x: &[i16]) -> Option<i64> {
        let word_aligned = |p: *const u8| p as usize % 4 == 0;
        if row.len() != 2 * x.len() || x.is_empty() || x.len() % 2 != 0 || !word_aligned(row.as_ptr()) || !word_aligned(x.as_ptr().cast()) {
            return None;
        }
        let words = x.len() / 2;
        let (iterations, rest) = (words / 4, words % 4);
        let (lo, hi): (u32, i32);
        // SAFETY: `row` and `x` hold `words` aligned words each (checked); r6 and r7 are restored.
        unsafe {
            core::arch::asm!(
                "push {{r6, r7}}",
                "movs r7, r3",
                "beq 3f",
                "2:",
                "ldm r12!, {{r3, r4, r5, r6}}",
                "ldm r2!, {{r8, r9, r10, r11}}",
                "smlald r0, r1, r8, r3",
                "smlald r0, r1, r9, r4",
                "smlald r0, r1, r10, r5",
                "smlald r0, r1, r11, r6",
                "subs r7, r7, #1",
                "bne 2b",
                "3:",
                "cmp lr, #0",
                "beq 5f",
                "4:",
                "ldr r3, [r12], #4",
                "ldr r8, [r2], #4",
                "smlald r0, r1, r8, r3",
                "subs lr, lr, #1",
                "bne 4b",
                "5:",
                "pop {{r6, r7}}",
                inout("r0") 0u32 => lo,
                inout("r1") 0i32 => hi,
                inout("r2") row.as_ptr() => _,
                inout("r12") x.as_ptr() => _,
                inout("r3") iterations => _,
                inout("lr") rest => _,
                out("r4") _,
                out("r5") _,
                out("r8") _,
                out("r9") _,
                out("r10") _,
                out("r11") _,
                options(readonly),
            );
        }
        Some(((hi as i64) << 32) | lo as i64)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;

    fn data(seed: u64, n: usize) -> impl Iterator<Item = u64> {
        let mut rng = crate::stand_in::Rng::new(seed);
        (0..n).map(move |_| rng.next_u64())
    }


    type Kernel = fn(&[u8], &[i16], &mut [i32]);

    /// Every kernel this machine runs.
    fn kernels() -> std::vec::Vec<(&'static str, Kernel)> {
        #[allow(unused_mut)]
        let mut kernels: std::vec::Vec<(&'static str, Kernel)> = std::vec![("portable", matvec_portable), ("matvec", matvec)];
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each kernel only where its instructions were detected.
            if crate::f32_kernel::x86::has_avx2() {
                kernels.push(("avx2", |w, x, acc| unsafe { x86::matvec_avx2(w, x, acc) }));
            }
            if crate::f32_kernel::x86::has_avx512() {
                kernels.push(("avx512", |w, x, acc| unsafe { x86::matvec_avx512(w, x, acc) }));
            }
        }
        kernels
    }

    fn textbook(weights: &[u8], x: &[i16], j: usize) -> i64 {
        let d_in = x.len();
        (0..d_in).map(|i| weights[j * d_in + i] as i8 as i64 * x[i] as i64).sum()
    }

    #[test]
    fn every_kernel_matches_the_textbook_sum_for_extreme_values() {
        let shapes = [(130, 128), (128, 9), (256, 7), (1, 1), (7, 5), (15, 4), (16, 4), (31, 3), (32, 8), (33, 6), (63, 5), (65, 2), (0, 3)];
        for (name, kernel) in kernels() {
            for (d_in, d_out) in shapes {
                // -128, -127, 127 and random weights; activations at +-32767 and random in range.
                let weights: std::vec::Vec<u8> = data(d_in as u64, d_in * d_out).map(|v| [0x80, 0x81, 0x7F, v as u8][(v >> 8) as usize % 4]).collect();
                let x: std::vec::Vec<i16> =
                    data(3, d_in).map(|v| [-32767, 32767, 255, ((v % 65535) as i32 - 32767) as i16][(v >> 17) as usize % 4]).collect();
                // An odd start: the kernels must not assume aligned rows.
                let mut shifted = std::vec![0u8; weights.len() + 1];
                shifted[1..].copy_from_slice(&weights);
                for weights in [&weights[..], &shifted[1..]] {
                    let mut acc = std::vec![i32::MIN; d_out];
                    kernel(weights, &x, &mut acc);
                    for (j, a) in acc.iter().enumerate() {
                        assert_eq!(*a as i64, textbook(weights, &x, j), "{name}: {d_in} x {d_out}, row {j}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_largest_row_sum_does_not_overflow() {
        // -128 x -32767 over the widest row: 1,073,709,056, half of i32::MAX.
        let (d_in, d_out) = (crate::weights::MAX_WIDTH, 5);
        let (weights, x) = (std::vec![0x80u8; d_in * d_out], std::vec![-32767i16; d_in]);
        for (name, kernel) in kernels() {
            let mut acc = std::vec![0; d_out];
            kernel(&weights, &x, &mut acc);
            assert_eq!(acc, std::vec![128 * 32767 * d_in as i32; d_out], "{name}");
        }
    }
}
