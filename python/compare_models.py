"""Two weights files, paired: is the candidate better than the shipped file beyond what the sets resolve?

Both files are scored on the same held-out renders (`i2uv eval --dump-pred`) and, optionally, on
the same photos (`i2uv eval-photos --json`). The differences are paired per render and per photo
hand, so the standard error is the spread of the differences, not of the errors:

    python3 python/compare_models.py --val /work/data/val --limit 500 \
        --shipped SHIPPED.pred.json --candidate CANDIDATE.pred.json \
        [--shipped-photos SHIPPED.photos.json --candidate-photos CANDIDATE.photos.json]

The ship rule of docs/training.md ("Shipping a phase"), printed as the verdict: the candidate
ships when it is better on one yardstick (PA-MPJPE, PA-MPVPE, the photos) by more than twice
that yardstick's paired standard error, and worse on none by more than one standard error. Six
photo hands resolve a few hundredths of a diagonal; 500 renders resolve a few tenths of a
millimetre.

Needs only numpy (and mean_pose_baseline.py beside it).
"""

import argparse
import json

import numpy as np

from mean_pose_baseline import labels, pa_errors


def paired(a, b):
    """Mean of a, mean of b, mean of b − a and its standard error, and the share where b < a."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = b - a
    se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("inf")
    return a.mean(), b.mean(), d.mean(), se, (d < 0).mean()


def render_errors(pred_path, val, limit):
    """Per render: PA-MPJPE and PA-MPVPE in mm of the `--dump-pred` file at pred_path."""
    with open(pred_path) as f:
        xyz, verts = json.load(f)
    out = {}
    for key, name, pred in [("joints3d", "PA-MPJPE mm", xyz), ("vertices", "PA-MPVPE mm", verts)]:
        pred = np.asarray(pred, dtype=np.float64)
        gt = labels(val, [key], limit)[key]
        if pred.shape != gt.shape:
            raise SystemExit(f"{pred_path}: {key} are {pred.shape}, the labels {gt.shape}")
        out[name] = 1000.0 * pa_errors(pred, gt)
    return out


def photo_errors(path):
    """Per photo hand, keyed by (image, hand): the mean 2D error in hand-box diagonals, from
    `i2uv eval-photos --json`."""
    with open(path) as f:
        d = json.load(f)
    return {(h["image"], h["hand"]): h["ours"]["mean_error"] for h in d["hands"]}


def verdict(rows):
    """rows: (name, diff, se) per yardstick, lower is better. The ship rule of the docstring."""
    better = [n for n, d, se in rows if d < -2.0 * se]
    worse = [n for n, d, se in rows if d > se]
    if worse:
        return f"does not ship: worse beyond one standard error on {', '.join(worse)}"
    if better:
        return f"ships: better beyond two standard errors on {', '.join(better)}, worse on none"
    return "does not ship: not better beyond two standard errors on any yardstick"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--val", required=True, help="the held-out i2uv synth dataset")
    ap.add_argument("--limit", type=int, required=True, help="the --limit both evals used")
    ap.add_argument("--shipped", required=True, help="the shipped file's --dump-pred output")
    ap.add_argument("--candidate", required=True, help="the candidate's --dump-pred output")
    ap.add_argument("--shipped-photos", help="the shipped file's eval-photos --json output")
    ap.add_argument("--candidate-photos", help="the candidate's eval-photos --json output")
    args = ap.parse_args()
    if (args.shipped_photos is None) != (args.candidate_photos is None):
        raise SystemExit("--shipped-photos and --candidate-photos go together")

    a = render_errors(args.shipped, args.val, args.limit)
    b = render_errors(args.candidate, args.val, args.limit)
    table = [(name, len(a[name]), *paired(a[name], b[name])) for name in a]
    if args.shipped_photos:
        pa, pb = photo_errors(args.shipped_photos), photo_errors(args.candidate_photos)
        if pa.keys() != pb.keys():
            raise SystemExit(
                f"{args.shipped_photos} and {args.candidate_photos} score different hands "
                f"({sorted(pa.keys() ^ pb.keys())}): not the same landmark file"
            )
        keys = sorted(pa)
        table.append(("photos, diagonals", len(keys), *paired([pa[k] for k in keys], [pb[k] for k in keys])))

    print(f"{'yardstick':>18} {'n':>4} {'shipped':>9} {'candidate':>9} {'diff':>9} {'SE':>8} {'cand. better':>12}")
    for name, n, ma, mb, d, se, share in table:
        print(f"{name:>18} {n:>4} {ma:9.4f} {mb:9.4f} {d:+9.4f} {se:8.4f} {share:12.0%}")
    # The joints and the mesh can part: a phase has gained on one while losing on the other.
    rows = [(name, d, se) for name, _, _, _, d, se, _ in table]
    print(verdict(rows))


if __name__ == "__main__":
    main()
