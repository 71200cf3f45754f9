"""PyTorch CPU benchmark of the I2UV-HandNet reference (eval mode, torch.inference_mode, f32).

Prints the median time per frame, frames/s and effective GFLOP/s, where FLOPs = 2 * MACs and the
MACs are those of every convolution (Cout * Cin/groups * kh * kw * Ho * Wo per image), computed
from the shapes; non-conv ops (BN, ReLU, sigmoid, up-sampling, grid sampling, max-pool, adds,
concats) are not counted.  Also prints the per-part MAC breakdown.

  python python/bench_torch.py --config small --batch 1
  python python/bench_torch.py --config paper --batch 1 --threads 2 --warmup 2 --iters 5 --json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from i2uv_ref import CONFIGS, I2UVHandNet, count_conv_macs, load_weights  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", choices=["small", "paper", "tiny18", "tiny50"], default="small")
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--weights", default=None, help="i2uv safetensors file (its metadata must match --config)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)

    cfg = CONFIGS[args.config]
    if args.weights:
        model = load_weights(args.weights)
        if model.cfg.replace(template="none") != cfg.replace(template="none"):
            sys.exit(f"{args.weights} describes {model.cfg}, not config {args.config!r}")
        source = args.weights
    else:
        model = I2UVHandNet(cfg).float().eval()
        source = "random"
    S = cfg.input_size
    macs = count_conv_macs(model)
    x = torch.randn(args.batch, 3, S, S)

    times = []
    with torch.inference_mode():
        for _ in range(args.warmup):
            model(x)
        for _ in range(args.iters):
            t0 = time.perf_counter()
            model(x)
            times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    ms_frame = 1e3 * med / args.batch
    fps = args.batch / med
    gflops = 2 * macs["total"] * args.batch / med / 1e9

    res = {
        "config": args.config, "backbone": cfg.backbone, "input_size": S, "batch": args.batch,
        "threads": args.threads, "weights": source, "torch": torch.__version__,
        "warmup": args.warmup, "iters": args.iters,
        "median_ms_per_batch": 1e3 * med, "median_ms_per_frame": ms_frame, "frames_per_s": fps,
        "gmacs_per_frame": macs["total"] / 1e9, "effective_gflops": gflops,
        "macs_per_frame": macs, "note": "MACs count convolutions only (non-conv ops not counted)",
    }
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"config={args.config} ({cfg.backbone}, S={S}) batch={args.batch} threads={args.threads} "
          f"weights={source} torch={torch.__version__}")
    print(f"  median {1e3 * med:.1f} ms/batch = {ms_frame:.1f} ms/frame, {fps:.2f} frames/s, "
          f"{gflops:.1f} effective GFLOP/s ({args.iters} iters after {args.warmup} warm-up)")
    print(f"  conv MACs per frame: total {macs['total'] / 1e9:.3f} G (FLOPs = 2*MACs; non-conv ops not counted)")
    for part in ("backbone", "laterals", "decoder", "srnet"):
        print(f"    {part:9s} {macs[part] / 1e9:8.3f} GMAC  ({100 * macs[part] / macs['total']:5.1f}%)")


if __name__ == "__main__":
    main()
