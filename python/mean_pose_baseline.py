"""PA-MPJPE and PA-MPVPE of the constant mean-pose predictor: the yardstick a trained network must beat.

Predicts, for every held-out sample, the mean root-relative 3D joints and mesh vertices of the
training set (left hands mirrored to right ones, as the loader mirrors them) and reports the
Procrustes-aligned mean per-joint and per-vertex errors in mm, as `i2uv train` validates
(PA-MPJPE, PA-MPVPE; each aligned on its own points).

    python3 python/mean_pose_baseline.py --train data/train --val data/val --val-limit 200 \
        [--pred PRED.json]

Also reports the wrist-relative MPJPE without rotation alignment (RR-MPJPE): the PA metrics
forgive a wrong global rotation, this one does not. With --pred (the `--dump-pred` file of
`i2uv eval` on the same --val and --val-limit: FreiHAND's [xyz, verts] in metres) it scores
those predictions the same ways, beside the mean pose. With --pred and --by KEY (a field of
the held-out set's scenes.jsonl: pose, background, side, sleeve, ...) it also breaks both
predictors' PA-MPJPE and RR-MPJPE down by that field's value, to show where the network is no
better than the mean hand. With --pred and --per-joint it breaks both predictors' PA-MPJPE
down by keypoint (after the same per-sample alignment): where along the fingers the error sits.
With --pred and --calibration it measures, per keypoint group, how far the predictions move from
the mean hand towards the truth (both aligned to the truth): the slope of the predictions' offset
from the mean hand on the truth's (1: the full way), and of the truth's on the predictions' (1:
an offset the network predicts is, on average, as large in truth; above 1: too timid).
With --pred and --axes it splits the aligned joints' error along the camera's axes: depth (z),
which one view leaves ambiguous, against the image plane (x, y), which the picture shows. A list
field for --by (occluders, distractors) is broken down by its length.

Reads i2uv synth datasets (labels/*.safetensors); needs only numpy.
"""

import argparse
import glob
import json
import os
import struct

import numpy as np

DTYPES = {"F32": np.float32, "F64": np.float64, "I32": np.int32, "U8": np.uint8, "U32": np.uint32}


def read_safetensors(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    out = {}
    for name, info in header.items():
        if name == "__metadata__" or info["dtype"] not in DTYPES:
            continue
        start, end = info["data_offsets"]
        raw = data[8 + n + start : 8 + n + end]
        out[name] = np.frombuffer(raw, dtype=DTYPES[info["dtype"]]).reshape(info["shape"])
    return out


def labels(data, keys, limit=None):
    """Arrays `keys` of every label shard of dataset `data`, in sample order, as float64."""
    shards = sorted(glob.glob(os.path.join(data, "labels", "*.safetensors")))
    if not shards:
        raise SystemExit(f"{data}: no labels/*.safetensors (not an i2uv synth dataset?)")
    parts = {k: [] for k in keys}
    for path in shards:
        t = read_safetensors(path)
        for k in keys:
            parts[k].append(t[k].astype(np.float64))
    return {k: np.concatenate(v)[:limit] for k, v in parts.items()}


def points(data, key, limit=None):
    """Points `key` relative to the wrist (joint 0), so that their mean is a mean shape and not a
    mean position, with left hands mirrored in x (side: 0 = right, 1 = left, the writer's
    convention) as the loader mirrors them."""
    t = labels(data, {key, "joints3d", "side"}, limit)
    p = t[key] - t["joints3d"][:, :1]
    p[t["side"] == 1, :, 0] *= -1.0
    return p


def procrustes(pred, gt):
    """pred aligned to gt by rotation, scale and translation, as FreiHAND's `align_w_scale` (and
    `i2uv eval`) align: scipy's orthogonal_procrustes, which may also reflect."""
    mp, mg = pred.mean(0), gt.mean(0)
    p, g = pred - mp, gt - mg
    u, s, vt = np.linalg.svd(p.T @ g)
    r = u @ vt
    scale = s.sum() / (p**2).sum()
    return scale * p @ r + mg


def axis_residuals(preds, gts):
    """RMS over samples and joints of the Procrustes-aligned residual along x, y and z, in mm:
    whether the error is depth (ambiguous in one view) or in the image plane (visible)."""
    res = np.concatenate([procrustes(p, g) - g for p, g in zip(preds, gts)])
    return 1000.0 * np.sqrt((res**2).mean(0))


def pa_errors(preds, gts):
    """Per sample: the mean distance of the Procrustes-aligned points to the ground truth."""
    return np.array([np.linalg.norm(procrustes(p, g) - g, axis=1).mean() for p, g in zip(preds, gts)])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True)
    ap.add_argument("--val", required=True)
    ap.add_argument("--val-limit", type=int, default=200)
    ap.add_argument("--pred", help="`i2uv eval --dump-pred` output for the same samples")
    ap.add_argument("--by", help="with --pred: break the joint errors down by this scenes.jsonl field")
    ap.add_argument("--per-joint", action="store_true", help="with --pred: PA error per keypoint")
    ap.add_argument("--calibration", action="store_true",
                    help="with --pred: how far the predictions move from the mean hand to the truth")
    ap.add_argument("--axes", action="store_true",
                    help="with --pred: the aligned joints' residual along the camera's x, y and z")
    args = ap.parse_args()
    if (args.by or args.per_joint or args.calibration or args.axes) and not args.pred:
        raise SystemExit("--by, --per-joint, --calibration and --axes need --pred")
    # Per sample, for --by: the mean pose's PA and RR joint errors.
    mean_errors = {}
    for key, name in [("joints3d", "PA-MPJPE"), ("vertices", "PA-MPVPE")]:
        mean = points(args.train, key).mean(0)
        val = points(args.val, key, args.val_limit)
        err = pa_errors([mean] * len(val), val)
        print(f"mean-pose {name} over {len(val)} samples: {1000 * err.mean():.2f} mm")
        if key == "joints3d":
            mean_joints = mean
            mean_errors["PA"] = err
            mean_errors["per joint"] = pa_joint_errors([mean] * len(val), val)
            mean_errors["RR"] = np.linalg.norm(val - mean, axis=2).mean(1)
    print(f"mean-pose RR-MPJPE over {len(val)} samples: {1000 * mean_errors['RR'].mean():.2f} mm")
    if not args.pred:
        return
    with open(args.pred) as f:
        xyz, verts = json.load(f)
    pred_errors = {}
    for key, name, pred in [("joints3d", "joints", xyz), ("vertices", "vertices", verts)]:
        pred = np.asarray(pred, dtype=np.float64)
        gt = labels(args.val, [key], args.val_limit)[key]
        if pred.shape != gt.shape:
            raise SystemExit(f"{args.pred}: {name} are {pred.shape}, the labels {gt.shape}")
        err = pa_errors(pred, gt)
        label = "PA-MPJPE" if key == "joints3d" else "PA-MPVPE"
        print(f"predictions {label}: {1000 * err.mean():.2f} mm")
        if key == "joints3d":
            pred_joints, gt_joints = pred, gt
            pred_errors["PA"] = err
            pred_errors["per joint"] = pa_joint_errors(pred, gt)
            rel = (pred - pred[:, :1]) - (gt - gt[:, :1])
            pred_errors["RR"] = np.linalg.norm(rel, axis=2).mean(1)
    print(f"predictions RR-MPJPE: {1000 * pred_errors['RR'].mean():.2f} mm")
    if args.by:
        breakdown(args, pred_errors, mean_errors)
    if args.per_joint:
        per_joint(pred_errors["per joint"], mean_errors["per joint"])
    if args.calibration:
        calibration(pred_joints, gt_joints, mean_joints)
    if args.axes:
        print("\naligned joints' residual along the camera axes (RMS, mm; z is depth)")
        for name, pred in [("predictions", pred_joints), ("mean pose", [mean_joints] * len(gt_joints))]:
            x, y, z = axis_residuals(pred, gt_joints)
            print(f"{name:>12}  x {x:6.2f}  y {y:6.2f}  z {z:6.2f}")


# FreiHAND's keypoint order (docs/conventions.md §4): the wrist, then four per finger from the
# hand outwards (the thumb's CMC, MCP, IP, tip; the others' MCP, PIP, DIP, tip).
FINGERS = ["thumb", "index", "middle", "ring", "little"]


def pa_joint_errors(preds, gts):
    """Per sample and keypoint: the distance after the sample's Procrustes alignment, [S, J]."""
    return np.array([np.linalg.norm(procrustes(p, g) - g, axis=1) for p, g in zip(preds, gts)])


def per_joint(pred, mean):
    """The PA error per keypoint of the predictions and of the mean pose, in mm, one row per
    finger (base to tip) and the wrist."""
    p, m = 1000 * pred.mean(0), 1000 * mean.mean(0)
    print("\nPA error per keypoint (mm: predictions / mean pose), base of the finger to its tip")
    print(f"{'wrist':>8}  {p[0]:5.1f} / {m[0]:5.1f}")
    for f, name in enumerate(FINGERS):
        cells = "  ".join(f"{p[j]:5.1f} / {m[j]:5.1f}" for j in range(1 + 4 * f, 5 + 4 * f))
        print(f"{name:>8}  {cells}")
    tips = [4, 8, 12, 16, 20]
    rest = [j for j in range(len(p)) if j not in tips]
    print(f"{'tips':>8}  {p[tips].mean():5.1f} / {m[tips].mean():5.1f}; "
          f"the other 16: {p[rest].mean():5.1f} / {m[rest].mean():5.1f}")


def calibration(pred, gt, mean):
    """Per keypoint group: regresses the predictions' offsets from the mean hand on the truth's and
    back, every hand aligned to its truth (the mean hand too), over x, y and z together."""
    tips = [4, 8, 12, 16, 20]
    rest = [j for j in range(gt.shape[1]) if j not in tips]
    cross, truth2, pred2 = (np.zeros(gt.shape[1]) for _ in range(3))
    for p, g in zip(pred, gt):
        m = procrustes(mean, g)
        dp, dg = procrustes(p, g) - m, g - m
        cross += (dp * dg).sum(1)
        truth2 += (dg * dg).sum(1)
        pred2 += (dp * dp).sum(1)
    print("\nOffsets from the mean hand: predictions on the truth (1 = the full way) / the truth on the predictions (1 = calibrated)")
    for name, js in [("all 21", list(range(gt.shape[1]))), ("tips", tips), ("other 16", rest)]:
        c = cross[js].sum()
        print(f"{name:>9}  {c / truth2[js].sum():.3f} / {c / pred2[js].sum():.3f}")


def scene_field(data, key, n):
    """Field `key` of the first n lines of the dataset's scenes.jsonl, as strings."""
    path = os.path.join(data, "scenes.jsonl")
    if not os.path.exists(path):
        raise SystemExit(f"{path}: missing (--by needs an i2uv synth dataset)")
    with open(path) as f:
        scenes = [json.loads(line) for line in f][:n]
    if len(scenes) < n:
        raise SystemExit(f"{path}: {len(scenes)} lines for {n} samples")
    if any(key not in s for s in scenes):
        raise SystemExit(f"{path}: not every line has the field {key!r} (has {sorted(scenes[0])})")
    # A list (the occluders, the distractors) is broken down by its length.
    return np.array([str(len(s[key])) if isinstance(s[key], list) else str(s[key]) for s in scenes])


def breakdown(args, pred, mean):
    """The per-sample PA and RR joint errors of the predictions and of the mean pose, averaged
    per value of --by, worst ratio first."""
    values = scene_field(args.val, args.by, len(pred["PA"]))
    rows = []
    for v in sorted(set(values)):
        m = values == v
        pa, pa_mean = pred["PA"][m].mean(), mean["PA"][m].mean()
        rows.append((pa / pa_mean, v, m.sum(), pa, pa_mean, pred["RR"][m].mean(), mean["RR"][m].mean()))
    print(f"\nby {args.by} (mm; ratio = predictions' PA-MPJPE over the mean pose's, worst first)")
    print(f"{'value':>14} {'n':>4} {'PA pred':>8} {'PA mean':>8} {'ratio':>6} {'RR pred':>8} {'RR mean':>8}")
    for ratio, v, n, a, b, c, d in sorted(rows, reverse=True):
        print(f"{v:>14} {n:>4} {1000 * a:8.2f} {1000 * b:8.2f} {ratio:6.2f} {1000 * c:8.2f} {1000 * d:8.2f}")


if __name__ == "__main__":
    main()
