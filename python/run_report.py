"""Summarises an `i2uv train` run from its RUN/log.jsonl, as Markdown for docs/validation.md.

    python3 python/run_report.py RUN [--batch 8] [--window 100]

Prints the samples seen, the training throughput (median samples/s of the logged steps), the
mean loss over consecutive windows of steps, and every validation (PA-MPJPE / PA-MPVPE in mm).
Standard library only.
"""

import argparse
import json
import os
import statistics


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="the --out directory of `i2uv train`")
    ap.add_argument("--batch", type=int, help="the run's --batch, to count samples")
    ap.add_argument("--window", type=int, default=100, help="steps per loss row")
    args = ap.parse_args()
    path = os.path.join(args.run, "log.jsonl")
    steps, vals = {}, []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as e:
                raise SystemExit(f"{path}:{n}: not JSON: {e}")
            if "val" in row:
                vals.append(row["val"])
            elif "step" in row:
                # A resumed run logs again from its checkpoint; the latest entry of a step wins.
                steps[row["step"]] = row
    if not steps:
        raise SystemExit(f"{path}: no training steps logged")
    batch = args.batch
    ordered = [steps[k] for k in sorted(steps)]
    last = ordered[-1]["step"]
    rate = statistics.median(r["samples_per_s"] for r in ordered)
    seen = f"{last} steps" + (f" × {batch} = {last * batch} samples" if batch else "")
    print(f"- {seen}; median {rate:.2f} samples/s over the logged steps")
    print()
    print("| steps | mean loss |")
    print("| --- | --- |")
    w = max(1, args.window)
    for start in range(0, last, w):
        chunk = [r["loss"] for r in ordered if start < r["step"] <= start + w]
        if chunk:
            print(f"| {start + 1}–{min(start + w, last)} | {statistics.mean(chunk):.4f} |")
    if vals:
        print()
        print("| after step | epoch | samples | PA-MPJPE mm | PA-MPVPE mm |")
        print("| --- | --- | --- | --- | --- |")
        for v in vals:
            print(
                f"| {v['step']} | {v['epoch']} | {v['samples']} | "
                f"{v['pa_mpjpe_mm']:.2f} | {v['pa_mpvpe_mm']:.2f} |"
            )


if __name__ == "__main__":
    main()
