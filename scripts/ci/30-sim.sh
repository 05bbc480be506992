#!/usr/bin/env bash
# host-trainer simulation: unit tests, the fidelity suite (figures written to
# target/reports/sim.json), and smoke runs of eval, replay and bench (with the MuJoCo speed peer
# beside rapier). Release builds: the physics is about 30x slower in debug. The DQN tests
# run in 35-dqn.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."
# replay's picture labels use DejaVu Sans.
scripts/need apt fonts-dejavu-core
# bench --peer mujoco: host-trainer/peers/mujoco_peer.py.
scripts/need pip numpy mujoco

cargo test --release -p host-trainer --lib -- --skip dqn::
cargo test --release -p host-trainer --test sim_fidelity -- --test-threads 2
cargo test --release -p host-trainer --test bench_peer
cargo test --release -p host-trainer --test estimation

out=target/reports/sim-smoke
mkdir -p "$out"
run() { cargo run --release -q -p host-trainer -- "$@"; }
run eval --baseline forward --episodes-per-segment 4 --seed 1 --json "$out/eval-forward.json"
python3 - "$out/eval-forward.json" <<'PY'
import json, sys
doc = json.load(open(sys.argv[1]))
segments = [s["segment"] for s in doc["segments"]]
assert segments == ["D1", "D2", "D3", "D4", "D5"], segments
for s in doc["segments"]:
    assert set(s) == {"segment", "episodes", "reached", "went_over", "median_steps_reached", "mean_return"}, s
    assert s["episodes"] == 4 and 0 <= s["went_over"] <= s["episodes"] and 0 <= s["reached"] <= s["episodes"], s
assert len(doc["episodes"]) == 20 and all(e["draw"] is None for e in doc["episodes"]), "nominal episodes draw nothing"
PY
# Randomised worlds: every episode's drawn values are in the report and in replay's draw.json;
# a bad range is refused with its key named.
run eval --baseline forward --scenario host-trainer/scenarios/randomized.toml --episodes-per-segment 2 --seed 1 --json "$out/eval-randomized.json"
run replay --baseline forward --scenario host-trainer/scenarios/randomized.toml --segment D3 --seed 1 --out "$out/replay-randomized"
python3 - "$out/eval-randomized.json" "$out/replay-randomized/draw.json" <<'PY'
import json, sys
episodes = json.load(open(sys.argv[1]))["episodes"]
assert len(episodes) == 10, len(episodes)
for e in episodes:
    assert "sphere.radius_m" in e["draw"]["values"] and 0.030 <= e["draw"]["values"]["sphere.radius_m"] <= 0.040, e
assert "robot.com_x_m" in json.load(open(sys.argv[2]))["values"]
PY
printf '[randomize.sphere]\nradius_m = [0.04, 0.03]\n' > "$out/bad-range.toml"
if run eval --scenario "$out/bad-range.toml" --episodes-per-segment 1 2> "$out/bad-range.err"; then
    echo "a range with min > max was accepted" >&2; exit 1
fi
grep -q "randomize.sphere.radius_m: min 0.04 > max 0.03" "$out/bad-range.err"
run replay --baseline forward --segment D3 --seed 1 --out "$out/replay-forward"
# The climb is the shipped policy's (closed loop): whether an open-loop script gets over depends on
# the last bit of the physics (0x20,5x8,7x10,0x162 did on the x86-64-v3 build, not on baseline).
run replay --segment D3 --seed 1 --out "$out/replay-climb"
for f in trajectory.csv top_view.png side_view.png actions.png; do
    test -s "$out/replay-forward/$f" && test -s "$out/replay-climb/$f"
done
grep -q ',true$' "$out/replay-climb/trajectory.csv" || { echo "30-sim: the climb replay never went over" >&2; exit 1; }
# A bad scenario must be refused with the key named.
printf '[sphere]\nradius_m = -1.0\n' >"$out/bad.toml"
if run eval --baseline stop --episodes-per-segment 1 --scenario "$out/bad.toml" 2>"$out/bad.err"; then
    echo "30-sim: a negative sphere radius was accepted" >&2; exit 1
fi
grep -q "sphere.radius_m" "$out/bad.err"
# feasibility's command line (its search is tested in the unit tests): a negative p, a JSON report.
run feasibility --entry-p -0.005 --rounds 2 --population 8 --json "$out/feasibility.json"
python3 - "$out/feasibility.json" <<'PY'
import json, sys
doc = json.load(open(sys.argv[1]))
assert doc["entry_p_m"] == -0.005, doc
assert len(doc["rounds"]) in (1, 2) and doc["episodes"] == 8 * len(doc["rounds"]), doc
assert doc["best_script"].count("x") == 12 and doc["found"] == (doc["best"]["went_over"] and doc["best"]["reached_goal"]), doc
PY
run bench --peer mujoco --episodes-per-segment 2 --json "$out/bench.json"
python3 - "$out/bench.json" <<'PY'
import json, math, sys
peer = json.load(open(sys.argv[1]))["peers"]["mujoco"]
for key in ["us_per_physics_step", "rapier_us_per_physics_step", "ratio_rapier_to_peer", "mean_contacts"]:
    assert math.isfinite(peer[key]) and peer[key] > 0, (key, peer)
assert peer["rounds"] == 3 and len(peer["per_round"]) == 3, peer
doc = json.load(open(sys.argv[1]))
for sim in doc["sim"]:
    assert len(sim["rounds_control_steps_per_s"]) == 3 and all(v > 0 for v in sim["rounds_control_steps_per_s"]), sim
one, two = ([s["rounds_control_steps_per_s"] for s in doc["sim"] if s["threads"] == n][0] for n in (1, 2))
assert abs(doc["sim_two_thread_speed_up"] - sorted(b / a for a, b in zip(one, two))[1]) < 1e-9, doc["sim_two_thread_speed_up"]
# The learner's phases add up to its update; each phase with matrix products has a gemm floor.
dqn = doc["dqn"]
phases, floor = dqn["update_phases_ms_batch64"], dqn["update_gemm_floor_ms_batch64"]
assert all(v > 0 for v in phases.values()) and abs(sum(phases.values()) - dqn["update_ms_batch64"]) < 1e-9, dqn
assert all(floor[p] > 0 for p in ["targets", "forward", "backward"]) and floor["inputs"] == floor["optimiser"] == 0, floor
PY
