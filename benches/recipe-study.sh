#!/usr/bin/env bash
# The recipe study of docs/training.md §8: short affine-stage runs of the same sample budget
# (BUDGET samples of synth:1001, one epoch each with its own warm-up and cosine, EMA 0.99),
# each validated on the first 200 samples of VAL (a held-out set of another seed), then one
# table. A variant already finished in OUT is not run again, so the study can be resumed.
#
#   bash benches/recipe-study.sh OUT VAL [BUDGET]        (BUDGET default 2400)
#   bash benches/recipe-study.sh --report OUT
#
# Run it with nothing else on the cores if the samples/s column is to mean anything; the
# validation figures do not depend on it.
set -euo pipefail
cd "$(dirname "$0")/.."

report() {
    python3 - "$1" <<'EOF'
import glob, json, os, statistics, sys
print("| variant | options | samples | final loss (mean of last 50 steps) | samples/s (median) | PA-MPJPE mm | PA-MPVPE mm |")
print("| --- | --- | --- | --- | --- | --- | --- |")
for log in sorted(glob.glob(os.path.join(sys.argv[1], "*", "log.jsonl"))):
    d = os.path.dirname(log)
    lines = [json.loads(l) for l in open(log)]
    steps = [l for l in lines if "loss" in l]
    vals = [l["val"] for l in lines if "val" in l]
    if not vals:
        continue
    opts = open(os.path.join(d, "options")).read().strip() if os.path.exists(os.path.join(d, "options")) else ""
    batch = int(opts.split("--batch ")[1].split()[0]) if "--batch " in opts else 8
    loss = statistics.mean(s["loss"] for s in steps[-50:])
    rate = statistics.median(s["samples_per_s"] for s in steps)
    v = vals[-1]
    print(f"| {os.path.basename(d)} | `{opts}` | {len(steps) * batch} | {loss:.4f} | {rate:.2f} | {v['pa_mpjpe_mm']:.2f} | {v['pa_mpvpe_mm']:.2f} |")
EOF
}

if [ "${1:-}" = "--report" ]; then
    report "$2"
    exit
fi
out="$1"
val="$2"
budget="${3:-2400}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime}"
mkdir -p "$XDG_RUNTIME_DIR" "$out"
bin="${I2UV_BIN:-./target/release/i2uv}"

variant() {
    local name="$1"
    shift
    local dir="$out/$name"
    if grep -q '"pa_mpjpe_mm"' "$dir/log.jsonl" 2> /dev/null; then
        return
    fi
    rm -rf "$dir"
    mkdir -p "$dir"
    echo "$*" > "$dir/options"
    echo "== $name: $* ($(date -u +%H:%M:%S))" >&2
    "$bin" train --config small --stage affine --data "synth:1001:$budget" --val "$val" \
        --val-limit 200 --epochs 1 --ema 0.99 --checkpoint-every 100000 --out "$dir" "$@" \
        > "$dir/train.log" 2>&1
}

# --seed 0 unless a variant says otherwise (the initialisation and the augmentation).
variant A-base --batch 8 --lr 1e-3 --warmup 50
variant D-width32 --batch 8 --lr 1e-3 --warmup 50 --backbone-width 32
variant B-lr3e-3 --batch 8 --lr 3e-3 --warmup 50
variant C-lr3e-4 --batch 8 --lr 3e-4 --warmup 50
variant E-batch16 --batch 16 --lr 1.4e-3 --warmup 25
variant G-width16 --batch 8 --lr 1e-3 --warmup 50 --backbone-width 16
# Around the chosen width 32: another seed (the noise of one run), the loss, the augmentation.
variant H-width32-seed1 --batch 8 --lr 1e-3 --warmup 50 --backbone-width 32 --seed 1
variant I-width32-nograd --batch 8 --lr 1e-3 --warmup 50 --backbone-width 32 --lambda-grad 0
variant J-width32-noaug --batch 8 --lr 1e-3 --warmup 50 --backbone-width 32 --no-augment
report "$out"
