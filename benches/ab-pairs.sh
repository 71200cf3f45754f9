#!/bin/bash
# Paired A/B timing of two builds or two shader directories on a machine whose speed drifts.
#
#   benches/ab-pairs.sh N A B i2uv-arguments...
#
# A and B are each an i2uv binary or `shaders:DIR` (the binary ./target/release/i2uv with
# I2UV_SHADER_DIR=DIR). The arguments are those of `i2uv bench kernels`, `bench model` or
# `bench train`.
# Each of the N pairs runs A and B back to back, in the order AB, BA, AB, ... so that a drift
# within a pair favours neither side; it prints both times (ms: the counted total of
# `bench kernels`, ms per frame of `bench model`, ms per step of `bench train`) and their ratio
# A/B, then the median ratio.
# On this project's 2-core VM the speed moves by 2–3× within minutes, so medians of unpaired
# runs can mislead, while the ratio inside a pair is stable to about ±10–20%.
set -euo pipefail
if [ $# -lt 4 ]; then
    sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
n=$1 a=$2 b=$3
shift 3

run() {
    local side=$1
    shift
    local out
    if [[ $side == shaders:* ]]; then
        out=$(I2UV_SHADER_DIR=${side#shaders:} ./target/release/i2uv "$@" 2>&1)
    else
        out=$("$side" "$@" 2>&1)
    fi
    # bench kernels: "all convs of one frame (counts applied): T ms, ..."; bench model:
    # "median X ms per batch, Y ms per frame, ..."; bench train: "..., batch B: T ms per step".
    local t
    t=$(printf '%s\n' "$out" | sed -n -e 's/^all convs of one frame (counts applied): \([0-9.]*\) ms.*/\1/p' \
        -e 's/^median [0-9.]* ms per batch, \([0-9.]*\) ms per frame.*/\1/p' \
        -e 's/^.*, batch [0-9]*: \([0-9.]*\) ms per step.*/\1/p' | head -n 1)
    if [ -z "$t" ]; then
        printf 'ab-pairs: no timing in the output of %s %s:\n%s\n' "$side" "$*" "$out" >&2
        exit 1
    fi
    echo "$t"
}

ratios=()
for i in $(seq 1 "$n"); do
    if [ $((i % 2)) = 1 ]; then
        ta=$(run "$a" "$@")
        tb=$(run "$b" "$@")
    else
        tb=$(run "$b" "$@")
        ta=$(run "$a" "$@")
    fi
    r=$(awk -v x="$ta" -v y="$tb" 'BEGIN { printf "%.3f", x / y }')
    ratios+=("$r")
    echo "pair $i: A $ta ms, B $tb ms, A/B $r"
done
printf '%s\n' "${ratios[@]}" | sort -n | awk '{ v[NR] = $1 } END {
    m = (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2
    printf "median A/B over %d pairs: %.3f (range %.3f-%.3f)\n", NR, m, v[1], v[NR] }'
