"""The Python package against the Rust library: time and peak memory of one
reconstruction (auto motion + blue by default) of the same stack.

    python bench/python_overhead.py [--size 1024] [--captures 16] [--reps 3]

Simulates a SIZExSIZExN stack (once, into target/bench-python/), then, in
fresh processes, alternately: the library through
`cargo run --release --example time_reconstruct` and the package through
`mc.load` + `mc.reconstruct`, REPS timed calls each. Reports the median time of each and their ratio, and
the peak resident memory above what the loaded stack holds, for the library,
for the package given the loaded float32 array (no copy), and for the package
given a float64 copy of it (a control: the float32 copy it makes shows up as
4 bytes a sample), and what `mc.Stack(array, meta)` itself adds to the resident
memory in both cases.
Run on a quiet machine: the ratio is what counts (both run in one go).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))

PY_RUN = r"""
import json, resource, sys, time
import numpy as np
import multicapture as mc
path, reps, variant, estimator, motion = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
def rss_kib():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
loaded = mc.load(path)
data = loaded.data
if variant == "float64":
    data = data.astype(np.float64)
loaded_kib = rss_kib()
stack = mc.Stack(data, loaded.meta)
stack_kib = rss_kib()
times = []
for _ in range(reps):
    t = time.perf_counter()
    r = mc.reconstruct(stack, motion=motion, estimator=estimator)
    times.append(time.perf_counter() - t)
    del r
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"times": times, "loaded_kib": loaded_kib, "peak_kib": peak, "stack_kib": stack_kib,
                  "shares_memory": bool(np.shares_memory(stack.data, loaded.data))}))
"""


def rust_run(stack: Path, reps: int, estimator: str, motion: str) -> dict:
    out = subprocess.run(
        ["cargo", "run", "--release", "-q", "-p", "multicapture", "--example", "time_reconstruct", "--",
         str(stack), str(reps), estimator, motion],
        cwd=ROOT, check=True, capture_output=True, text=True).stdout
    times = [float(l.split()[1]) for l in out.splitlines() if l.startswith("seconds")]
    kv = dict(l.split() for l in out.splitlines() if l.endswith(tuple("0123456789")) and "_kib" in l)
    return {"times": times, "loaded_kib": int(kv["rss_loaded_kib"]), "peak_kib": int(kv["peak_rss_kib"])}


def py_run(stack: Path, reps: int, variant: str, estimator: str, motion: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PY_RUN, str(stack), str(reps), variant, estimator, motion],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--captures", type=int, default=16)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2, help="alternations of library and package runs")
    ap.add_argument("--estimator", default="blue")
    ap.add_argument("--motion", default="auto")
    a = ap.parse_args()
    import multicapture as mc

    d = TARGET / "bench-python"
    d.mkdir(parents=True, exist_ok=True)
    stack = d / f"stack{a.size}x{a.captures}.npy"
    if not stack.exists():
        # a textured scene larger than the sensor (the charts are 256-512 px):
        # smoothed noise as a 16-bit PNG, which the simulator scales to 0..255
        import numpy as np
        rng = np.random.default_rng(1)
        n = a.size + 16
        f = np.fft.rfft2(rng.standard_normal((n, n)))
        ky, kx = np.meshgrid(np.fft.fftfreq(n), np.fft.rfftfreq(n), indexing="ij")
        img = np.fft.irfft2(f / (1 + (np.hypot(ky, kx) * 40) ** 2), s=(n, n))
        img = (img - img.min()) / (img.max() - img.min()) * 65535
        mc.write_image(d / "scene.png", img.astype(np.float32))
        s = mc.simulate(str(d / "scene.png"), window=f"1,1,{a.size},{a.size}", motion="linear:4,4",
                        captures=a.captures, seed=1)
        s.save(stack)
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "multicapture", "--example", "time_reconstruct"],
                   cwd=ROOT, check=True)
    rust, py, py64 = [], [], []
    for _ in range(a.rounds):
        rust.append(rust_run(stack, a.reps, a.estimator, a.motion))
        py.append(py_run(stack, a.reps, "float32", a.estimator, a.motion))
    py64.append(py_run(stack, a.reps, "float64", a.estimator, a.motion))
    t_rust = statistics.median(t for r in rust for t in r["times"])
    t_py = statistics.median(t for r in py for t in r["times"])
    mib = lambda kib: kib / 1024
    extra = lambda runs: max(mib(r["peak_kib"] - r["loaded_kib"]) for r in runs)
    samples = (a.captures + 1) * a.size * a.size
    print(f"stack {a.size}x{a.size}x{a.captures} ({samples * 4 / 2**20:.0f} MiB float32), {a.estimator} + {a.motion}, "
          f"{a.rounds}x{a.reps} timed calls each")
    print(f"time, median:   library {t_rust:.3f} s   package {t_py:.3f} s   ratio {t_py / t_rust:.4f} "
          f"({(t_py / t_rust - 1) * 100:+.2f}%)")
    print(f"peak RSS above the loaded stack: library {extra(rust):.0f} MiB, package (float32, no copy) "
          f"{extra(py):.0f} MiB, package (float64 input, converted) {extra(py64):.0f} MiB")
    grow = lambda runs: max(mib(r["stack_kib"] - r["loaded_kib"]) for r in runs)
    print(f"RSS added by mc.Stack(array, meta): float32 {grow(py):.1f} MiB, float64 (converted) {grow(py64):.1f} MiB")
    print(f"package's stack shares the loaded array's memory: {all(r['shares_memory'] for r in py)}")


if __name__ == "__main__":
    main()
