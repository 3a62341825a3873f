#!/usr/bin/env bash
# Issue 18's comparison: what users run, whole process, on a 12-megapixel
# stack, against one `cat` of the stack file measured in the same run.
#
#   bench/scale.sh [BINARY] [ROWSxCOLS] [CAPTURES] [SCENE]
#   bench/scale.sh grid [BINARY]
#
# `grid`: the scaling table (pixels, captures, threads) of the per-pixel
# estimators: for every size in SIZES (default 500x500 1000x1000 1500x2000
# 3000x4000: 0.25, 1, 3 and 12 megapixels) and every capture count in
# CAPTURES_LIST (default 4 16 32), one stack of the dead-leaves chart
# (`--motion none`); `reconstruct --motion none --estimator blue` and
# `--estimator first`, each with RAYON_NUM_THREADS=1 and 2, median of REPS
# (default 3) whole-process wall times, each over the median `cat` of the
# same file measured just before. It also checks that the outputs (the
# image, and blue's variance) are the same bytes on 1 and 2 threads and
# stops with an error where they are not. Each stack is deleted before the
# next is simulated (the largest, 12 MP x 32, is 1.6 GB).
#
# Defaults: target/release/multicapture, 3000x4000, 16 captures, and a
# natural scene: the README's demo chart would be kinder to the motion
# stage, so the scene is a photograph resampled to the size (SCENE may be
# any `simulate --scene`, e.g. chart:dead-leaves or photo.png; it is
# given @ROWSxCOLS). The stack is simulated once into a temporary folder
# (deleted at the end), then each command runs REPS (default 3) times
# (page cache warm; wall time from bash's clock, peak memory from
# /usr/bin/time); the table gives the median wall time, its ratio to
# the median `cat`, and the largest peak resident memory over the file's
# size (AUTO=0 leaves out auto + blue, the longest by far). Build first:
# cargo build --release -p multicapture-cli.
set -euo pipefail
GRID=0
if [[ "${1:-}" == grid ]]; then GRID=1; shift; fi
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
REPS=${REPS:-3}

# one measured run: prints "seconds max_rss_kb" (wall time from bash's
# clock, to the microsecond: /usr/bin/time's is to 10 ms)
measure() {
    local t0=$EPOCHREALTIME
    /usr/bin/time -f "%M" -o "$DIR/time" "$@" >/dev/null 2>"$DIR/err" || {
        echo "failed: $*" >&2; cat "$DIR/err" >&2; exit 1; }
    local t1=$EPOCHREALTIME
    awk -v a="$t0" -v b="$t1" -v kb="$(cat "$DIR/time")" 'BEGIN {printf "%.4f %d\n", b - a, kb}'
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

# the scaling table: one row per stack, seconds and x cat per command and
# thread count
grid() {
    local sizes=(${SIZES:-500x500 1000x1000 1500x2000 3000x4000})
    local captures=(${CAPTURES_LIST:-4 16 32})
    echo "per-pixel estimators, whole process, median of $REPS; $(nproc) cores, $BIN"
    printf '%-10s %4s %7s %8s' size N MB cat_s
    local cmd th
    for cmd in first blue; do for th in 1 2; do printf ' %15s' "$cmd ${th}t s (x cat)"; done; done
    printf ' %s\n' "same bytes 1t/2t"
    local size n
    for size in "${sizes[@]}"; do for n in "${captures[@]}"; do
        rm -f "$DIR"/s.* "$DIR"/o* "$DIR"/v*
        "$BIN" simulate --scene "chart:dead-leaves@${size}" --captures "$n" --motion none \
            --out "$DIR/s.npy" --quiet
        local bytes
        bytes=$(stat -c %s "$DIR/s.npy")
        cat "$DIR/s.npy" >/dev/null
        local cat_t
        read -r cat_t _ < <(runs cat "$DIR/s.npy")
        awk -v s="$size" -v n="$n" -v b="$bytes" -v c="$cat_t" 'BEGIN {printf "%-10s %4s %7.1f %8.3f", s, n, b / 1e6, c}'
        for cmd in first blue; do for th in 1 2; do
            local extra=()
            [[ $cmd == blue ]] && extra=(--variance "$DIR/v$th.npy")
            local t
            read -r t _ < <(RAYON_NUM_THREADS=$th runs "$BIN" reconstruct "$DIR/s.npy" \
                --motion none --estimator "$cmd" --out "$DIR/o$th.npy" "${extra[@]}" --quiet)
            awk -v t="$t" -v c="$cat_t" 'BEGIN {printf " %7.3f (%5.1f)", t, t / c}'
        done
            cmp -s "$DIR/o1.npy" "$DIR/o2.npy" || { echo; echo "$cmd $size x $n: the image differs between 1 and 2 threads" >&2; exit 1; }
            if [[ $cmd == blue ]]; then
                cmp -s "$DIR/v1.npy" "$DIR/v2.npy" || { echo; echo "blue $size x $n: the variance differs between 1 and 2 threads" >&2; exit 1; }
            fi
        done
        printf ' %s\n' yes
    done; done
}
if (( GRID )); then grid; exit 0; fi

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
if [[ "${AUTO:-1}" != 0 ]]; then
    read -r t kb < <(runs "$BIN" reconstruct "$DIR/s.npy" --out "$DIR/o.npy" --quiet)
    row "reconstruct (auto + blue)" "$t" "$kb"
fi
