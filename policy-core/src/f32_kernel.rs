//! The f32 dot product of a weight row (little-endian f32 bytes) with the activations, an FPU
//! kernel for Cortex-M4F/M7 (VLDM + VMLA) that gives the same bits, and a host kernel over the
//! weights input-major that skips zero inputs, also with the same bits (`matvec_columns`).
//!
//! The summation order is fixed: `LANES` partial sums over the chunks, the tail added in order,
//! then a fixed pairwise tree. VMLA.F32 is a chained (not fused) multiply-add: it rounds the
//! product, then the sum, exactly like `acc += w * x` in Rust, so the FPU kernel is bit-identical
//! (the self-test compares every Q-value with the host's).

use crate::weights::{MAX_WIDTH, f32_at};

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

/// `out[j]` = the dot product of row `j` of `weights` (`out.len()` rows of `x.len()` f32, as
/// little-endian bytes, output-major) with `x`, with the fastest kernel this target has.
/// Panics if `weights` does not hold exactly those rows.
pub fn matvec(weights: &[u8], x: &[f32], out: &mut [f32]) {
    assert!(weights.len() == 4 * x.len() * out.len(), "matvec: weights are not out.len() rows of x.len() f32");
    #[cfg(target_arch = "x86_64")]
    x86::matvec(weights, x, out);
    #[cfg(not(target_arch = "x86_64"))]
    matvec_rows(weights, x, out);
}

/// `matvec` one row at a time with `dot`.
fn matvec_rows(weights: &[u8], x: &[f32], out: &mut [f32]) {
    for (j, y) in out.iter_mut().enumerate() {
        *y = dot(&weights[4 * j * x.len()..4 * (j + 1) * x.len()], x);
    }
}

/// Outputs per tile of the columns layout: each input's weights for a tile's outputs fill one
/// 64-byte line, and a tile's lines follow each other, so a tile is one stream of reads.
pub const TILE: usize = 16;

/// f32 values `matvec_columns` takes for a layer: `d_in` lines of `TILE` per tile of outputs,
/// the last tile padded with zero weights.
pub const fn columns_len(d_in: usize, d_out: usize) -> usize {
    d_in * d_out.next_multiple_of(TILE)
}

/// Value `v` of a layer's columns (`d_in` inputs): the output and input whose weight it holds.
/// An output at or past the layer's `d_out` is the last tile's zero padding.
pub const fn column_value(d_in: usize, v: usize) -> (usize, usize) {
    let (tile, line) = (v / (TILE * d_in), v % (TILE * d_in));
    (tile * TILE + line % TILE, line / TILE)
}

/// `matvec` over the weights in tiles (`columns`: for each tile of `TILE` outputs, for each input
/// in order, its weights for those outputs, as little-endian f32; see
/// `Network::attach_transposed`), skipping inputs that are exactly zero where most are, as ReLU
/// outputs often are: their weights are never read. Output `j` is `dot_portable`'s sequence of
/// f32 operations (input `i` into partial sum `i % LANES`, the tree, then the tail) minus
/// products w * ±0: a sum that starts at +0.0 never becomes -0.0 under round-to-nearest, so
/// adding ±0.0 never changes it, and the bits stay the same. Separate multiply and add (Rust
/// never fuses them), vectorised over a tile's outputs, so a partial sum's tree is done once per
/// tile rather than once per output.
/// Panics unless `columns` holds `columns_len(x.len(), out.len())` f32 and `x.len() <= MAX_WIDTH`.
pub fn matvec_columns(columns: &[u8], x: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    match x86::simd() {
        // SAFETY: each kernel only where its instructions were detected.
        x86::Simd::Avx512 => return unsafe { x86::matvec_columns_avx512(columns, x, out) },
        x86::Simd::Avx2 => return unsafe { x86::matvec_columns_avx2(columns, x, out) },
        x86::Simd::Scalar => {}
    }
    matvec_columns_sparse::<1>(columns, x, out)
}

/// Whether `matvec_columns` beats the row kernels on `x`: always with AVX-512 (a tile's 16
/// partial sums in 16 registers); elsewhere when at least 5/8 of `x` is zero, as the columns
/// it does read come slower than rows.
pub fn columns_pay_off(x: &[f32]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx512() {
        return true;
    }
    8 * x.iter().filter(|&&x| x == 0.0).count() >= 5 * x.len()
}

fn check_columns(columns: &[u8], x: &[f32], out: &[f32]) {
    assert!(columns.len() == 4 * columns_len(x.len(), out.len()) && x.len() <= MAX_WIDTH, "matvec_columns: columns are not columns_len(x.len(), out.len()) f32, or x.len() > MAX_WIDTH");
}

/// `matvec_columns` over the nonzero inputs, lane by lane, `T` tiles at a time (independent
/// chains of adds), then one at a time; inlined into each instruction set's build.
#[inline(always)]
pub fn matvec_columns_sparse<const T: usize>(columns: &[u8], x: &[f32], out: &mut [f32]) {
    check_columns(columns, x, out);
    let (weights, lanes) = (columns.as_chunks::<4>().0, LaneInputs::new(x));
    let first = out.len() / (T * TILE) * T;
    let mut groups = out.chunks_exact_mut(T * TILE);
    for (g, y) in (&mut groups).enumerate() {
        let sums = tiles::<T>(weights, x, T * g, &lanes);
        for (y, sums) in y.chunks_exact_mut(TILE).zip(&sums) {
            y.copy_from_slice(sums);
        }
    }
    for (t, y) in groups.into_remainder().chunks_mut(TILE).enumerate() {
        let [sums] = tiles::<1>(weights, x, first + t, &lanes);
        y.copy_from_slice(&sums[..y.len()]);
    }
}

/// The nonzero inputs of the whole chunks, lane by lane: bit `c` of lane `k`'s mask is set when
/// input `c * LANES + k` is not zero. Built without a branch per input (which are zero is
/// unpredictable), vectorised over the lanes.
struct LaneInputs {
    masks: [u16; LANES],
}

const _: () = assert!(MAX_WIDTH / LANES <= 16, "a lane's chunks fit a u16 mask");

impl LaneInputs {
    #[inline(always)]
    fn new(x: &[f32]) -> Self {
        let mut masks = [0u16; LANES];
        for (c, chunk) in x.as_chunks::<LANES>().0.iter().enumerate() {
            for (mask, &x) in masks.iter_mut().zip(chunk) {
                *mask |= u16::from(x != 0.0) << c;
            }
        }
        Self { masks }
    }

    /// Lane `k`'s nonzero inputs, in order.
    #[inline(always)]
    fn lane(&self, k: usize) -> impl Iterator<Item = usize> {
        let mut mask = self.masks[k];
        core::iter::from_fn(move || {
            let chunk = (mask != 0).then(|| mask.trailing_zeros() as usize);
            mask &= mask.wrapping_sub(1);
            chunk.map(|c| c * LANES + k)
        })
    }
}

type Tile = [f32; TILE];

/// Tiles `first..first + T`: per lane, its nonzero inputs' products summed in order;
/// `dot_portable`'s tree over the lanes, each lane summed where the tree takes it (so the
/// partial sums stay in registers); then the tail.
#[inline(always)]
fn tiles<const T: usize>(weights: &[[u8; 4]], x: &[f32], first: usize, lanes: &LaneInputs) -> [Tile; T] {
    const _: () = assert!(LANES == 16, "the tree is written out for 16 partial sums");
    // Macros, not closures: closures of this big are not inlined, and their arrays travel
    // through memory.
    macro_rules! lane {
        ($k:expr) => {
            lane_sum::<T>(weights, x, first, lanes.lane($k))
        };
    }
    macro_rules! a {
        ($k:expr) => {
            plus(lane!($k), lane!($k + 8))
        };
    }
    macro_rules! b {
        ($k:expr) => {
            plus(a!($k), a!($k + 4))
        };
    }
    macro_rules! c {
        ($k:expr) => {
            plus(b!($k), b!($k + 2))
        };
    }
    let tail = lane_sum::<T>(weights, x, first, x.len() / LANES * LANES..x.len());
    plus(plus(c!(0), c!(1)), tail)
}

/// The products of `inputs` summed in order, from +0.0.
#[inline(always)]
fn lane_sum<const T: usize>(weights: &[[u8; 4]], x: &[f32], first: usize, inputs: impl Iterator<Item = usize>) -> [Tile; T] {
    let mut sum = [[0.0; TILE]; T];
    for i in inputs {
        sum = plus_products(sum, weights, x.len(), first, i, x[i]);
    }
    sum
}

/// `sum + weights * x` over input `i`'s line in each of tiles `first..first + T`.
#[inline(always)]
fn plus_products<const T: usize>(mut sum: [Tile; T], weights: &[[u8; 4]], d_in: usize, first: usize, i: usize, x: f32) -> [Tile; T] {
    for (t, sum) in sum.iter_mut().enumerate() {
        let start = ((first + t) * d_in + i) * TILE;
        let line = <&[[u8; 4]; TILE]>::try_from(&weights[start..start + TILE]).expect("a tile's line");
        for (sum, w) in sum.iter_mut().zip(line) {
            *sum += f32::from_le_bytes(*w) * x;
        }
    }
    sum
}

#[inline(always)]
fn plus<const T: usize>(mut a: [Tile; T], b: [Tile; T]) -> [Tile; T] {
    for (a, b) in a.iter_mut().zip(b) {
        for (a, b) in a.iter_mut().zip(b) {
            *a += b;
        }
    }
    a
}

/// The dot product of one row with the fastest one-row kernel this target has.
pub fn dot(row: &[u8], x: &[f32]) -> f32 {
    #[cfg(all(target_arch = "arm", target_feature = "fpregs", target_feature = "mclass"))]
    return fpu::dot(row, x);
    #[cfg(not(all(target_arch = "arm", target_feature = "fpregs", target_feature = "mclass")))]
    dot_portable(row, x)
}

/// x86_64 host kernels: AVX2 (two 8-lane registers hold a row's 16 partial sums) and AVX-512
/// (one 16-lane register), chosen at run time, so one baseline x86-64 binary runs on any x86-64
/// CPU and uses the widest vectors it has. Three (AVX2) or four (AVX-512) rows per pass
/// share each load of `x`. The products and sums are separate multiply and add instructions
/// (never FMA), lane `k` takes inputs `k`, `k + 16`, ... in order and the tree is
/// `dot_portable`'s, so every output is the same sequence of f32 operations, bit for bit.
#[cfg(target_arch = "x86_64")]
pub mod x86 {
    use super::{LANES, TILE};
    use crate::weights::{MAX_WIDTH, f32_at};
    use core::arch::x86_64::*;
    use core::sync::atomic::{AtomicU8, Ordering};

    /// The layer product with AVX-512 where the CPU has it, else AVX2, else one row at a time.
    pub fn matvec(weights: &[u8], x: &[f32], out: &mut [f32]) {
        // SAFETY: each kernel runs only where its instructions were detected.
        match simd() {
            Simd::Avx512 => unsafe { matvec_avx512(weights, x, out) },
            Simd::Avx2 => unsafe { matvec_avx2(weights, x, out) },
            Simd::Scalar => super::matvec_rows(weights, x, out),
        }
    }

    /// `matvec_columns` in AVX-512 registers: an `x` with at least a third of its inputs nonzero
    /// a tile at a time over every input (`tile_dense`), a sparser one over the nonzero inputs,
    /// four tiles at a time. The switch at a half, a third, a quarter and an eighth nonzero gave
    /// decisions of the shipped policy of 2.41, 2.03, 2.13 and 2.36 us (one quiet criterion run each).
    ///
    /// # Safety
    /// Only where `has_avx512()`.
    #[target_feature(enable = "avx512f")]
    pub fn matvec_columns_avx512(columns: &[u8], x: &[f32], out: &mut [f32]) {
        super::check_columns(columns, x, out);
        let nonzero = x.iter().filter(|&&x| x != 0.0).count();
        if 3 * nonzero < x.len() {
            return super::matvec_columns_sparse::<4>(columns, x, out);
        }
        let columns = columns.as_ptr().cast::<f32>();
        for (t, y) in out.chunks_mut(TILE).enumerate() {
            // SAFETY: tile t's x.len() lines are within the columns (checked above).
            let sums = unsafe { tile_dense(columns.wrapping_add(t * TILE * x.len()), x) };
            y.copy_from_slice(&sums[..y.len()]);
        }
    }

    /// One tile's outputs: partial sum k of all 16 in register k, over every input (zeros too:
    /// w * ±0 leaves the bits, as in `matvec_columns`), so 16 independent chains of adds; then
    /// `dot_portable`'s tree in registers, and the tail.
    ///
    /// # Safety
    /// `tile` (unaligned f32) must hold `x.len()` lines of `TILE`.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn tile_dense(tile: *const f32, x: &[f32]) -> [f32; TILE] {
        // SAFETY: the caller's: input i's line is at TILE * i.
        let products = |i: usize, x: f32| unsafe { _mm512_mul_ps(_mm512_loadu_ps(tile.add(TILE * i)), _mm512_set1_ps(x)) };
        let mut s = [_mm512_setzero_ps(); LANES];
        let (chunks, tail) = x.as_chunks::<LANES>();
        for (c, chunk) in chunks.iter().enumerate() {
            for (k, (s, &x)) in s.iter_mut().zip(chunk).enumerate() {
                *s = _mm512_add_ps(*s, products(c * LANES + k, x));
            }
        }
        let add = |a, b| _mm512_add_ps(a, b);
        let s8: [__m512; 8] = core::array::from_fn(|k| add(s[k], s[k + 8]));
        let s4: [__m512; 4] = core::array::from_fn(|k| add(s8[k], s8[k + 4]));
        let lanes = add(add(s4[0], s4[2]), add(s4[1], s4[3]));
        let whole = chunks.len() * LANES;
        let tail = tail.iter().enumerate().fold(_mm512_setzero_ps(), |sum, (i, &x)| add(sum, products(whole + i, x)));
        let mut y = [0.0; TILE];
        // SAFETY: y holds TILE f32.
        unsafe { _mm512_storeu_ps(y.as_mut_ptr(), add(lanes, tail)) };
        y
    }

    /// `matvec_columns` over the nonzero inputs in AVX2 registers, two tiles at a time.
    ///
    /// # Safety
    /// Only where `has_avx2()`.
    #[target_feature(enable = "avx2")]
    pub fn matvec_columns_avx2(columns: &[u8], x: &[f32], out: &mut [f32]) {
        super::matvec_columns_sparse::<2>(columns, x, out)
    }

    /// The widest kernels of this module and of `int8_kernel` that this CPU and its OS run.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
    pub enum Simd {
        Scalar = 0,
        /// AVX2 (x86-64-v3), YMM state saved by the OS.
        Avx2 = 1,
        /// AVX-512 F, BW, VL and VNNI, ZMM state saved by the OS.
        Avx512 = 2,
    }

    /// This CPU's `Simd`, asked once with CPUID and XGETBV: `std`'s detection is not available to
    /// a `no_std` crate. Valgrind's CPU has no AVX-512, so it counts AVX2.
    pub fn simd() -> Simd {
        const UNKNOWN: u8 = u8::MAX;
        static STATE: AtomicU8 = AtomicU8::new(UNKNOWN);
        match STATE.load(Ordering::Relaxed) {
            0 => Simd::Scalar,
            1 => Simd::Avx2,
            2 => Simd::Avx512,
            _ => {
                let simd = detect();
                STATE.store(simd as u8, Ordering::Relaxed);
                simd
            }
        }
    }

    pub fn has_avx2() -> bool {
        simd() >= Simd::Avx2
    }

    pub fn has_avx512() -> bool {
        simd() == Simd::Avx512
    }

    fn detect() -> Simd {
        let bit = |word: u32, n: u32| word & (1 << n) != 0;
        let (max_leaf, leaf1) = (__cpuid(0).eax, __cpuid(1));
        if max_leaf < 7 || !bit(leaf1.ecx, 27) || !bit(leaf1.ecx, 28) {
            return Simd::Scalar; // no leaf 7, no OSXSAVE (then XGETBV is undefined) or no AVX
        }
        let leaf7 = __cpuid_count(7, 0);
        // SAFETY: OSXSAVE is set, so XGETBV exists and XCR0 is readable.
        let xcr0 = unsafe { xgetbv0() };
        // XCR0: SSE and AVX state; then opmask, upper ZMM0-15 and ZMM16-31 state.
        const YMM_STATE: u64 = 0b0000_0110;
        const ZMM_STATE: u64 = 0b1110_0110;
        if !bit(leaf7.ebx, 5) || xcr0 & YMM_STATE != YMM_STATE {
            return Simd::Scalar;
        }
        let (avx512f, avx512bw, avx512vl) = (bit(leaf7.ebx, 16), bit(leaf7.ebx, 30), bit(leaf7.ebx, 31));
        let avx512vnni = bit(leaf7.ecx, 11);
        if avx512f && avx512bw && avx512vl && avx512vnni && xcr0 & ZMM_STATE == ZMM_STATE { Simd::Avx512 } else { Simd::Avx2 }
    }

    /// # Safety
    /// Only where CPUID reports OSXSAVE.
    #[target_feature(enable = "xsave")]
    unsafe fn xgetbv0() -> u64 {
        // SAFETY: the caller checked OSXSAVE.
        unsafe { _xgetbv(0) }
    }

    /// One layer kernel per instruction set: passes of `$rows` rows (as many as the registers
    /// hold with room to spare; the fastest measured), then single rows. `$prepare(weights, x)`
    /// makes what `$lanes` needs besides the rows and `x`.
    macro_rules! layer_kernel {
        ($(#[$doc:meta])* $vis:vis $name:ident, $feature:literal, $rows:literal, $lanes:ident, $prepare:path) => {
            $(#[$doc])*
            /// Panics unless `weights` holds `out.len()` rows of `x.len()` f32.
            ///
            /// # Safety
            #[doc = concat!("Only on a CPU with ", $feature, ".")]
            #[target_feature(enable = $feature)]
            $vis fn $name(weights: &[u8], x: &[f32], out: &mut [f32]) {
                let d_in = x.len();
                assert!(weights.len() == 4 * d_in * out.len(), "matvec: weights are not out.len() rows of x.len() f32");
                if d_in == 0 {
                    out.fill(0.0);
                    return;
                }
                let prepared = $prepare(weights, x);
                let mut rows = weights.chunks_exact(4 * d_in * $rows);
                let mut outs = out.chunks_exact_mut($rows);
                for (w, y) in (&mut rows).zip(&mut outs) {
                    let lanes = $lanes::<$rows>(w, x, &prepared);
                    for (r, (y, (low, high))) in y.iter_mut().zip(lanes).enumerate() {
                        *y = finish(low, high, &w[4 * r * d_in..4 * (r + 1) * d_in], x);
                    }
                }
                for (w, y) in rows.remainder().chunks_exact(4 * d_in).zip(outs.into_remainder()) {
                    let [(low, high)] = $lanes::<1>(w, x, &prepared);
                    *y = finish(low, high, w, x);
                }
            }
        };
    }

    layer_kernel!(
        /// AVX2 (x86-64-v3).
        pub matvec_avx2,
        "avx2",
        3,
        lanes_avx2,
        nothing
    );
    /// AVX-512 F: call only where `has_avx512()`. Rows that start on 4-byte boundaries and span
    /// whole 64-byte lines' worth of inputs are read in aligned lines.
    ///
    /// # Safety
    /// Only on a CPU with avx512f.
    #[target_feature(enable = "avx512f")]
    pub fn matvec_avx512(weights: &[u8], x: &[f32], out: &mut [f32]) {
        if x.len().is_multiple_of(LANES) && x.len() <= MAX_WIDTH && (weights.as_ptr() as usize).is_multiple_of(4) {
            matvec_avx512_lines(weights, x, out)
        } else {
            matvec_avx512_unaligned(weights, x, out)
        }
    }

    layer_kernel!(
        /// Any row start and width.
        matvec_avx512_unaligned,
        "avx512f",
        4,
        lanes_avx512,
        nothing
    );
    layer_kernel!(
        /// Only for rows whose starts are 4-byte aligned, with a multiple of `LANES` inputs (up to
        /// `MAX_WIDTH`): the aligned loads fault on any other.
        matvec_avx512_lines,
        "avx512f",
        4,
        lanes_avx512_lines,
        ShiftedInput::new
    );

    /// The kernels that read rows and `x` as they are need nothing else.
    #[inline]
    fn nothing(_weights: &[u8], _x: &[f32]) {}

    /// `x` placed at the offset `shift` (in f32) at which the layer's rows start within their
    /// 64-byte lines (every row has the same one: a row is a whole number of lines), zeros
    /// around it: line `m` of a row times line `m` of `values` multiplies each weight with its
    /// own input.
    #[repr(C, align(64))]
    struct ShiftedInput {
        values: [f32; MAX_WIDTH + LANES],
        shift: usize,
    }

    impl ShiftedInput {
        #[inline]
        fn new(weights: &[u8], x: &[f32]) -> Self {
            let shift = (weights.as_ptr() as usize / 4) % LANES;
            let mut values = [0.0; MAX_WIDTH + LANES];
            values[shift..shift + x.len()].copy_from_slice(x);
            Self { values, shift }
        }
    }

    /// As `lanes_avx512`, reading each row in aligned 64-byte lines: a row starting `shift`
    /// floats into its first line holds input `i` in lane `(i + shift) % 16` of line
    /// `(i + shift) / 16`, so every lane still adds its own inputs in order (only the lane
    /// differs), masks skip the lanes before the row and after it, and one permutation puts the
    /// partial sums back in place.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn lanes_avx512_lines<const R: usize>(w: &[u8], x: &[f32], input: &ShiftedInput) -> [(__m256, __m256); R] {
        let (d_in, shift) = (x.len(), input.shift);
        let lines = d_in / LANES;
        let (first, last) = ((0xFFFF_u32 << shift) as u16, ((1_u32 << shift) - 1) as u16);
        // The line holding each row's first weight (64-byte aligned; maybe before `w`).
        let line0 = w.as_ptr().wrapping_sub(4 * shift).cast::<f32>();
        let mut lanes = [_mm512_setzero_ps(); R];
        // SAFETY: `values` holds lines 0..=lines (d_in + LANES values, 64-byte aligned); line
        // m of every row is 64-byte aligned, and the masks select exactly the lanes of weights
        // 0..d_in (masked-off lanes are not read): line 0 from `shift` on, line `lines` below
        // it, the lines between whole.
        unsafe {
            let line = |m: usize| (line0.wrapping_add(m * LANES), _mm512_load_ps(input.values.as_ptr().add(m * LANES)));
            let (w0, x0) = line(0);
            add_line(&mut lanes, w0, d_in, x0, first);
            for m in 1..lines {
                let (wm, xm) = line(m);
                add_line(&mut lanes, wm, d_in, xm, u16::MAX);
            }
            if shift > 0 {
                let (wl, xl) = line(lines);
                add_line(&mut lanes, wl, d_in, xl, last);
            }
        }
        // Partial sum k is in lane (k + shift) % 16.
        let index = _mm512_and_si512(_mm512_add_epi32(_mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15), _mm512_set1_epi32(shift as i32)), _mm512_set1_epi32(15));
        lanes.map(|v| split(_mm512_permutexvar_ps(index, v)))
    }

    /// Line `weights` of each of `R` rows (`stride` floats apart) times `xs`, in the `mask` lanes.
    ///
    /// # Safety
    /// The masked lanes of every row's line must be readable; the line 64-byte aligned.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn add_line<const R: usize>(lanes: &mut [__m512; R], weights: *const f32, stride: usize, xs: __m512, mask: u16) {
        for (r, lanes) in lanes.iter_mut().enumerate() {
            // SAFETY: the caller's.
            let ws = unsafe { _mm512_maskz_load_ps(mask, weights.wrapping_add(r * stride)) };
            *lanes = _mm512_mask_add_ps(*lanes, mask, *lanes, _mm512_mul_ps(ws, xs));
        }
    }

    /// Partial sums 0-7 and 8-15.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn split(v: __m512) -> (__m256, __m256) {
        (_mm512_castps512_ps256(v), _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v))))
    }

    /// The `R` rows in `w` times `x` over the whole chunks: per row, partial sums 0-7 and 8-15.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn lanes_avx2<const R: usize>(w: &[u8], x: &[f32], _: &()) -> [(__m256, __m256); R] {
        let d_in = x.len();
        let (wp, xp) = (w.as_ptr().cast::<f32>(), x.as_ptr());
        let mut lanes = [(_mm256_setzero_ps(), _mm256_setzero_ps()); R];
        for c in (0..d_in / LANES * LANES).step_by(LANES) {
            // SAFETY: inputs c..c + LANES of x and of each of the R rows of w are in bounds (w is
            // R rows of d_in f32); unaligned loads.
            unsafe {
                let (x_low, x_high) = (_mm256_loadu_ps(xp.add(c)), _mm256_loadu_ps(xp.add(c + 8)));
                for (r, (low, high)) in lanes.iter_mut().enumerate() {
                    let row = wp.add(r * d_in + c);
                    *low = _mm256_add_ps(*low, _mm256_mul_ps(_mm256_loadu_ps(row), x_low));
                    *high = _mm256_add_ps(*high, _mm256_mul_ps(_mm256_loadu_ps(row.add(8)), x_high));
                }
            }
        }
        lanes
    }

    /// As `lanes_avx2`, with the 16 partial sums in one register.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn lanes_avx512<const R: usize>(w: &[u8], x: &[f32], _: &()) -> [(__m256, __m256); R] {
        let d_in = x.len();
        let (wp, xp) = (w.as_ptr().cast::<f32>(), x.as_ptr());
        let mut lanes = [_mm512_setzero_ps(); R];
        for c in (0..d_in / LANES * LANES).step_by(LANES) {
            // SAFETY: as in `lanes_avx2`.
            unsafe {
                let xs = _mm512_loadu_ps(xp.add(c));
                for (r, lanes) in lanes.iter_mut().enumerate() {
                    *lanes = _mm512_add_ps(*lanes, _mm512_mul_ps(_mm512_loadu_ps(wp.add(r * d_in + c)), xs));
                }
            }
        }
        lanes.map(|v| split(v))
    }

    /// `dot_portable`'s pairwise tree over partial sums 0-7 (`low`) and 8-15 (`high`), plus the
    /// inputs after the last whole chunk added in order.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn finish(low: __m256, high: __m256, row: &[u8], x: &[f32]) -> f32 {
        let s8 = _mm256_add_ps(low, high);
        let s4 = _mm_add_ps(_mm256_castps256_ps128(s8), _mm256_extractf128_ps::<1>(s8));
        let s2 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
        let lanes = _mm_cvtss_f32(_mm_add_ss(s2, _mm_movehdup_ps(s2)));
        let mut tail = 0.0;
        for (i, x) in x.iter().enumerate().skip(x.len() / LANES * LANES) {
            tail += f32_at(row, i) * x;
        }
        lanes + tail
    }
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

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;
    use std::vec::Vec;

    type Kernel = fn(&[u8], &[f32], &mut [f32]);

    /// Every layer kernel this machine runs.
    fn kernels() -> Vec<(&'static str, Kernel)> {
        #[allow(unused_mut)]
        let mut kernels: Vec<(&'static str, Kernel)> = std::vec![("matvec", matvec), ("rows", matvec_rows)];
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each kernel only where its instructions were detected.
            if x86::has_avx2() {
                kernels.push(("avx2", |w, x, out| unsafe { x86::matvec_avx2(w, x, out) }));
            }
            if x86::has_avx512() {
                kernels.push(("avx512", |w, x, out| unsafe { x86::matvec_avx512(w, x, out) }));
            }
        }
        kernels
    }

    /// Values spread over many binades (so the summation order shows in the bits), with some
    /// zeros of both signs.
    fn values(seed: u64, n: usize) -> Vec<f32> {
        let mut rng = crate::stand_in::Rng::new(seed);
        (0..n)
            .map(|_| {
                let s = rng.next_u64();
                match s % 16 {
                    0 => 0.0,
                    1 => -0.0,
                    _ => ((s >> 40) as f32 / (1u64 << 23) as f32 - 1.0) * libm::exp2f(((s >> 8) % 24) as f32 - 12.0),
                }
            })
            .collect()
    }

    #[test]
    fn every_kernel_equals_dot_portable_bit_for_bit() {
        let mut order_mattered = 0;
        for d_in in [0, 1, 2, 7, 15, 16, 17, 31, 32, 33, 47, 64, 100, 127, 128, 129, 130, 255, 256] {
            for d_out in [1, 3, 4, 5, 9] {
                let seed = (d_in * 16 + d_out) as u64;
                let x = values(seed, d_in);
                let bytes: Vec<u8> = values(seed + 1, d_in * d_out).iter().flat_map(|w| w.to_le_bytes()).collect();
                // Rows starting at every byte offset within a 64-byte line: the kernels must not
                // assume any alignment.
                let mut buffer = std::vec![0u8; bytes.len() + 128];
                let line_start = buffer.as_ptr().align_offset(64);
                for offset in line_start..line_start + 64 {
                    buffer[offset..offset + bytes.len()].copy_from_slice(&bytes);
                    let weights = &buffer[offset..offset + bytes.len()];
                    for (name, kernel) in kernels() {
                        let mut out = std::vec![f32::NAN; d_out];
                        kernel(weights, &x, &mut out);
                        for (j, y) in out.iter().enumerate() {
                            let row = &weights[4 * j * d_in..4 * (j + 1) * d_in];
                            let expected = dot_portable(row, &x);
                            assert_eq!(y.to_bits(), expected.to_bits(), "{name}: {d_in} x {d_out}, row {j}, offset {offset}: {y} vs {expected}");
                            let in_order = (0..d_in).fold(0.0f32, |sum, i| sum + crate::weights::f32_at(row, i) * x[i]);
                            order_mattered += (in_order.to_bits() != expected.to_bits()) as usize;
                        }
                    }
                }
            }
        }
        // The data is such that a different summation order would have been caught.
        assert!(order_mattered > 100, "only {order_mattered} rows depend on the summation order");
    }
}
