#!/usr/bin/env bash
# Issue 18's comparison: what users run, whole process, on a 12-megapixel
# stack, against one `cat` of the stack file measured in the same run.
#
#   bench/scale.sh [BINARY] [ROWSxCOLS] [CAPTURES] [SCENE]
#
# Defaults: target/release/multicapture, 3000x4000, 16 captures, and a
# natural scene: the README's demo chart would be kinder to the motion
# stage, so the scene is a photograph resampled to the size (SCENE may be
# any `simulate --scene`, e.g. chart:dead-leaves or photo.png; it is
# given @ROWSxCOLS). The stack is simulated once into a temporary folder
# (deleted at the end), then each command runs 3 times (page cache warm)
# under /usr/bin/time; the table gives the median wall time, its ratio to
# the median `cat`, and the largest peak resident memory over the file's
# size. Build first: cargo build --release -p multicapture-cli.
set -euo pipefail
BIN=${1:-target/release/multicapture}
SIZE=${2:-3000x4000}
N=${3:-16}
SCENE=${4:-}
if [[ -z "$SCENE" ]]; then
    for p in ../shared/data/lena_gray_512.png examples/*.png; do
        if [[ -f "$p" ]]; then SCENE=$p; break; fi
    done
    SCENE=${SCENE:-chart:dead-leaves}
fi
command -v /usr/bin/time >/dev/null || { echo "needs GNU time (/usr/bin/time)"; exit 1; }
DIR=$(mktemp -d "${TMPDIR:-/tmp}/mc-scale.XXXXXX")
trap 'rm -rf "$DIR"' EXIT
REPS=3

# one measured run: prints "seconds max_rss_kb"
measure() {
    /usr/bin/time -f "%e %M" -o "$DIR/time" "$@" >/dev/null 2>"$DIR/err" || {
        echo "failed: $*" >&2; cat "$DIR/err" >&2; exit 1; }
    cat "$DIR/time"
}
# median of REPS runs, and the largest peak: prints "median_s max_rss_kb"
runs() {
    local ts=() kb=0
    for _ in $(seq $REPS); do
        read -r t m < <(measure "$@")
        ts+=("$t"); (( m > kb )) && kb=$m
    done
    printf '%s\n' "${ts[@]}" | sort -g | awk -v kb="$kb" '{a[NR]=$1} END {print a[int((NR+1)/2)], kb}'
}

echo "stack: ${SIZE} x ${N} captures, scene ${SCENE}@${SIZE}, $(nproc) cores, $BIN"
read -r sim_t sim_kb < <(runs "$BIN" simulate --scene "${SCENE}@${SIZE}" --captures "$N" \
    --motion linear:4,4 --out "$DIR/s.npy" --quiet)
BYTES=$(stat -c %s "$DIR/s.npy")
cat "$DIR/s.npy" >/dev/null
read -r cat_t _ < <(runs cat "$DIR/s.npy")
printf '%-44s %8s %8s %10s\n' command seconds "x cat" "peak/file"
row() { # name seconds kb
    awk -v n="$1" -v t="$2" -v kb="$3" -v c="$cat_t" -v b="$BYTES" \
        'BEGIN {printf "%-44s %8.2f %8.1f %10.2f\n", n, t, t / c, kb * 1024 / b}'
}
row "cat FILE > /dev/null" "$cat_t" 0
row "simulate (${SCENE##*/}@${SIZE})" "$sim_t" "$sim_kb"
read -r t kb < <(runs "$BIN" info "$DIR/s.npy"); row "info" "$t" "$kb"
read -r t kb < <(runs "$BIN" reconstruct "$DIR/s.npy" --estimator first --out "$DIR/o.npy" --quiet)
row "reconstruct --estimator first" "$t" "$kb"
read -r t kb < <(runs "$BIN" reconstruct "$DIR/s.npy" --motion none --out "$DIR/o.npy" --quiet)
row "reconstruct --motion none (blue)" "$t" "$kb"
read -r t kb < <(runs "$BIN" reconstruct "$DIR/s.npy" --out "$DIR/o.npy" --quiet)
row "reconstruct (auto + blue)" "$t" "$kb"
