"""Where a model's 2D joints on the photos go wrong: placement, size, or pose.

Splits each photo hand's error (`i2uv eval-photos --json`) into parts, in hand-box diagonals:
the offset of our joints' centroid from MediaPipe's, the error with both centroids removed, the
error after a 2D similarity alignment (rotation, scale, shift), and the ratio of the two joint
sets' spreads (ours over MediaPipe's; below 1 is a hand drawn too small):

    python3 python/photo_offsets.py PHOTOS.json [--val DIR]

With --val (a held-out `i2uv synth` set), it also shows how a crop taken from a landmark box
frames each gesture: the mesh's larger side as a share of the crop when the crop is sized from
the joints' box as `i2uv eval-photos` sizes it (the training crops put it at 0.75, ±8 %, and the
trainer scales by 0.9–1.1). Needs numpy and mean_pose_baseline.py beside it.
"""

import argparse
import json
from collections import defaultdict

import numpy as np

from mean_pose_baseline import labels, procrustes


def spread(p):
    return np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean())


def hands(photos_json, landmarks_json):
    """Per hand: name, ours (21 × 2), MediaPipe's (21 × 2), the diagonal."""
    with open(landmarks_json) as f:
        lm = json.load(f)
    ref = {(p["image"], k): np.array(h["landmarks"]) for p in lm["images"] for k, h in enumerate(p["hands"])}
    with open(photos_json) as f:
        d = json.load(f)
    for h in d["hands"]:
        key = (h["image"], h["hand"])
        if key not in ref:
            raise SystemExit(f"{photos_json}: {key} is not in {landmarks_json}")
        yield f"{h['image']}#{h['hand']}", np.array(h["joints2d"]), ref[key], h["diagonal"]


def framing_by_pose(val, joint_share):
    t = labels(val, ["K", "joints2d", "vertices"])
    with open(f"{val}/scenes.jsonl") as f:
        poses = [json.loads(line)["pose"] for line in f][: len(t["K"])]
    uvw = np.einsum("nij,nvj->nvi", t["K"], t["vertices"])
    mesh2d = uvw[..., :2] / uvw[..., 2:3]

    def larger(p):
        return np.maximum(np.ptp(p[..., 0], axis=-1), np.ptp(p[..., 1], axis=-1))

    ratio = larger(mesh2d) / larger(t["joints2d"])
    by = defaultdict(list)
    for pose, r in zip(poses, ratio):
        by[pose].append(r)
    print(f"\nframing of a crop sized from the joints' box (joints' box {joint_share:.3f} of the crop), by gesture")
    print(f"{'gesture':>12} {'n':>4} {'mesh / joints':>13} {'mesh share of crop':>18}")
    for pose, rs in sorted(by.items(), key=lambda kv: np.mean(kv[1])):
        print(f"{pose:>12} {len(rs):>4} {np.mean(rs):13.3f} {joint_share * np.mean(rs):18.3f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("photos", help="`i2uv eval-photos --json` output")
    ap.add_argument("--landmarks", default="docs/samples/photos/mediapipe_landmarks.json")
    ap.add_argument("--val", help="a held-out i2uv synth set, for the framing by gesture")
    args = ap.parse_args()
    print(f"{'hand':>34} {'error':>6} {'offset':>6} {'centred':>7} {'aligned':>7} {'size':>5}")
    for name, ours, ref, diag in hands(args.photos, args.landmarks):
        err = np.linalg.norm(ours - ref, axis=1).mean() / diag
        off = np.linalg.norm(ours.mean(0) - ref.mean(0)) / diag
        centred = np.linalg.norm((ours - ours.mean(0)) - (ref - ref.mean(0)), axis=1).mean() / diag
        aligned = np.linalg.norm(procrustes(ours, ref) - ref, axis=1).mean() / diag
        print(f"{name:>34} {err:6.3f} {off:6.3f} {centred:7.3f} {aligned:7.3f} {spread(ours) / spread(ref):5.2f}")
    if args.val:
        with open(args.photos) as f:
            framing_by_pose(args.val, json.load(f)["framing"]["joint_ratio"])


if __name__ == "__main__":
    main()
