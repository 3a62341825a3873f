#!/usr/bin/env python3
"""The usual alternative to multicapture's tracked estimator: dense optical
flow on accumulated differentials, interpolated in time, warp, sum.

The peer of `multicapture reproduce robustness` (issue 17): it reads the
stacks that `reproduce robustness --stacks` writes (NAME.npy, NAME.json,
NAME.truth.npy, NAME.changing.npy) and scores its merge against the truth
the same way the report does (scene levels, PSNR peak 255, RMSE, MSE over
the changing pixels). Its output goes back into the report with `--peer`:

    multicapture reproduce robustness --data ../shared/data --out robust --stacks
    python bench/flow_merge.py robust/stacks --out robust/peer.json
    multicapture reproduce robustness --data ../shared/data --out robust --peer robust/peer.json

The merge, as an OpenCV user would write it:
1. charge per capture: the differentials d_k = Q_k - Q_{k-1} in electrons
   (a burst: the frames themselves);
2. accumulate them into groups of `--group` captures (default: N/4, at
   least 1), whose means have enough signal for flow;
3. Farneback flow (cv2.calcOpticalFlowFarneback) from the first group's mean
   to every other group's, on 8-bit images of the means, lightly smoothed;
4. each capture's displacement interpolated (linearly, extrapolated at the
   ends) in time between group centres, referred to capture 1;
5. every capture's differential warped to capture 1 (cv2.remap, bilinear)
   and averaged over the captures that land inside the sensor; the image is
   that mean charge per capture at the full exposure.

Needs numpy and opencv-python-headless (pip install numpy opencv-python-headless).
"""

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np


def load_stack(npy: Path):
    meta = json.loads(npy.with_suffix(".json").read_text())
    q = np.load(npy).astype(np.float64)
    gain = meta["gain_e_per_dv"]
    electrons = q * (gain if meta["units"] == "dv" else 1.0)
    if not meta["cds_applied"]:
        electrons = electrons - electrons[0]
    if meta["mode"] == "destructive":
        charge = electrons[1:]
    else:
        charge = np.diff(electrons, axis=0)
    truth = np.load(npy.with_name(npy.stem + ".truth.npy")).astype(np.float64)
    changing_path = npy.with_name(npy.stem + ".changing.npy")
    changing = np.load(changing_path).astype(bool) if changing_path.exists() else None
    epl = meta["truth"]["electrons_per_level_per_capture"]
    return charge, truth, changing, epl


def to_u8(img, white):
    return np.clip(img / white * 255.0, 0, 255).astype(np.uint8)


def merge(charge, group):
    n, rows, cols = charge.shape
    group = max(1, min(group, n))
    starts = list(range(0, n, group))
    means = [charge[s : s + group].mean(axis=0) for s in starts]
    centres = [s + (min(s + group, n) - s - 1) / 2.0 for s in starts]  # 0-based capture times
    white = max(np.percentile(means[0], 99.5), 1e-9)
    smooth = [cv2.GaussianBlur(to_u8(m, white), (0, 0), 1.0) for m in means]
    flows = [np.zeros((rows, cols, 2), np.float32)]
    for img in smooth[1:]:
        flows.append(
            cv2.calcOpticalFlowFarneback(
                smooth[0], img, None, pyr_scale=0.5, levels=4, winsize=15,
                iterations=3, poly_n=5, poly_sigma=1.2,
                flags=cv2.OPTFLOW_FARNEBACK_GAUSSIAN,
            )
        )
    flows = np.stack(flows)  # (groups, rows, cols, 2): (dx, dy) of group-0 points
    times = np.array(centres)

    def displacement(t):
        if len(times) == 1:
            return flows[0]
        j = int(np.clip(np.searchsorted(times, t) - 1, 0, len(times) - 2))
        a = (t - times[j]) / (times[j + 1] - times[j])
        return (1 - a) * flows[j] + a * flows[j + 1]

    ref = displacement(0.0)
    ys, xs = np.mgrid[0:rows, 0:cols].astype(np.float32)
    total = np.zeros((rows, cols))
    count = np.zeros((rows, cols))
    for k in range(n):
        d = displacement(float(k)) - ref
        mx = (xs + d[..., 0]).astype(np.float32)
        my = (ys + d[..., 1]).astype(np.float32)
        warped = cv2.remap(charge[k].astype(np.float32), mx, my, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = (mx >= 0) & (mx <= cols - 1) & (my >= 0) & (my <= rows - 1)
        total += np.where(inside, warped, 0.0)
        count += inside
    return total / np.maximum(count, 1)


def score(mean_charge, truth, changing, epl):
    levels = mean_charge / epl
    err2 = (levels - truth) ** 2
    mse = float(err2.mean())
    out = {
        "psnr_db": 10 * math.log10(255.0**2 / mse) if mse > 0 else None,
        "rmse": math.sqrt(mse),
        "changing_mse": float(err2[changing].mean()) if changing is not None and changing.any() else None,
    }
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stacks", type=Path, help="folder written by reproduce robustness --stacks")
    ap.add_argument("--out", type=Path, required=True, help="results JSON for --peer")
    ap.add_argument("--group", type=int, default=0, help="captures per group (default N/4)")
    args = ap.parse_args()
    files = sorted(p for p in args.stacks.glob("*.npy")
                   if not p.name.endswith((".truth.npy", ".changing.npy", ".motion.npy")))
    if not files:
        sys.exit(f"error: no stacks in {args.stacks}")
    results = {}
    for i, f in enumerate(files, 1):
        charge, truth, changing, epl = load_stack(f)
        group = args.group or max(1, charge.shape[0] // 4)
        results[f.stem] = score(merge(charge, group), truth, changing, epl)
        print(f"[{i}/{len(files)}] {f.stem}: {results[f.stem]['psnr_db']:.2f} dB", file=sys.stderr)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.replace(args.out)


if __name__ == "__main__":
    main()
