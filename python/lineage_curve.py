"""The long run's lineage as a learning curve: held-out PA-MPJPE against images seen.

Reads docs/lineage.csv (one row per phase that the weights now in training descend from: the
images seen by the end of that phase, counted from random weights, its PA-MPJPE on the 500
held-out renders of seed 777, and whether that file shipped),
prints each phase's gain per 10 000 images and, from a straight line in log2(images) fitted to
the phases from --fit-from on, how many images the target would take if the trend held:

    python3 python/lineage_curve.py docs/lineage.csv [--fit-from 9] [--target 15] \
        [--rate 2.9] [--plot docs/images/lineage-curve.png]

--rate is samples per second of training, to turn images into hours. An extrapolation, not a
measurement: the later phases also changed the recipe (the keypoint term in phase 14), and a
continuation at a low learning rate gains less than the line says.

Needs numpy; matplotlib for --plot.
"""

import argparse
import csv

import numpy as np


def read(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{path}: no rows")
    for key in ("phase", "images", "pa_mpjpe_mm"):
        if key not in rows[0]:
            raise SystemExit(f"{path}: no column '{key}'")
    phase = np.array([int(r["phase"]) for r in rows])
    images = np.array([float(r["images"]) for r in rows])
    error = np.array([float(r["pa_mpjpe_mm"]) for r in rows])
    if np.any(np.diff(images) <= 0):
        raise SystemExit(f"{path}: images must grow from row to row")
    shipped = np.array([r.get("shipped", "yes") == "yes" for r in rows])
    return phase, images, error, shipped


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv")
    ap.add_argument("--fit-from", type=int, default=9, help="first phase of the fitted line")
    ap.add_argument("--target", type=float, default=15.0, help="PA-MPJPE goal, mm")
    ap.add_argument("--rate", type=float, default=2.9, help="training samples per second")
    ap.add_argument("--plot", help="write the curve as a PNG here")
    args = ap.parse_args()

    phase, images, error, shipped = read(args.csv)
    print("| phase | images | PA-MPJPE mm | gain per 10 000 images, mm |")
    print("| --- | --- | --- | --- |")
    for i in range(len(phase)):
        gain = "" if i == 0 else f"{(error[i - 1] - error[i]) / (images[i] - images[i - 1]) * 1e4:.3f}"
        print(f"| {phase[i]} | {images[i]:.0f} | {error[i]:.2f} | {gain} |")

    fit = phase >= args.fit_from
    if fit.sum() < 2:
        raise SystemExit(f"fewer than two phases from {args.fit_from} on")
    slope, intercept = np.polyfit(np.log2(images[fit]), error[fit], 1)
    per_doubling = -slope
    print(f"\nline over phases {phase[fit][0]}–{phase[fit][-1]}: {per_doubling:.2f} mm per doubling of images")
    if per_doubling > 0:
        need = 2.0 ** ((args.target - intercept) / slope)
        more = need - images[-1]
        print(
            f"{args.target:g} mm on that line at {need:.3g} images: {more:.3g} more, "
            f"{more / args.rate / 3600:.0f} h at {args.rate:g} samples/s"
        )
    last_gain = (error[-2] - error[-1]) / (images[-1] - images[-2]) * 1e4
    gap = error[-1] - args.target
    print(
        f"at the last phase's rate ({last_gain:.3f} mm per 10 000 images): "
        f"{gap / last_gain * 1e4:.3g} more images, {gap / last_gain * 1e4 / args.rate / 3600:.0f} h"
    )

    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=100)
        ax.plot(images, error, "-", color="tab:blue", label="the lineage (500 held-out renders)")
        ax.plot(images[shipped], error[shipped], "o", color="tab:blue", label="shipped")
        ax.plot(images[~shipped], error[~shipped], "o", mfc="white", color="tab:blue", label="not shipped")
        for p, x, y in zip(phase, images, error):
            ax.annotate(str(p), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        xs = np.geomspace(images[fit][0], max(images[-1] * 3, 1e6), 50)
        ax.plot(xs, slope * np.log2(xs) + intercept, "--", color="tab:gray", label="log-linear trend")
        ax.axhline(args.target, color="tab:red", lw=0.8, label=f"goal {args.target:g} mm")
        ax.set_xscale("log")
        ax.set_xlabel("images seen (each once)")
        ax.set_ylabel("PA-MPJPE, mm")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
        fig.tight_layout()
        fig.savefig(args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
