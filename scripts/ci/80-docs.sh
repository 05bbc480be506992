#!/usr/bin/env bash
# Documentation: the committed figures (README's table, docs/measurements.md) agree with
# the reports this run wrote, and every guide's commands work as written. Runs last: it reads the
# reports of every other part. Both checkers are first shown to fail on broken input.
set -euo pipefail
cd "$(dirname "$0")/../.."
scratch=target/docs-selftest
rm -rf "$scratch"
mkdir -p "$scratch"

# The figures checker: an exact figure that changed, a timing off by more than its factor and a
# figure no longer measured are stale; a timing 1.5x off is not.
python3 - <<'PY'
import importlib.machinery, importlib.util, json, copy
loader = importlib.machinery.SourceFileLoader("figures", "scripts/figures")
spec = importlib.util.spec_from_loader("figures", loader)
figures = importlib.util.module_from_spec(spec)
loader.exec_module(figures)
committed = json.load(open("docs/measurements.json"))
exact = next(i for i, r in enumerate(committed) if r["kind"] == "exact")
timing = next(i for i, r in enumerate(committed) if r["kind"] == "timing" and r["factor"] == figures.TIMING_FACTOR)
assert figures.differences(committed, committed) == []
changed = copy.deepcopy(committed); changed[exact]["value"] += " (changed)"
assert any(committed[exact]["label"] in p for p in figures.differences(committed, changed)), "a changed exact figure passed"
slow = copy.deepcopy(committed); slow[timing]["numbers"] = [n * 1.01 * figures.TIMING_FACTOR for n in slow[timing]["numbers"]]
assert figures.differences(committed, slow), "a timing beyond its factor passed"
noisy = copy.deepcopy(committed); noisy[timing]["numbers"] = [n * 1.5 for n in noisy[timing]["numbers"]]
assert figures.differences(committed, noisy) == [], "a timing 1.5x off failed"
gone = committed[1:]
assert any("no longer measured" in p for p in figures.differences(committed, gone))
print("figures checker: catches changed, missing and far-off figures")
PY
scripts/figures --check

# The guide runner: a failing command, an unknown flag and an unknown subcommand in a block
# that is not run are each reported.
cat > "$scratch/broken.md" <<'MD'
```sh
true
```
```sh robot
cargo run --release -p hil -- --no-such-flag 1
cargo run --release -p host-trainer -- no-such-subcommand
```
```sh
false
```
MD
if scripts/doc-commands "$scratch/broken.md" 2> "$scratch/broken.err"; then
    echo "80-docs: a broken guide passed" >&2; exit 1
fi
grep -q "no flag --no-such-flag" "$scratch/broken.err"
grep -q "no subcommand 'no-such-subcommand'" "$scratch/broken.err"
grep -q "a command failed" "$scratch/broken.err"

scripts/doc-commands
