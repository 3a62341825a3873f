"""Does LibRaw (what many raw editors and rawpy use) open our linear DNGs?

    pip install rawpy numpy
    cargo build --release -p multicapture-cli --features raw
    python bench/dng_libraw.py OUT.dng OUT.npy

OUT.dng and OUT.npy are the same reconstruction written twice
(`reconstruct STACK --out OUT.dng`, then `--out OUT.npy`). The script opens
the DNG with rawpy (LibRaw), prints what LibRaw reads (size, colours, black
and white levels, the camera matrix, the as-shot white balance), checks that
its samples are the .npy's values through the quantization the DNG's
ImageDescription states (`value = (code - BLACK) x STEP`: within half a
code; NaN pixels, no estimate, at the white level),
and renders it with LibRaw's own pipeline (camera white balance, sRGB),
reporting the rendered image's size and mean. Exit status 1 if a check fails.
"""

import argparse
import re
import sys

import numpy as np
import rawpy


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dng")
    ap.add_argument("npy")
    args = ap.parse_args()
    want = np.load(args.npy).astype(np.float64)
    if want.ndim == 2:
        want = want[:, :, None]
    ok = True
    with rawpy.imread(args.dng) as raw:
        sizes = raw.sizes
        print(f"LibRaw {rawpy.libraw_version}: {sizes.raw_height} x {sizes.raw_width}, "
              f"{raw.num_colors} colours, black {list(raw.black_level_per_channel)}, "
              f"white {raw.white_level}")
        print(f"  camera RGB to sRGB, from the DNG's ColorMatrix1 and neutral:\n"
              f"{np.array(raw.color_matrix)[:3, :3].round(4)}")
        print(f"  as-shot white balance: {list(raw.camera_whitebalance)}")
        # LibRaw keeps a LinearRaw image as 4 samples per pixel (the 4th unused)
        codes = np.array(raw.raw_image_visible)
        if codes.ndim == 2:
            codes = codes[:, :, None]
        codes = codes[:, :, : want.shape[2]].astype(np.float64)
        black = float(raw.black_level_per_channel[0])
        finite = np.isfinite(want)
        if not np.all(codes[~finite] == raw.white_level):
            print("FAIL: pixels with no estimate are not at the white level")
            ok = False
        # the writer's ImageDescription says what the codes mean
        found = re.search(rb"value = \(code - (\d+)\) x ([0-9.eE+-]+)", open(args.dng, "rb").read())
        if found is None or int(found[1]) != black:
            print("FAIL: no ImageDescription 'value = (code - BLACK) x STEP' matching LibRaw's black")
            return 1
        step = float(found[2])
        worst = float(np.max(np.abs(codes[finite] - black - want[finite] / step)))
        print(f"  codes = black + value / {step:.6g}: worst residual {worst:.4f} codes")
        if worst > 0.5 + 1e-3:  # half a code; the step is printed to 6 digits
            print("FAIL: the samples are not the values within half a code")
            ok = False
        rgb = raw.postprocess(use_camera_wb=True, output_bps=16, no_auto_bright=True)
        print(f"  rendered by LibRaw: {rgb.shape}, mean {rgb.mean(axis=(0, 1)).round(1)}")
    print("ok" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
