"""PyTorch CPU benchmark of the training step that `i2uv bench train` times, on the same network.

What one step does, as `i2uv bench train --stage affine` does it:
  - the network in training mode (batch norm on batch statistics, running statistics updated):
    encoder, laterals and the AffineNet decoder (SRNet is not part of the affine stage);
  - the paper's losses on I^0..I^3, each an L1 mean: E_UV (masked), E_grad (masked finite
    differences along u and v), E_verts (vertices sampled from the predicted map at the
    template's UV coordinates against ground-truth vertices); all weights 1;
  - the backward and one AdamW step (lr 1e-4, no weight decay) over those parameters.
The ground truth is random but has the real shapes (maps at S, S/2, S/4, S/8, a mask covering
about half of each map, the template's vertex count). i2uv's step also runs the loader and the
GPU augmentation; they are not modelled here, so this side is slightly favoured.

Prints the median step time, samples/s and the effective GFLOP/s, counted as i2uv counts it:
FLOPs = 2 * MACs of the forward convs times 3 (forward, input gradient, weight gradient).

  python python/bench_torch_train.py --config small --batch 8 --threads 2
  python python/bench_torch_train.py --config small --batch 8 --threads 2 --json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from i2uv_ref import CONFIGS, I2UVHandNet, count_conv_macs  # noqa: E402
from make_grad_fixture import level_loss  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TEMPLATE = os.path.join(HERE, "..", "weights", "hand", "generic-hand.obj")


def template_uvs() -> torch.Tensor:
    """The texture coordinates of the template's vertices, [V, 2] in [0, 1] (first vt of each)."""
    vt, first = [], {}
    count = 0
    with open(TEMPLATE) as f:
        for line in f:
            if line.startswith("v "):
                count += 1
            elif line.startswith("vt "):
                vt.append([float(x) for x in line.split()[1:3]])
            elif line.startswith("f "):
                for corner in line.split()[1:]:
                    v, t = corner.split("/")[:2]
                    first.setdefault(int(v) - 1, int(t) - 1)
    uv = [vt[first.get(i, 0)] for i in range(count)]
    return torch.tensor(uv, dtype=torch.float32)


def sample_vertices(maps: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of `maps` [N,3,R,R] at the vertices' UV coordinates: [N, V, 3]."""
    out = F.grid_sample(maps, grid.expand(maps.shape[0], -1, -1, -1), mode="bilinear",
                        padding_mode="border", align_corners=True)
    return out[:, :, 0, :].permute(0, 2, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", choices=sorted(CONFIGS), default="small")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = ap.parse_args()
    if args.batch < 1 or args.iters < 1:
        sys.exit("--batch and --iters must be at least 1")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)

    cfg = CONFIGS[args.config]
    model = I2UVHandNet(cfg).float()
    macs = count_conv_macs(model)
    fwd_macs = macs["backbone"] + macs["laterals"] + macs["decoder"]
    model.train()
    params = [p for name, p in model.named_parameters() if not name.startswith("srnet.")]
    opt = torch.optim.AdamW(params, lr=1e-4, weight_decay=0.0)

    n, s = args.batch, cfg.input_size
    uv = template_uvs()
    # grid_sample's (x, y) in [-1, 1]: u runs along the columns, v = 1 at the top row.
    grid = torch.stack([2 * uv[:, 0] - 1, 1 - 2 * uv[:, 1]], dim=1).view(1, 1, -1, 2)
    image = torch.randn(n, 3, s, s)
    targets = []
    for level in range(4):
        r = s >> level
        yy, xx = torch.meshgrid(torch.linspace(-1, 1, r), torch.linspace(-1, 1, r), indexing="ij")
        mask = ((xx ** 2 + yy ** 2) < 0.64).float().view(1, 1, r, r)
        gt = torch.rand(n, 3, r, r)
        targets.append((gt, mask, torch.rand(n, uv.shape[0], 3)))

    def step() -> float:
        t0 = time.perf_counter()
        c = model.encoder(image)
        e = [model.lateral[str(k)](c[k - 1]) for k in range(1, 6)]
        out = model.decoder(e)
        loss = sum(
            level_loss(out[f"uv{lv}"], g, m, sample_vertices(out[f"uv{lv}"], grid), v)
            for lv, (g, m, v) in enumerate(targets)
        )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return time.perf_counter() - t0

    for _ in range(args.warmup):
        step()
    times = [step() for _ in range(args.iters)]
    ms = statistics.median(times) * 1e3
    samples_per_s = n / (ms * 1e-3)
    gflops = 2 * 3 * fwd_macs * n / (ms * 1e-3) / 1e9
    result = {
        "framework": f"torch {torch.__version__}", "threads": args.threads, "config": args.config,
        "stage": "affine", "batch": n, "input_size": s, "ms_per_step": ms,
        "samples_per_s": samples_per_s, "gflops": gflops, "forward_gmac_per_sample": fwd_macs / 1e9,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"PyTorch {torch.__version__}, {args.threads} threads: {args.config} affine stage, "
              f"batch {n}, S = {s}")
        print(f"  {ms:.1f} ms per step (median of {args.iters}), {samples_per_s:.2f} samples/s, "
              f"{gflops:.1f} GFLOP/s effective")


if __name__ == "__main__":
    main()
