#!/usr/bin/env bash
# Pages: the replay, eval and training pages host-trainer writes, loaded from disk in
# headless Chromium (Debian's) by Playwright: play, scrub, the robot drawn where the trajectory
# says, replay links, no console errors. Screenshots: target/reports/page-*.png.
set -euo pipefail
cd "$(dirname "$0")/../.."
scripts/need apt chromium fonts-dejavu-core
(cd tests/browser && npm ci --no-audit --no-fund --loglevel=error)

out=target/reports/pages
rm -rf "$out"
mkdir -p "$out"
run() { cargo run --release -q -p host-trainer -- "$@"; }
run replay --segment D1,D3 --seed 1 --out "$out/replay" --html "$out/replay.html"
run eval --episodes-per-segment 10 --seed 1 --json "$out/eval.json" --html "$out/eval.html"
# A short run with two greedy selections, so the page has a success curve to draw.
printf 'episodes = 40\nwarmup_steps = 500\nselect_every_episodes = 20\nselect_starts_per_segment = 2\nepsilon_decay_episodes = 20\nrandomize_ramp_episodes = 20\n' >"$out/tiny.toml"
run train --config "$out/tiny.toml" --out "$out/train" --html --quiet
[ "$(wc -l <"$out/train/metrics.csv")" = 41 ] || { echo "70-pages: metrics.csv does not hold 40 episodes" >&2; exit 1; }
(cd tests/browser && PAGES_DIR="$PWD/../../$out" SHOTS_DIR="$PWD/../../target/reports" npm test --silent)
