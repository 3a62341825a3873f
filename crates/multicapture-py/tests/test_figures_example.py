"""examples/paper_figures.py runs end to end and draws its figure."""

import subprocess
import sys

import pytest

from conftest import ROOT

pytest.importorskip("matplotlib")


def test_the_notebook_example_draws_figures_6_and_7(tmp_path):
    out = tmp_path / "fig.png"
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "paper_figures.py"), "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # createPositionsLin's first move is in interval 1
    assert "Figure 6 shows interval t = 1" in p.stdout, p.stdout
    lines = {l.split(" paper_std")[0].strip(): l for l in p.stdout.splitlines() if "paper_std" in l}
    assert len(lines) == 5, p.stdout
