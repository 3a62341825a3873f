#!/usr/bin/env bash
# Colour (issue 20 part 4): per-channel PSNR of every estimator on colour scenes with motion,
# through the CLI (docs/colour.md). Usage: bench/colour.sh [SEEDS...]  (default 1 2 3)
# Needs ../shared/data/lena_color_512.png for the lena rows; the chart needs no data.
set -euo pipefail
cd "$(dirname "$0")/.."
B="${MULTICAPTURE:-target/debug/multicapture}"
[ -x "$B" ] || cargo build -q -p multicapture-cli
seeds=("${@:-1 2 3}"); [ $# -eq 0 ] && seeds=(1 2 3)
out=$(mktemp -d); trap 'rm -rf "$out"' EXIT
lena=../shared/data/lena_color_512.png
scenes=("chart:colour-checker|31,45,120,180")
[ -f "$lena" ] && scenes+=("$lena|200,200,100,100")
echo "scene seed method psnr_db psnr_db_r psnr_db_g psnr_db_b psnr_db_luma"
for sw in "${scenes[@]}"; do
  scene=${sw%%|*}; window=${sw##*|}; name=$(basename "${scene#chart:}" .png)
  for seed in "${seeds[@]}"; do
    s="$out/$name-$seed.npy"
    "$B" simulate --scene "$scene" --cfa RGGB --window "$window" --motion linear:4,4 --seed "$seed" --out "$s" --quiet
    for m in "first none" "last none" "liu none" "blue none" "blue auto" "blue oracle"; do
      set -- $m
      img="$out/$name-$seed-$1-$2.npy"
      "$B" reconstruct "$s" --estimator "$1" --motion "$2" --out "$img" --quiet
      "$B" evaluate "$img" --truth "${s%.npy}.json" --json |
        python3 -c "import json,sys; m=json.load(sys.stdin); print('$name $seed $1+$2', *(f\"{m[k]:.2f}\" for k in ['psnr_db','psnr_db_r','psnr_db_g','psnr_db_b','psnr_db_luma']))"
    done
  done
done
