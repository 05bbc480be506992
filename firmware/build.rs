//! Chooses the board's memory map, the weights file and the golden file, and embeds them.
//! Which weights and golden file were used is printed as a cargo warning so every build says.

use std::path::{Path, PathBuf};

use firmware_host::fixtures::{self, GOLDEN_ENV, WEIGHTS_ENV};
use firmware_host::board::Board;
use policy_core::{Network, Precision};

fn fail(message: impl std::fmt::Display) -> ! {
    eprintln!("error: {message}");
    std::process::exit(1);
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|e| fail(e)));
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_else(|e| fail(e)));
    let repo_root = manifest.join("..");
    let target = std::env::var("TARGET").unwrap_or_default();

    // The board is a cargo feature named as its row of the board table (firmware/boards.toml).
    let feature = |name: &str| std::env::var_os(format!("CARGO_FEATURE_{}", name.to_uppercase())).is_some();
    println!("cargo:rerun-if-changed={}", manifest.join("boards.toml").display());
    let enabled: Vec<Board> = Board::ALL.into_iter().filter(|b| feature(b.name())).collect();
    let names: Vec<&str> = Board::ALL.iter().map(|b| b.name()).collect();
    let [board_row] = enabled.as_slice() else { fail(format!("enable exactly one board feature: one of {}", names.join(", "))) };
    let (board, spec) = (board_row.name(), board_row.spec());
    if target != spec.target {
        fail(format!("board {board} is built for {}, not {target}", spec.target));
    }
    let precision = match (feature("int8"), feature("f32")) {
        (true, false) => Precision::Int8,
        (false, true) => Precision::F32,
        _ => fail("enable exactly one precision feature: --features int8 or --features f32"),
    };
    if !spec.precisions.contains(&precision) {
        fail(format!(
            "{board} ({}) is not built in {}: the board table (firmware/boards.toml) lists {:?}; the f32 network's \
             66,944 weights are 267,776 bytes",
            spec.summary,
            precision.name(),
            spec.precisions.iter().map(|p| p.name()).collect::<Vec<_>>()
        ));
    }
    let has_smlad = spec.smlad;

    let memory = manifest.join("boards").join(board).join("memory.x");
    copy(&memory, &out.join("memory.x"));
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={}", memory.display());

    println!("cargo:rerun-if-env-changed={WEIGHTS_ENV}");
    println!("cargo:rerun-if-env-changed={GOLDEN_ENV}");
    for p in [Precision::F32, Precision::Int8] {
        // Watching a missing file reruns this script on every build: watch the nearest folder
        // that exists, so the shipped policy is still noticed when it appears.
        let shipped = repo_root.join(p.shipped_policy_path());
        let watched = shipped.ancestors().find(|a| a.exists()).unwrap_or(&repo_root);
        println!("cargo:rerun-if-changed={}", watched.display());
    }
    for var in [WEIGHTS_ENV, GOLDEN_ENV] {
        if let Some(path) = std::env::var_os(var).filter(|p| !p.is_empty()) {
            println!("cargo:rerun-if-changed={}", Path::new(&path).display());
        }
    }
    let weights = fixtures::select_weights(&repo_root, precision).unwrap_or_else(|e| fail(e));
    let (golden, golden_origin) = fixtures::select_golden(&weights).unwrap_or_else(|e| fail(e));
    write(&out.join("weights.postcard"), &weights.bytes);
    write(&out.join("golden.postcard"), &golden);
    let widened = match precision {
        Precision::Int8 if has_smlad => {
            let network = Network::from_bytes(&weights.bytes).unwrap_or_else(|e| fail(format!("weights {}: {e}", weights.origin)));
            network.widened_weights().unwrap_or_else(|e| fail(format!("weights {}: {e}", weights.origin)))
        }
        _ => Vec::new(),
    };
    write(&out.join("widened.bin"), &widened);
    let precision_name = precision.name();
    println!("cargo:warning={board} {precision_name}: weights {} ({} bytes)", weights.origin, weights.bytes.len());
    if !widened.is_empty() {
        println!("cargo:warning={board} {precision_name}: hidden-layer weights widened to i16 for SMLAD ({} bytes)", widened.len());
    }
    println!("cargo:warning={board} {precision_name}: golden {} ({} bytes)", golden_origin, golden.len());
    println!("cargo:rustc-env=CRAWLER_WEIGHTS_ORIGIN={}", weights.origin);
    println!("cargo:rustc-env=CRAWLER_GOLDEN_ORIGIN={golden_origin}");
    println!("cargo:rustc-env=CRAWLER_PRECISION={precision_name}");
    println!("cargo:rustc-env=CRAWLER_TARGET={target}");
}

fn copy(from: &Path, to: &Path) {
    std::fs::copy(from, to).unwrap_or_else(|e| fail(format!("copying {} to {}: {e}", from.display(), to.display())));
}

fn write(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap_or_else(|e| fail(format!("writing {}: {e}", path.display())));
}
