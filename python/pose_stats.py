"""The pose distribution of i2uv synth datasets: finger bending, its correlation between fingers, gesture shares.

    python python/pose_stats.py /tmp/poses-before /tmp/poses-after --names before,after \
        [--figure docs/images/synth_pose_distribution.png]

From the GT 3D joints (labels/*.safetensors), so it needs no rig and reads any i2uv dataset:

- each digit's bending, the sum of the angles between consecutive bones from the wrist to the
  tip (0 straight; about 4 rad for a fist's fingers), as histograms and their mean;
- the Pearson correlation of the bending between neighbouring fingers;
- a geometric gesture class per sample, the same thresholds as tests/hand.rs (fingers straight
  < 0.7 rad, curled > 2.2 rad; thumb out < 1.0 rad; tips touching < 15 mm): open, fist,
  thumbs-up, point, victory, three, rock, call, pinch (thumb tip on the index or middle tip),
  half-curled (all four fingers between), other.
Needs numpy; matplotlib for --figure.
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from synth_realism import read_labels  # noqa: E402

DIGITS = ["thumb", "index", "middle", "ring", "little"]


def bends(j):
    """[n, 5]: per digit, the sum of the angles between consecutive bones."""
    out = np.zeros((len(j), 5))
    for f in range(5):
        chain = [0, 1 + 4 * f, 2 + 4 * f, 3 + 4 * f, 4 + 4 * f]
        v = [j[:, chain[i + 1]] - j[:, chain[i]] for i in range(4)]
        v = [x / np.linalg.norm(x, axis=1, keepdims=True) for x in v]
        for i in range(3):
            out[:, f] += np.arccos(np.clip((v[i] * v[i + 1]).sum(1), -1, 1))
    return out


def classify(b, j):
    fingers = b[:, 1:]
    straight, curled = fingers < 0.7, fingers > 2.2
    thumb_out = b[:, 0] < 1.0
    tips = np.minimum(np.linalg.norm(j[:, 4] - j[:, 8], axis=1), np.linalg.norm(j[:, 4] - j[:, 12], axis=1))
    names = []
    for k in range(len(b)):
        s, c = straight[k], curled[k]
        pattern = "".join("E" if s[i] else "F" if c[i] else "M" for i in range(4))
        if tips[k] < 0.015:
            n = "pinch"
        elif pattern == "EEEE":
            n = "open"
        elif pattern == "FFFF":
            n = "thumbs-up" if thumb_out[k] else "fist"
        elif pattern == "EFFF":
            n = "point"
        elif pattern == "EEFF":
            n = "victory"
        elif pattern == "EEEF":
            n = "three"
        elif pattern == "EFFE":
            n = "rock"
        elif pattern == "FFFE":
            n = "call"
        elif "E" not in pattern and "F" not in pattern:
            n = "half-curled"
        else:
            n = "other"
        names.append(n)
    return names


CLASSES = ["open", "fist", "thumbs-up", "point", "victory", "three", "rock", "call", "pinch", "half-curled", "other"]


def stats(root):
    _, labels, scenes = read_labels(root)
    j = labels["joints3d"].astype(np.float64)
    b = bends(j)
    names = classify(b, j)
    corr = {
        f"{DIGITS[f]}-{DIGITS[f + 1]}": round(float(np.corrcoef(b[:, f], b[:, f + 1])[0, 1]), 3)
        for f in range(1, 4)
    }
    corr["thumb-fingers"] = round(float(np.corrcoef(b[:, 0], b[:, 1:].mean(1))[0, 1]), 3)
    shares = {c: round(names.count(c) / len(names), 3) for c in CLASSES}
    recorded = {}
    for s in scenes:
        if "pose" in s:
            recorded[s["pose"]] = recorded.get(s["pose"], 0) + 1
    return b, {"samples": len(names), "mean_bend": dict(zip(DIGITS, np.round(b.mean(0), 2).tolist())),
               "correlation": corr, "classes": shares, "recorded": recorded}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--names", help="comma-separated names of the datasets")
    ap.add_argument("--figure")
    args = ap.parse_args()
    names = args.names.split(",") if args.names else args.datasets
    runs = [(n, *stats(d)) for n, d in zip(names, args.datasets)]
    print("| | " + " | ".join(n for n, _, _ in runs) + " |")
    print("| --- |" + " --- |" * len(runs))
    print("| samples | " + " | ".join(str(s["samples"]) for _, _, s in runs) + " |")
    for d in DIGITS:
        print(f"| mean bend, {d} (rad) | " + " | ".join(str(s["mean_bend"][d]) for _, _, s in runs) + " |")
    for k in runs[0][2]["correlation"]:
        print(f"| correlation {k} | " + " | ".join(str(s["correlation"][k]) for _, _, s in runs) + " |")
    for c in CLASSES:
        print(f"| class {c} | " + " | ".join(f"{100 * s['classes'][c]:.1f} %" for _, _, s in runs) + " |")
    for _, _, s in runs:
        if s["recorded"]:
            total = sum(s["recorded"].values())
            print("recorded gestures: " + ", ".join(
                f"{k} {100 * v / total:.1f} %" for k, v in sorted(s["recorded"].items(), key=lambda kv: -kv[1])))
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 6, figsize=(15, 2.6), dpi=72)
        for f, ax in enumerate(axes[:5]):
            for n, b, _ in runs:
                ax.hist(b[:, f], bins=np.linspace(0, 4.5, 31), histtype="step", density=True, label=n)
            ax.set_title(f"{DIGITS[f]} bend (rad)", fontsize=8)
            ax.tick_params(labelsize=7)
        axes[0].legend(fontsize=7)
        ax = axes[5]
        w = 0.8 / len(runs)
        for k, (n, _, s) in enumerate(runs):
            ax.bar(np.arange(len(CLASSES)) + k * w, [s["classes"][c] for c in CLASSES], w, label=n)
        ax.set_xticks(np.arange(len(CLASSES)) + 0.4 - w / 2)
        ax.set_xticklabels(CLASSES, rotation=60, ha="right", fontsize=7)
        ax.set_title("gesture class share", fontsize=8)
        ax.tick_params(labelsize=7)
        fig.tight_layout()
        fig.savefig(args.figure)
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
