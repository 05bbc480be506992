"""Paths the tests share: the repository, the shipped policies and the `host-trainer` binary
(built by scripts/ci/65-python.sh; a missing binary fails the tests that compare with it)."""
import csv
import os
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SHIPPED_F32 = REPO / "host-trainer/policies/default.postcard"
SHIPPED_INT8 = REPO / "host-trainer/policies/default-int8.postcard"
RANDOMIZED_TOML = REPO / "host-trainer/scenarios/randomized.toml"


@pytest.fixture(scope="session")
def host_trainer():
    binary = pathlib.Path(os.environ.get("CRAWLER_HOST_TRAINER", REPO / "target/release/host-trainer"))
    assert binary.is_file(), f"{binary} is missing: cargo build --release -p host-trainer (or set CRAWLER_HOST_TRAINER)"
    return binary


def replay(host_trainer, out_dir, *args):
    """`host-trainer replay ... --out out_dir`, and its trajectory.csv rows."""
    subprocess.run([str(host_trainer), "replay", *args, "--out", str(out_dir)], check=True, capture_output=True, text=True)
    with open(out_dir / "trajectory.csv") as f:
        return list(csv.DictReader(f))
