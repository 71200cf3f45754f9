"""How real do our synthetic renders look to an outside hand detector? MediaPipe Hands on an i2uv synth dataset.

    ./target/release/i2uv synth --count 200 --seed 4242 --size 256 --out /tmp/realism/before
    python python/synth_realism.py /tmp/realism/before --json before.json [--figure fig.png] \
        [--compare after.json]

For every image (MediaPipe Hands 0.10.14, `static_image_mode=True`, one hand, detection
confidence 0.5; see python/mediapipe_landmarks.py):

- whether a hand is found (the detection rate);
- the 2D distance of its 21 landmarks to our ground truth `joints2d`, in diagonals of the GT
  joints' box, per joint group (wrist, fingertips, the others) and over all joints, with PCK@0.2;
- whether MediaPipe's handedness (swapped: it assumes a mirrored image) matches ours.

The detection rate is broken down by what the scene had (scenes.jsonl: background kind,
occluders, sleeve, skin tone, blur, JPEG quality, pose class when recorded) and by the view,
computed from the GT 3D joints: palm, back or side toward the camera, fingers toward the camera.
`--compare` prints a second run's JSON beside this one; `--jpeg Q` re-encodes every image as a
JPEG of quality Q before detection, a paired test of what compression alone does. Needs mediapipe, numpy, pillow
(python/requirements-mediapipe.txt); matplotlib for --figure.
"""

import argparse
import json
import os
import sys

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mean_pose_baseline import read_safetensors  # noqa: E402
from mediapipe_landmarks import hands_of, load_rgb  # noqa: E402

TIPS = [4, 8, 12, 16, 20]
GROUPS = {"wrist": [0], "tips": TIPS, "others": [j for j in range(1, 21) if j not in TIPS]}


def read_labels(root):
    meta = json.load(open(os.path.join(root, "meta.json")))
    parts = [read_safetensors(os.path.join(root, s["file"])) for s in meta["shards"]]
    labels = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    scenes = [json.loads(line) for line in open(os.path.join(root, "scenes.jsonl"))]
    return meta, labels, scenes


def view_of(j3d, side):
    """'palm', 'back' or 'side' toward the camera, and whether the fingers point at it."""
    ray = j3d.mean(0)
    ray /= np.linalg.norm(ray)
    # Palm normal of a right hand (wrist, index MCP, little MCP); the left one is its mirror.
    n = np.cross(j3d[5] - j3d[0], j3d[17] - j3d[0])
    n /= np.linalg.norm(n)
    facing = -float(n @ ray) * (1.0 if side == 0 else -1.0)
    along = j3d[9] - j3d[0]
    toward = -float(along @ ray) / np.linalg.norm(along)
    kind = "palm" if facing > 0.5 else "back" if facing < -0.5 else "side"
    return kind, toward > 0.6


def bucket(scene, view, end_on):
    occ = len(scene.get("occluders", []))
    tone = scene.get("skin_tone", 0.0)
    out = {
        "background": scene.get("background"),
        "occluders": "none" if occ == 0 else "1" if occ == 1 else "2-3",
        "sleeve": "yes" if scene.get("sleeve") else "no",
        "skin tone": "light (<1/3)" if tone < 1 / 3 else "medium" if tone < 2 / 3 else "dark (>2/3)",
        "view": view,
        "fingers at camera": "yes" if end_on else "no",
    }
    for key in ("pose", "held", "jpeg", "motion"):
        if key in scene:
            v = scene[key]
            if key == "jpeg":
                v = "none" if not v else "q<60" if v < 60 else "q>=60"
            elif key == "motion":
                v = "yes" if v else "no"
            elif key == "held":
                v = "none" if not v else v
            out[key] = v
    return out


def jpeg(rgb, quality):
    import io

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))


def run(root, limit, quality=0):
    import mediapipe as mp

    meta, labels, scenes = read_labels(root)
    n = min(len(scenes), limit or len(scenes))
    rows = []
    with mp.solutions.hands.Hands(
        static_image_mode=True, max_num_hands=1, min_detection_confidence=0.5
    ) as det:
        for i in range(n):
            rgb = load_rgb(os.path.join(root, "images", f"{i:08d}.png"))
            if quality:
                rgb = jpeg(rgb, quality)
            hands = hands_of(det, rgb)
            gt = labels["joints2d"][i].astype(np.float64)
            lo, hi = gt.min(0), gt.max(0)
            diag = float(np.linalg.norm(hi - lo))
            view, end_on = view_of(labels["joints3d"][i].astype(np.float64), int(labels["side"][i]))
            row = {"index": i, "found": bool(hands), "buckets": bucket(scenes[i], view, end_on)}
            if hands:
                lm = np.array(hands[0]["landmarks"], dtype=np.float64)
                row["dist"] = (np.linalg.norm(lm - gt, axis=1) / diag).tolist()
                ours = "left" if int(labels["side"][i]) == 1 else "right"
                row["side_ok"] = hands[0]["side"] == ours
            rows.append(row)
    return meta, rows


def summarise(meta, rows):
    found = [r for r in rows if r["found"]]
    d = np.array([r["dist"] for r in found]) if found else np.zeros((0, 21))
    out = {
        "dataset": {k: meta.get(k) for k in ("seed", "count", "size", "generator_version")},
        "samples": len(rows),
        "found": len(found),
        "detection_rate": round(len(found) / max(len(rows), 1), 4),
        "distance_diagonals": {
            g: round(float(d[:, js].mean()), 4) if len(d) else None for g, js in GROUPS.items()
        },
        "side_agreement": round(float(np.mean([r["side_ok"] for r in found])), 4) if found else None,
    }
    out["distance_diagonals"]["all"] = round(float(d.mean()), 4) if len(d) else None
    out["distance_median_per_image"] = round(float(np.median(d.mean(1))), 4) if len(d) else None
    out["pck_0.2"] = round(float((d <= 0.2).mean()), 4) if len(d) else None
    by = {}
    for r in rows:
        for key, value in r["buckets"].items():
            cell = by.setdefault(key, {}).setdefault(str(value), [0, 0])
            cell[0] += 1
            cell[1] += r["found"]
    out["by"] = {
        k: {v: {"n": c[0], "found": c[1], "rate": round(c[1] / c[0], 3)} for v, c in sorted(cells.items())}
        for k, cells in by.items()
    }
    out["per_image"] = [
        {"index": r["index"], "found": r["found"], "mean": round(float(np.mean(r["dist"])), 4) if r["found"] else None}
        for r in rows
    ]
    return out


def print_report(s, other=None):
    def cell(x, key):
        a = x
        for k in key:
            a = a.get(k) if isinstance(a, dict) else None
        return "-" if a is None else a

    cols = [("this", s)] + ([("other", other)] if other else [])
    print("| | " + " | ".join(c for c, _ in cols) + " |")
    print("| --- |" + " --- |" * len(cols))
    lines = [
        ("hands found", lambda x: f"{x['found']} / {x['samples']} ({100 * x['detection_rate']:.1f} %)"),
        ("distance, all joints (diagonals)", lambda x: cell(x, ["distance_diagonals", "all"])),
        ("  wrist", lambda x: cell(x, ["distance_diagonals", "wrist"])),
        ("  fingertips", lambda x: cell(x, ["distance_diagonals", "tips"])),
        ("  others", lambda x: cell(x, ["distance_diagonals", "others"])),
        ("median image's mean distance", lambda x: x["distance_median_per_image"]),
        ("PCK@0.2", lambda x: x["pck_0.2"]),
        ("handedness agrees", lambda x: x["side_agreement"]),
    ]
    for name, f in lines:
        print(f"| {name} | " + " | ".join(str(f(x)) for _, x in cols) + " |")
    print()
    keys = list(s["by"]) + [k for k in (other or {}).get("by", {}) if k not in s["by"]]
    for key in keys:
        print(f"| {key} | " + " | ".join(f"{c}: found / n" for c, _ in cols) + " |")
        print("| --- |" + " --- |" * len(cols))
        values = sorted(set(s["by"].get(key, {})) | set((other or {}).get("by", {}).get(key, {})))
        for v in values:
            cells = []
            for _, x in cols:
                c = x["by"].get(key, {}).get(v)
                cells.append("-" if c is None else f"{c['found']} / {c['n']} ({100 * c['rate']:.0f} %)")
            print(f"| {v} | " + " | ".join(cells) + " |")
        print()


def figure(s, other, path, labels):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(labels[0], s)] + ([(labels[1], other)] if other else [])
    keys = ["background", "occluders", "view", "skin tone"]
    fig, axes = plt.subplots(1, len(keys) + 1, figsize=(3.1 * (len(keys) + 1), 2.8), dpi=80)
    for ax, key in zip(axes, keys):
        values = sorted(set().union(*[set(x["by"].get(key, {})) for _, x in runs]))
        w = 0.8 / len(runs)
        for k, (name, x) in enumerate(runs):
            rates = [x["by"].get(key, {}).get(v, {}).get("rate", 0) for v in values]
            ax.bar(np.arange(len(values)) + k * w, rates, w, label=name)
        ax.set_xticks(np.arange(len(values)) + 0.4 - w / 2)
        ax.set_xticklabels(values, rotation=45, ha="right", fontsize=7)
        ax.set_ylim(0, 1)
        ax.set_title(f"found, by {key}", fontsize=8)
        ax.tick_params(labelsize=7)
    ax = axes[-1]
    for name, x in runs:
        m = [r["mean"] for r in x["per_image"] if r["found"]]
        ax.hist(m, bins=np.linspace(0, 0.4, 21), histtype="step", label=name)
    ax.set_title("mean distance per found hand\n(GT box diagonals)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", help="an i2uv synth dataset (i2uv layout)")
    ap.add_argument("--limit", type=int, default=0, help="only the first N samples")
    ap.add_argument("--json", help="write the summary here")
    ap.add_argument("--compare", help="a summary JSON written earlier, shown beside this one")
    ap.add_argument("--figure", help="a PNG of the detection rates and distances")
    ap.add_argument(
        "--jpeg", type=int, default=0, help="re-encode each image as JPEG of this quality first (a paired test)"
    )
    ap.add_argument("--names", default="this,other", help="legend names for --figure")
    args = ap.parse_args()

    meta, rows = run(args.dataset, args.limit, args.jpeg)
    s = summarise(meta, rows)
    other = json.load(open(args.compare)) if args.compare else None
    print_report(s, other)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(s, f, indent=1)
            f.write("\n")
    if args.figure:
        figure(s, other, args.figure, args.names.split(","))


if __name__ == "__main__":
    main()
