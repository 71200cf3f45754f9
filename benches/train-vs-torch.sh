#!/bin/bash
# The training step of i2uv beside PyTorch's on the same machine, in alternating pairs.
#
#   benches/train-vs-torch.sh N [DATA] [BATCH]
#
# Each of the N pairs runs `i2uv bench train` (the `small` affine stage on DATA, an `i2uv synth`
# directory made if missing) and python/bench_torch_train.py (the same network, losses and AdamW
# at 2 threads) back to back, in the order i2uv, PyTorch, then PyTorch, i2uv, ... so that a drift
# of the machine's speed favours neither. It prints both samples/s and their ratio, then the
# median ratio (i2uv / PyTorch). Needs `pip install -r python/requirements.txt`.
set -euo pipefail
if [ $# -lt 1 ]; then
    sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
n=$1 data=${2:-data/bench} batch=${3:-8}
i2uv=./target/release/i2uv
[ -d "$data" ] || "$i2uv" synth --count 64 --seed 1 --size 128 --out "$data" >/dev/null

ours() {
    "$i2uv" bench train --data "$data" --batch "$batch" --iters 3 2>&1 |
        sed -n 's/^.*ms per step (median of [0-9]*), \([0-9.]*\) samples\/s.*/\1/p'
}
theirs() {
    python3 python/bench_torch_train.py --config small --batch "$batch" --threads 2 2>&1 |
        sed -n 's/^.*ms per step (median of [0-9]*), \([0-9.]*\) samples\/s.*/\1/p'
}

ratios=()
for i in $(seq 1 "$n"); do
    if [ $((i % 2)) = 1 ]; then
        a=$(ours)
        b=$(theirs)
    else
        b=$(theirs)
        a=$(ours)
    fi
    if [ -z "$a" ] || [ -z "$b" ]; then
        echo "train-vs-torch: a run printed no samples/s (i2uv: '$a', PyTorch: '$b')" >&2
        exit 1
    fi
    r=$(awk -v x="$a" -v y="$b" 'BEGIN { printf "%.3f", x / y }')
    ratios+=("$r")
    echo "pair $i: i2uv $a samples/s, PyTorch $b samples/s, i2uv/PyTorch $r"
done
printf '%s\n' "${ratios[@]}" | sort -n | awk '{ v[NR] = $1 } END {
    m = (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2
    printf "median i2uv/PyTorch samples/s over %d pairs: %.3f (range %.3f-%.3f)\n", NR, m, v[1], v[NR] }'
