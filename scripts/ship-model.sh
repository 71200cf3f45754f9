#!/usr/bin/env bash
# Ships trained weights: converts them to f16 into weights/, measures them on held-out renders and
# on the real photos beside the constant mean pose, and draws the model card's pictures.
#
#   bash scripts/ship-model.sh WEIGHTS VAL TRAIN [NAME]
#
# WEIGHTS  the weights to ship (a run's weights.safetensors or weights-ema.safetensors)
# VAL      a held-out `i2uv synth` set (a seed never trained on, default scene settings), 500+ samples
# TRAIN    an `i2uv synth` set of the training distribution, for the mean pose (numpy needed)
# NAME     the shipped file's name in weights/ (default i2uv-small)
# SRNET    (environment) take the SRNet tensors from this file (`convert --srnet-from`): an SR
#          run trained apart from the affine run that WEIGHTS comes from
# BATCH    (environment) the affine run's batch size, for its hours of training (default 8)
#
# Writes weights/NAME.safetensors, docs/images/model-{synth,photos,loss}.png (the loss curve when
# WEIGHTS sits in a run directory) and docs/model-figures.json, and prints the figures as Markdown
# for docs/model.md. Every figure is measured on the f16 file that ships.
set -euo pipefail
if [ $# -lt 3 ]; then
    sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
src=$1 val=$2 train=$3 name=${4:-i2uv-small}
cd "$(dirname "$0")/.."
i2uv=./target/release/i2uv
[ -x "$i2uv" ] || cargo build --release --locked
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
limit=500
shipped=weights/$name.safetensors
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

"$i2uv" convert "$src" ${SRNET:+--srnet-from "$SRNET"} --f16 --out "$shipped"
"$i2uv" eval --weights "$shipped" --data "$val" --limit "$limit" --json \
    --dump-pred "$work/pred.json" --dump-pred-fine "$work/pred-fine.json" > "$work/eval.json"
python3 python/mean_pose_baseline.py --train "$train" --val "$val" --val-limit "$limit" \
    --pred "$work/pred.json" > "$work/baseline.txt"
"$i2uv" eval-sr --weights "$shipped" --data "$val" --limit "$limit" --json > "$work/sr.json"
landmarks=docs/samples/photos/mediapipe_landmarks.json
"$i2uv" eval-photos --weights "$shipped" --landmarks "$landmarks" --json \
    --sheet docs/images/model-photos.png > "$work/photos.json"
"$i2uv" synth preview "$val" --count 12 --cols 6 --pred "$work/pred-fine.json" \
    --out docs/images/model-synth.png
run=$(dirname "$src")
[ -f "$run/loss.png" ] && cp "$run/loss.png" docs/images/model-loss.png

python3 - "$work" "$shipped" "$src" "$val" "${BATCH:-8}" <<'EOF'
import json, os, re, sys
work, shipped, src, val, batch = sys.argv[1:]
batch = int(batch)
ev = json.load(open(os.path.join(work, "eval.json")))
ph = json.load(open(os.path.join(work, "photos.json")))
sr = json.load(open(os.path.join(work, "sr.json")))
base = open(os.path.join(work, "baseline.txt")).read()
def fig(pattern):
    m = re.search(pattern + r"[^:\n]*:\s*([0-9.]+)", base)
    return float(m.group(1)) if m else None
log = os.path.join(os.path.dirname(src), "log.jsonl")
step_seconds = {}  # by step: a step logged again after a resume counts once
if os.path.exists(log):
    for line in open(log):
        row = json.loads(line)
        if row.get("samples_per_s"):
            step_seconds[row["step"]] = batch / row["samples_per_s"]
steps, seconds = max(step_seconds, default=0), sum(step_seconds.values())
figures = {
    "weights": shipped, "source": src, "held_out": val, "samples": ev["samples"],
    "pa_mpjpe_mm": ev["joints_pa"]["mean_mm"], "pa_mpvpe_mm": ev["mesh_pa"]["mean_mm"],
    "f15_pa": ev["f15_pa"], "f5_pa": ev["f5_pa"],
    "mpjpe_mm": ev["joints"]["mean_mm"], "mpvpe_mm": ev["mesh"]["mean_mm"],
    "rr_mpjpe_mm": fig("predictions RR-MPJPE"),
    "mean_pose": {"pa_mpjpe_mm": fig("mean-pose PA-MPJPE"), "pa_mpvpe_mm": fig("mean-pose PA-MPVPE"),
                  "rr_mpjpe_mm": fig("mean-pose RR-MPJPE")},
    "photos": {"hands": ph["ours"]["hands"], "ours": {"mean_error": ph["ours"]["mean_error"], "pck": ph["ours"]["pck"]},
               "constant": {"mean_error": ph["constant"]["mean_error"], "pck": ph["constant"]["pck"]}},
    "depth_rmse_mm": {"coarse": sr["coarse"]["rmse_mm"], "fine": sr["fine"]["rmse_mm"],
                      "fine_to_coarse": sr["fine_to_coarse"]["rmse_mm"]},
    "steps_logged": steps, "training_hours_logged": seconds / 3600,
}
path = "docs/model-figures.json"
with open(path + ".tmp", "w") as f:
    json.dump(figures, f, indent=1)
os.replace(path + ".tmp", path)
m = figures["mean_pose"]
print(f"| | PA-MPJPE mm | PA-MPVPE mm | F@15 mm aligned | RR-MPJPE mm |")
print(f"| --- | --- | --- | --- | --- |")
print(f"| {shipped} | {figures['pa_mpjpe_mm']:.2f} | {figures['pa_mpvpe_mm']:.2f} | {figures['f15_pa']:.3f} | {figures['rr_mpjpe_mm']:.2f} |")
print(f"| mean pose | {m['pa_mpjpe_mm']:.2f} | {m['pa_mpvpe_mm']:.2f} | | {m['rr_mpjpe_mm']:.2f} |")
p = figures["photos"]
print(f"\nphotos ({p['hands']} hands): ours {p['ours']['mean_error']:.3f} diagonals, PCK@0.2 {p['ours']['pck']:.3f}; "
      f"constant {p['constant']['mean_error']:.3f}, {p['constant']['pck']:.3f}")
d = figures["depth_rmse_mm"]
print(f"depth RMSE (eval-sr): coarse {d['coarse']:.2f} mm, fine {d['fine']:.2f} mm, fine to coarse {d['fine_to_coarse']:.2f} mm")
print(f"logged steps {steps}, {seconds / 3600:.1f} h of steps")
EOF
