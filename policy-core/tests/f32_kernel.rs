//! The column kernel (`Network::attach_transposed`) against `dot_portable`, bit for bit.

use policy_core::f32_kernel::{self, TILE, dot_portable};
use policy_core::stand_in::Rng;
use policy_core::weights::MAX_WIDTH;
use proptest::prelude::*;

type Kernel = fn(&[u8], &[f32], &mut [f32]);

/// Every build of the column kernel this machine runs.
fn kernels() -> Vec<(&'static str, Kernel)> {
    #[allow(unused_mut)]
    let mut kernels: Vec<(&'static str, Kernel)> =
        vec![("matvec_columns", f32_kernel::matvec_columns), ("portable", f32_kernel::matvec_columns_sparse::<1>), ("three tiles", f32_kernel::matvec_columns_sparse::<3>)];
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: each kernel only where its instructions were detected.
        if f32_kernel::x86::has_avx2() {
            kernels.push(("avx2", |c, x, out| unsafe { f32_kernel::x86::matvec_columns_avx2(c, x, out) }));
        }
        if f32_kernel::x86::has_avx512() {
            kernels.push(("avx512", |c, x, out| unsafe { f32_kernel::x86::matvec_columns_avx512(c, x, out) }));
        }
    }
    kernels
}

/// Values of both signs over many binades (so the summation order shows in the bits); a zero of
/// either sign with probability `zeros`.
fn values(rng: &mut Rng, n: usize, zeros: f64) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let s = rng.next_u64();
            if (s % 1024) as f64 / 1024.0 < zeros {
                if s & 1024 == 0 { 0.0 } else { -0.0 }
            } else {
                ((s >> 40) as f32 / (1u64 << 23) as f32 - 1.0) * libm::exp2f(((s >> 11) % 24) as f32 - 12.0)
            }
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Random shapes up to `MAX_WIDTH`, inputs from dense to all zeros (+0.0 and -0.0), weights
    /// with zeros of both signs, the columns at any byte offset: every output has
    /// `dot_portable`'s bits.
    #[test]
    fn column_kernels_equal_dot_portable_bit_for_bit(
        d_in in 0usize..=MAX_WIDTH,
        d_out in 1usize..=MAX_WIDTH,
        zeros in prop_oneof![Just(0.0), Just(1.0), 0.0f64..1.0],
        offset in 0usize..4,
        seed: u64,
    ) {
        let mut rng = Rng::new(seed);
        let x = values(&mut rng, d_in, zeros);
        let weights = values(&mut rng, d_in * d_out, 0.05);
        // Per tile of TILE outputs, input by input, its weights for them; zeros past d_out.
        let tiles = d_out.div_ceil(TILE);
        let columns: Vec<u8> = (0..tiles * d_in * TILE)
            .map(|w| (w / (TILE * d_in) * TILE + w % TILE, w % (TILE * d_in) / TILE))
            .flat_map(|(j, i)| if j < d_out { weights[j * d_in + i] } else { 0.0 }.to_le_bytes())
            .collect();
        prop_assert_eq!(columns.len(), 4 * f32_kernel::columns_len(d_in, d_out));
        let mut buffer = vec![0u8; columns.len() + offset];
        buffer[offset..].copy_from_slice(&columns);
        let rows: Vec<u8> = weights.iter().flat_map(|w| w.to_le_bytes()).collect();
        let expected: Vec<u32> = (0..d_out).map(|j| dot_portable(&rows[4 * j * d_in..4 * (j + 1) * d_in], &x).to_bits()).collect();
        for (name, kernel) in kernels() {
            let mut out = vec![f32::NAN; d_out];
            kernel(&buffer[offset..], &x, &mut out);
            let found: Vec<u32> = out.iter().map(|y| y.to_bits()).collect();
            prop_assert_eq!(&found, &expected, "{}: {} x {}", name, d_in, d_out);
        }
    }
}
