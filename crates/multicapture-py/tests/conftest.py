"""Shared fixtures: the `multicapture` CLI binary (built once, release) and
small simulated stacks written by it."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def cli() -> Path:
    """The CLI from this checkout: $MULTICAPTURE_CLI, else target/release/multicapture
    (built here with cargo when absent)."""
    env = os.environ.get("MULTICAPTURE_CLI")
    if env:
        return Path(env)
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "multicapture-cli"], cwd=ROOT, check=True
    )
    return target / "release" / "multicapture"


def run_cli(cli: Path, *args, check=True) -> subprocess.CompletedProcess:
    """Runs the CLI; with check, fails the test on a non-zero exit."""
    p = subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"multicapture {' '.join(map(str, args))} failed: {p.stderr}")
    return p


def cli_error(cli: Path, *args) -> str:
    """The CLI's one-line error for a failing command, without `error: `."""
    p = run_cli(cli, *args, check=False)
    assert p.returncode != 0, f"expected a failure: {args}"
    line = p.stderr.strip().splitlines()[-1]
    assert line.startswith("error: "), p.stderr
    return line[len("error: "):]


SIM = ["--scene", "chart:dead-leaves", "--window", "60,60,48,40", "--border", "6",
       "--motion", "linear:3,2", "--seed", "7", "--quiet"]


@pytest.fixture(scope="session")
def sim_stack(cli, tmp_path_factory) -> Path:
    """A 48x40x16 stack simulated by the CLI (global motion, with truth)."""
    d = tmp_path_factory.mktemp("sim")
    run_cli(cli, "simulate", *SIM, "--out", d / "stack.npy")
    return d / "stack.npy"
