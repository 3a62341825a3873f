"""Per-pixel blue against stcal's OLS_C ramp fitter (JWST's), same stack.

    pip install stcal numpy
    cargo build --release -p multicapture-cli
    python bench/stcal_ols.py [--size 2048] [--captures 10] [--reps 3] [--bin PATH]

Simulates one SIZE x SIZE stack of CAPTURES non-destructive reads with our
simulator (a dead-leaves chart rendered at that size, no motion, 60 e- read
noise, a 16-bit ADC at 1 e-/DN so DN are electrons), then, REPS times each,
alternately:

- ours: the whole `multicapture reconstruct --motion none --estimator blue`
  process (reading the file, estimating, writing the image), timed from
  outside, and the estimate stage alone from its `--timings`;
- stcal: `ramp_fit_data(..., "OLS_C", "optimal", "none")` on the reads
  already in memory as the float32 (nints, ngroups, rows, cols) cube it
  wants, timed in-process (no file reading: kinder to stcal), on every
  core (max_cores "all", as ours uses every core; --stcal-cores none for one).

stcal fits groups 1..N (the JWST convention: the reset read is not a
group); ours also uses the reset read. Prints the median times, the ratio
(stcal time over ours: how many times faster ours is), throughput in
Mpixel-reads/s, and each rate image's RMS error against the truth (DN/s).
Run on a quiet machine: both run in one go, so the ratio is what counts.
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DQ = {
    "GOOD": 0,
    "DO_NOT_USE": 1,
    "SATURATED": 2,
    "JUMP_DET": 4,
    "DROPOUT": 8,
    "NO_GAIN_VALUE": 16,
    "UNRELIABLE_SLOPE": 32,
    "CHARGELOSS": 64,
    "PERSISTENCE": 128,
}


def stcal_fit(reads, tau, read_noise_dn, gain, cores):
    from stcal.ramp_fitting.ramp_fit import ramp_fit_data
    from stcal.ramp_fitting.ramp_fit_class import RampData

    n, rows, cols = reads.shape
    rd = RampData()
    rd.set_arrays(
        reads[np.newaxis],
        np.zeros((1, n, rows, cols), np.uint8),
        np.zeros((rows, cols), np.uint32),
        np.zeros((rows, cols), np.float32),
    )
    rd.set_meta(
        name="NIRCAM", frame_time=tau, group_time=tau, groupgap=0, nframes=1, drop_frames1=None
    )
    rd.set_dqflags(DQ)
    rn = np.full((rows, cols), read_noise_dn, np.float32)
    g = np.full((rows, cols), gain, np.float32)
    t = time.perf_counter()
    image_info, _, _ = ramp_fit_data(rd, False, rn, g, "OLS_C", "optimal", cores)
    seconds = time.perf_counter() - t
    slope = image_info["slope"] if isinstance(image_info, dict) else image_info[0]
    return seconds, slope


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--captures", type=int, default=10)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--bin", default=str(ROOT / "target/release/multicapture"))
    ap.add_argument(
        "--stcal-cores",
        default="all",
        help="stcal's max_cores: all (a process per core, as ours uses every core) or none",
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="mc-stcal.") as d:
        d = Path(d)
        stack = d / "s.npy"
        subprocess.run(
            [args.bin, "simulate", "--scene", f"chart:dead-leaves@{args.size}x{args.size}",
             "--captures", str(args.captures), "--adc-bits", "16", "--adc-gain", "1",
             "--out", str(stack), "--quiet"],
            check=True,
        )
        meta = json.loads((d / "s.json").read_text())
        tau, gain, rn_e = meta["tau_s"], meta["gain_e_per_dv"], meta["read_noise_e"]
        n = args.captures
        truth_rate = (
            np.load(d / "s.truth.npy").astype(np.float64)
            * meta["truth"]["electrons_per_level_per_capture"] / tau / gain
        )
        data = np.load(stack)
        reads = np.ascontiguousarray(data[1:], dtype=np.float32)  # groups 1..N
        del data
        ours, ours_est, theirs = [], [], []
        for _ in range(args.reps):
            t = time.perf_counter()
            r = subprocess.run(
                [args.bin, "reconstruct", str(stack), "--motion", "none", "--estimator", "blue",
                 "--out", str(d / "o.npy"), "--timings", "--quiet"],
                check=True, capture_output=True, text=True,
            )
            ours.append(time.perf_counter() - t)
            for line in r.stderr.splitlines():
                if line.startswith("estimate:"):
                    ours_est.append(float(line.split()[1]))
            s, slope = stcal_fit(reads, tau, rn_e / gain, gain, args.stcal_cores)
            theirs.append(s)
        ours_rate = np.load(d / "o.npy").astype(np.float64) / (n * tau)
        rms = lambda img: float(np.sqrt(np.mean((img - truth_rate) ** 2)))
        reads_m = args.size * args.size * n / 1e6
        t_ours, t_est, t_st = (statistics.median(x) for x in (ours, ours_est, theirs))
        print(f"{args.size}x{args.size} x {n} captures, median of {args.reps}")
        print(f"{'':34} {'seconds':>8} {'Mpx-reads/s':>12} {'RMS DN/s':>10}")
        print(f"{'ours, whole process (blue)':34} {t_ours:8.3f} {reads_m / t_ours:12.1f} {rms(ours_rate):10.2f}")
        print(f"{'ours, estimate stage':34} {t_est:8.3f} {reads_m / t_est:12.1f}")
        print(f"{'stcal OLS_C, in memory':34} {t_st:8.3f} {reads_m / t_st:12.1f} {rms(slope):10.2f}")
        print(f"stcal / ours: {t_st / t_ours:.2f}x (whole process), {t_st / t_est:.2f}x (estimate stage)")


if __name__ == "__main__":
    sys.exit(main())
