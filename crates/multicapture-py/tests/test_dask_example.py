"""examples/dask_batch.py on a LocalCluster of 2 workers: 20 stacks, one worker
killed in the middle, every output complete and the bytes of the CLI, no
partial file; then a resumed run against a scheduler address."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import multicapture as mc
from conftest import ROOT, run_cli

pytest.importorskip("dask.distributed")
pytest.importorskip("tqdm")

SCRIPT = ROOT / "examples" / "dask_batch.py"


@pytest.fixture(scope="module")
def stacks(tmp_path_factory) -> Path:
    """20 stacks of 128x128x16 (a few tenths of a second each), seeds 1..20."""
    d = tmp_path_factory.mktemp("stacks")
    for i in range(20):
        s = mc.simulate("chart:dead-leaves", window=f"{1 + 4 * i},1,128,128", border=4,
                        motion=f"linear:{i % 5},{3 - i % 4}", seed=i + 1)
        s.save(d / f"s{i:02d}.npy")
    return d


def outputs_complete(out: Path, n: int) -> int:
    return len(list(out.glob("*.exr")))


def test_twenty_stacks_survive_a_killed_worker(stacks, tmp_path, cli):
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, str(SCRIPT), str(stacks), str(out), "--workers", "2"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pids = None
    for line in p.stdout:
        if line.startswith("workers:"):
            pids = [int(x) for x in line.split("pids")[1].strip(" )\n").split()]
            break
    assert pids and len(pids) == 2, "the script reports its workers"
    deadline = time.time() + 240
    while outputs_complete(out, 20) < 3 and time.time() < deadline:
        time.sleep(0.05)
    done_at_kill = outputs_complete(out, 20)
    assert done_at_kill < 20, "the batch ended before the kill: stacks too small"
    os.kill(pids[0], signal.SIGKILL)
    rest, err = p.communicate(timeout=300)
    assert p.returncode == 0, err[-3000:]
    stdout = rest
    names = [f"s{i:02d}" for i in range(20)]
    for n in names:
        assert (out / f"{n}.exr").is_file() and (out / f"{n}.var.npy").is_file(), n
        assert f"{n}: " in stdout
    assert sorted(f.name for f in out.iterdir()) == sorted(
        [f"{n}.exr" for n in names] + [f"{n}.var.npy" for n in names]), "no partial or stray file"
    assert "redone after a lost worker: " in stdout, stdout
    assert "20 reconstructed" in stdout and "s per stack" in stdout
    # every output is what the CLI writes for that stack (a few checked)
    for n in ["s00", "s07", "s19"] + [l.split(": ")[1] for l in stdout.splitlines() if l.startswith("redone")]:
        run_cli(cli, "reconstruct", stacks / f"{n}.npy", "--out", tmp_path / "cli.exr",
                "--variance", tmp_path / "cli.var.npy", "--quiet")
        assert (out / f"{n}.exr").read_bytes() == (tmp_path / "cli.exr").read_bytes(), n
        assert (out / f"{n}.var.npy").read_bytes() == (tmp_path / "cli.var.npy").read_bytes(), n


def test_a_run_resumes_on_a_given_scheduler(stacks, tmp_path):
    from dask.distributed import LocalCluster

    inp = tmp_path / "in"
    inp.mkdir()
    for i in range(4):
        for suffix in [".npy", ".json", ".truth.npy"]:
            (inp / f"s{i:02d}{suffix}").write_bytes((stacks / f"s{i:02d}{suffix}").read_bytes())
    out = tmp_path / "out"
    out.mkdir()
    # s00 done before; s01 left half-way (its variance only, and a temporary)
    r = mc.reconstruct(mc.load(inp / "s00.npy"))
    r.save(out / "s00.exr", variance=out / "s00.var.npy")
    before = (out / "s00.exr").stat().st_mtime_ns
    (out / "s01.var.npy").write_bytes(b"partial")
    (out / ".s01.exr.999.0.tmp").write_bytes(b"partial")
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        p = subprocess.run([sys.executable, str(SCRIPT), str(inp), str(out), "--scheduler",
                            cluster.scheduler_address], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "4 stacks in" in p.stdout and "1 done already, 3 to do" in p.stdout, p.stdout
    assert (out / "s00.exr").stat().st_mtime_ns == before
    assert (out / "s01.var.npy").read_bytes() != b"partial"
    assert not list(out.glob(".*")), "temporaries removed"
    assert len(list(out.glob("*.exr"))) == 4
