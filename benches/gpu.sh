#!/usr/bin/env bash
# Every figure of a GPU in one JSON file: the adapter, the kernels against their CPU references
# (with the adapter's own kernel profile), `bench kernels`, `bench model` for both configurations
# at batch 1 and 16, and `bench train` at batch 8 and 64.
#
#   bash benches/gpu.sh [OUT_DIR]          (default: gpu-figures/)
#
# It runs to the end on a CPU driver too (lavapipe), where it reports that driver: that is how
# the script itself is tested. Set I2UV_KERNEL_PROFILE=gpu to run the discrete-GPU kernel
# variants on a CPU driver.
#
# On a machine without a Rust toolchain, set I2UV_PREBUILT=DIR to a folder written by
# benches/device-pack.sh: the binaries come from its archive, and its Vulkan loader is unpacked
# when the machine has none.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-gpu-figures}"
mkdir -p "$out"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"

step() { printf '\n== %s (%s)\n' "$1" "$(date -u +%H:%M:%S)"; }

# Runs a bench writing JSON to FILE; a bench that fails (a batch too large for the adapter's
# largest storage binding, say) leaves {"error": ...} there instead, and the script goes on.
bench_json() {
    local file="$1"
    shift
    if ! "$bin" bench "$@" --json > "$file" 2> "$file.err"; then
        python3 -c 'import json, sys; print(json.dumps({"error": open(sys.argv[1]).read().strip()}))' \
            "$file.err" > "$file"
    fi
    cat "$file.err" >&2
}

source benches/kernel-tests.sh
if [ -n "${I2UV_PREBUILT:-}" ]; then
    step "prebuilt binaries from $I2UV_PREBUILT"
    source benches/device-unpack.sh "$I2UV_PREBUILT"
else
    step build
    cargo build --release --locked
    bin=./target/release/i2uv
fi
"$bin" info | tee "$out/info.txt"

step "kernel tests against the CPU references"
tests_ok=true
if [ -n "${I2UV_PREBUILT:-}" ]; then
    : > "$out/tests.log"
    for t in "${kernel_tests[@]}"; do
        "$prebuilt/tests/$t" 2>&1 | tee -a "$out/tests.log" || tests_ok=false
    done
else
    args=()
    for t in "${kernel_tests[@]}"; do args+=(--test "$t"); done
    cargo test --release --locked "${args[@]}" 2>&1 | tee "$out/tests.log" || tests_ok=false
fi

step "bench kernels"
bench_json "$out/kernels.json" kernels --warmup 1 --iters 3

for config in small paper; do
    for batch in 1 16; do
        step "bench model $config batch $batch"
        bench_json "$out/model-$config-b$batch.json" model --config "$config" --batch "$batch" \
            --warmup 1 --iters 3
    done
done

# bench train needs warmup + iters + 1 batches of the largest batch.
data="$out/train-data"
if [ ! -d "$data" ]; then
    step "training data"
    "$bin" synth --count 320 --seed 1 --size 128 --out "$data"
fi
for batch in 8 64; do
    step "bench train batch $batch"
    bench_json "$out/train-b$batch.json" train --data "$data" --batch "$batch" --warmup 1 --iters 3
done

step "one JSON"
python3 - "$out" "$tests_ok" <<'EOF'
import json, os, sys
out, tests_ok = sys.argv[1], sys.argv[2] == "true"
def load(name):
    # `bench model` and `bench train` print one JSON object, `bench kernels` one per line.
    with open(os.path.join(out, name)) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return rows[0] if len(rows) == 1 else rows
figures = {
    "adapter": open(os.path.join(out, "info.txt")).read(),
    "kernel_tests_passed": tests_ok,
    "kernels": load("kernels.json"),
    "model": {f"{c}-b{b}": load(f"model-{c}-b{b}.json") for c in ("small", "paper") for b in (1, 16)},
    "train": {f"b{b}": load(f"train-b{b}.json") for b in (8, 64)},
}
path = os.path.join(out, "gpu-figures.json")
with open(path + ".tmp", "w") as f:
    json.dump(figures, f, indent=1)
os.replace(path + ".tmp", path)
print(f"wrote {path}; kernel tests {'passed' if tests_ok else 'FAILED'}")
EOF
$tests_ok
