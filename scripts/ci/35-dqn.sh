#!/usr/bin/env bash
# DQN: training, export and resume tests, and the shipped policy's acceptance figures
# (100 unseen starts per segment, f32 and int8; written to target/reports/dqn.json).
# Release builds: training in a debug build is about 100x slower.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo test --release -p host-trainer --lib dqn::
# One test at a time: burn's seed is global to the process, so two trainers initialising
# networks concurrently interleave its draws and a resumed run no longer equals a straight one.
cargo test --release -p host-trainer --test dqn_network --test dqn_training --test dqn_shipped_policy -- --test-threads 1
