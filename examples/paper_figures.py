# %% [markdown]
# # The paper's Figures 6 and 7 from Python
#
# A notebook in plain Python (cells marked `# %%`; run it whole with
# `python examples/paper_figures.py --out figures.png`, or cell by cell in
# Jupyter / VS Code). It simulates the paper's camera (section III: a 100x100
# window of a scene with a black border of 16 pixels, linear motion of 4
# pixels down and 4 right over 16 captures of 10 ms, read noise 60 e-, 8-bit
# ADC), reconstructs it with the paper's estimators and ours, and plots
#
# - **Figure 6**: the motion vectors of one capture interval, as the paper's
#   3x3 block matcher estimates them (6a) and the perfect ones (6b);
# - **Figure 7**: the single 10 ms capture (7a), the 160 ms exposure (7b), the
#   paper's estimator with estimated (7c) and with perfect (7d) motion vectors,
#   and, beside them, ours: auto motion with the blue estimator.
#
# The same numbers come out of `multicapture reproduce table1` (which also
# writes these panels as PNG files); needs `pip install ./crates/multicapture-py matplotlib`.

# %%
import argparse

import numpy as np

import multicapture as mc

ap = argparse.ArgumentParser(description="The paper's Figures 6 and 7, simulated and reconstructed from Python")
ap.add_argument("--scene", default="chart:checker", help="image path or chart:NAME (default the paper's checkerboard)")
ap.add_argument("--window", default="210,200,100,100", help="ROW,COL,ROWS,COLS (default the paper's 210,200,100,100)")
ap.add_argument("--seed", type=int, default=1)
ap.add_argument("--out", help="write the figure to this file (PNG, PDF, SVG) instead of showing it")
args, _ = ap.parse_known_args()  # parse_known_args: also runs inside Jupyter

# %% Simulate the paper's camera
stack = mc.simulate(args.scene, window=args.window, border=16, motion="linear:4,4", seed=args.seed)
print(stack)


# %% Reconstruct: the paper's four panels and ours
def levels(image):
    """DV at the full exposure -> scene levels (the truth's units)."""
    t = stack.meta["truth"]
    return image * stack.gain_e_per_dv / (t["electrons_per_level_per_capture"] * stack.captures)


runs = {
    "7a: 10 ms (first capture)": ("first", None),
    "7b: 160 ms (last capture)": ("last", None),
    "7c: paper, estimated vectors": ("paper", "paper"),
    "7d: paper, perfect vectors": ("paper", "oracle"),
    "ours: auto motion + blue": ("blue", "auto"),
}
results = {label: mc.reconstruct(stack, motion=m, estimator=e) for label, (e, m) in runs.items()}
for label, r in results.items():
    s = mc.evaluate(r.image, stack)
    print(f"{label:32s} paper_std {s['paper_std']:8.3f}  PSNR {s['psnr_db'] or float('inf'):6.2f} dB  SSIM {s['ssim']:.3f}")


# %% Figure 6: the motion of one interval, estimated and perfect
def interval(motion, t):
    """Displacement from capture t+1 to t+2 of each pixel's point (the paper's
    interval t), from a (N, rows, cols, 2) track field relative to capture 1."""
    return np.nan_to_num(motion[t + 1] - motion[t])


estimated = results["7c: paper, estimated vectors"].motion
perfect = results["7d: paper, perfect vectors"].motion
# createPositionsLin moves the scene in intervals 1, 5, 9, 13: draw the first
# interval in which the perfect field moves (t = 0, the paper's label, is zero).
moving = [t for t in range(stack.captures - 1) if np.abs(interval(perfect, t)).max() > 0]
t_show = moving[0] if moving else 0
print(f"Figure 6 shows interval t = {t_show}")

# %% Plot
import matplotlib

if args.out:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, axes = plt.subplots(2, 4, figsize=(16, 8.4))
step = 4
rows, cols = stack.rows, stack.cols
yy, xx = np.mgrid[0:rows:step, 0:cols:step]
for ax, (label, field) in zip(axes[0, :2], [("6a: estimated vectors", estimated), ("6b: perfect vectors", perfect)]):
    d = interval(field, t_show)[::step, ::step]
    ax.quiver(xx, yy, d[..., 1], d[..., 0], angles="xy", scale_units="xy", scale=0.25, color="k")
    ax.set_xlim(-1, cols)
    ax.set_ylim(rows, -1)
    ax.set_aspect("equal")
    ax.set_title(f"Figure {label}, interval t = {t_show}")
axes[0, 2].imshow(stack.truth, cmap="gray", vmin=0, vmax=255)
axes[0, 2].set_title("truth (scene levels)")
panels = list(results.items())
for ax, (label, r) in zip(list(axes[0, 3:]) + list(axes[1, :]), panels):
    ax.imshow(np.clip(levels(r.image), 0, 255), cmap="gray", vmin=0, vmax=255)
    ax.set_title(f"Figure {label}" if label[0].isdigit() else label)
for ax in axes.flat:
    if ax.images:
        ax.set_xticks([])
        ax.set_yticks([])
fig.suptitle(f"{args.scene}, window {args.window}, seed {args.seed}")
fig.tight_layout()
if args.out:
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
else:
    plt.show()
