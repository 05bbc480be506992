//! One decision on the host: push an observation, forward pass, argmax. f32 with the dense row
//! kernels and with the transposed weights attached (zero ReLU outputs' weights skipped), and
//! int8; on a stand-in network with random observations (about half the hidden inputs are zero)
//! and on the shipped policy with its golden file's simulated observations (about 90% zero).
//! Then the layer kernels alone, each instruction set this machine runs (the AVX-512 kernels are
//! picked at run time, so the decisions above use them where the CPU has them), on a layer of 128
//! inputs and 512 outputs: hidden-layer rows, and in f32 256 KB of weights streaming from L2 as a
//! whole dense decision's 268 KB do.

#[path = "../tests/common/mod.rs"]
mod common;

use common::{Rng, paper_network, random_input};
use criterion::{Criterion, black_box, criterion_group, criterion_main};
use policy_core::golden::Golden;
use policy_core::{Network, OBS_LEN, Observation, Policy, Precision};

/// A policy over `bytes`, with `transposed` attached if given.
fn policy<'a>(bytes: &'a [u8], transposed: Option<&'a [u8]>) -> Policy<'a> {
    let mut network = Network::from_bytes(bytes).unwrap();
    if let Some(blob) = transposed {
        network.attach_transposed(blob).unwrap();
    }
    Policy::new(network).unwrap()
}

/// f32 dense, f32 sparse and int8 decisions over `observations`, in one group.
fn decisions(c: &mut Criterion, group: &str, f32_file: &[u8], int8_file: &[u8], observations: &[Observation]) {
    let transposed = Network::from_bytes(f32_file).unwrap().transposed_weights().unwrap();
    let mut group = c.benchmark_group(group);
    for (name, mut policy) in [("f32_dense", policy(f32_file, None)), ("f32_sparse", policy(f32_file, Some(&transposed))), ("int8", policy(int8_file, None))] {
        let mut k = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % observations.len();
                black_box(policy.act(black_box(&observations[k])))
            })
        });
    }
    group.finish();
}

fn decision(c: &mut Criterion) {
    let net = paper_network(1);
    let mut rng = Rng::new(2);
    let calibration: Vec<Vec<f32>> = (0..256).map(|_| random_input(&mut rng, &net)).collect();
    let observations: Vec<Observation> =
        (0..64).map(|_| Observation::from_array(core::array::from_fn::<f32, OBS_LEN, _>(|_| rng.normal()))).collect();
    decisions(c, "decision_stand_in", &net.encode().unwrap(), &net.quantise(&calibration).unwrap(), &observations);

    // The episodes run on as one: two episode starts in 202 steps barely change what the stack holds.
    let shipped = |precision: Precision| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(precision.shipped_policy_path());
    let read = |path: std::path::PathBuf| std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let golden = read(shipped(Precision::F32).with_extension("golden"));
    let observations: Vec<Observation> = Golden::from_bytes(&golden).unwrap().steps().map(|step| step.observation).collect();
    decisions(c, "decision_shipped", &read(shipped(Precision::F32)), &read(shipped(Precision::Int8)), &observations);
}

#[cfg(target_arch = "x86_64")]
fn layer_kernels(c: &mut Criterion) {
    use policy_core::f32_kernel::{self, x86 as f32_x86};
    use policy_core::int8_kernel::{self, x86 as int8_x86};
    const D_IN: usize = 128;
    const D_OUT: usize = 512;
    let mut rng = Rng::new(3);
    let weights_f32: Vec<u8> = (0..D_IN * D_OUT).flat_map(|_| rng.uniform().to_le_bytes()).collect();
    let x_f32: Vec<f32> = (0..D_IN).map(|_| rng.uniform()).collect();
    let weights_int8: Vec<u8> = (0..D_IN * D_OUT).map(|_| rng.next_u64() as u8).collect();
    let x_int8: Vec<i16> = (0..D_IN).map(|_| (rng.next_u64() % 32768) as i16).collect();
    let (mut out_f32, mut out_int8) = (vec![0.0f32; D_OUT], vec![0i32; D_OUT]);
    let (avx2, avx512) = (f32_x86::has_avx2(), f32_x86::has_avx512());
    let mut group = c.benchmark_group("layer_128_to_512");
    group.bench_function("f32_portable", |b| {
        b.iter(|| {
            for (j, y) in out_f32.iter_mut().enumerate() {
                *y = f32_kernel::dot_portable(black_box(&weights_f32[4 * j * D_IN..4 * (j + 1) * D_IN]), &x_f32);
            }
        })
    });
    // SAFETY: each kernel only where its instructions were detected.
    if avx2 {
        group.bench_function("f32_avx2", |b| b.iter(|| unsafe { f32_x86::matvec_avx2(black_box(&weights_f32), &x_f32, &mut out_f32) }));
    }
    if avx512 {
        group.bench_function("f32_avx512", |b| b.iter(|| unsafe { f32_x86::matvec_avx512(black_box(&weights_f32), &x_f32, &mut out_f32) }));
    }
    // D_OUT is whole tiles: no padding.
    let columns_f32: Vec<u8> = (0..f32_kernel::columns_len(D_IN, D_OUT))
        .flat_map(|v| {
            let (output, input) = f32_kernel::column_value(D_IN, v);
            weights_f32[4 * (output * D_IN + input)..][..4].to_vec()
        })
        .collect();
    // The columns on dense inputs and on inputs 5/8 zero (`columns_pay_off`'s switch without AVX-512).
    let x_sparse: Vec<f32> = x_f32.iter().enumerate().map(|(i, &x)| if i % 8 < 5 { 0.0 } else { x }).collect();
    for (name, x) in [("dense", &x_f32), ("5/8_zero", &x_sparse)] {
        group.bench_function(format!("f32_columns_{name}"), |b| b.iter(|| f32_kernel::matvec_columns(black_box(&columns_f32), x, &mut out_f32)));
        if avx2 {
            group.bench_function(format!("f32_columns_avx2_{name}"), |b| b.iter(|| unsafe { f32_x86::matvec_columns_avx2(black_box(&columns_f32), x, &mut out_f32) }));
        }
    }
    if avx2 {
        group.bench_function("f32_avx2_5/8_zero", |b| b.iter(|| unsafe { f32_x86::matvec_avx2(black_box(&weights_f32), &x_sparse, &mut out_f32) }));
    }
    group.bench_function("int8_portable", |b| b.iter(|| int8_kernel::matvec_portable(black_box(&weights_int8), &x_int8, &mut out_int8)));
    if avx2 {
        group.bench_function("int8_avx2", |b| b.iter(|| unsafe { int8_x86::matvec_avx2(black_box(&weights_int8), &x_int8, &mut out_int8) }));
    }
    if avx512 {
        group.bench_function("int8_avx512", |b| b.iter(|| unsafe { int8_x86::matvec_avx512(black_box(&weights_int8), &x_int8, &mut out_int8) }));
    }
    group.finish();
}

#[cfg(not(target_arch = "x86_64"))]
fn layer_kernels(_: &mut Criterion) {}

criterion_group!(benches, decision, layer_kernels);
criterion_main!(benches);
