#!/usr/bin/env bash
# The Python package: the wheel built from python/ with maturin, installed, then
# pytest (Gymnasium's env checker, determinism, equality with `host-trainer replay`, the vector
# env against single envs, weights round trips through the Rust CLI from numpy and PyTorch, bad
# input, a tiny Ray sweep, the SB3 example on a tiny budget) and the steps per second of the
# vector env against `host-trainer eval`: target/reports/python.json.
set -euo pipefail
cd "$(dirname "$0")/../.."
# stable-baselines3 brings PyTorch (about 3 GB with its CUDA libraries): the export from torch
# and the SB3 example are tested with the real thing.
scripts/need pip maturin gymnasium numpy pytest ray stable-baselines3
cargo build --release -p host-trainer
rm -rf target/wheels
python3 -m pip wheel --no-deps -q -w target/wheels ./python
python3 -m pip install -q --root-user-action=ignore --force-reinstall --no-deps target/wheels/crawler_gym-*.whl
python3 -m pytest -q -p no:cacheprovider python/tests
python3 python/bench/steps_per_s.py --episodes-per-segment 12 --json target/reports/python.json
