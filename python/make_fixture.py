"""Writes a parity fixture for the Rust/WGSL implementation.

  OUT/weights.safetensors  i2uv weights format (f32 + __metadata__, template=none)
  OUT/io.safetensors       image [N,3,S,S] and the outputs uv4, uv3, uv2, uv1, uv0, sr (all f32)

Procedure (deterministic for a given --seed):
 1. Build the network for --config with PyTorch's default init (torchvision's kaiming init for
    the backbone convs), then make every BatchNorm non-trivial:
      weight ~ U(0.5, 1.5), bias ~ U(-0.2, 0.2), running_mean ~ U(-0.2, 0.2), running_var ~ U(0.5, 2).
 2. Draw the input image ~ N(0, 1), rounded to f32.
 3. Head calibration.  With a plain init the deep decoder's UV maps collapse towards 0.5
    (std ~ 0.003 for uv0), so grid sampling would only ever read the centre of the feature
    maps.  Therefore, from head 4 down to head 0 (each one after the coarser heads are fixed,
    because I^{i+1} steers the grid sample of level i), the pre-sigmoid output p_c of every
    channel c of decoder.head.{i} is measured on this very input and the head is rescaled
    to p'_c = a_c (p_c - mean_c) + mu_c, with a_c = HEAD_STD / std_c and mu_c ~ U(-0.3, 0.3),
    i.e.  weight[c] *= a_c,  bias[c] = a_c (bias[c] - mean_c) + mu_c.  HEAD_STD = 0.75 puts the
    UV values over roughly 0.1..0.9 (sigmoid std ~ 0.16) without saturating.
    SRNet's conv3 is likewise scaled so that its correction has std SR_STD = 0.05 (a visible
    but small residual).
 4. Round all weights to f32 (what the file stores), run the module in float64 in eval mode,
    cast the outputs to f32.  Check the outputs are non-degenerate and print statistics.

Usage:  python python/make_fixture.py --config tiny18 --batch 2 --seed 0 --out tests/fixtures/tiny18
"""

from __future__ import annotations

import argparse
import os
import sys

import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from i2uv_ref import (CONFIGS, OUTPUT_NAMES, I2UVHandNet, load_weights, save_weights,  # noqa: E402
                      write_safetensors)

HEAD_STD = 0.75
SR_STD = 0.05


def randomise_bn(model: nn.Module, g: torch.Generator) -> None:
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                u = lambda lo, hi: torch.rand(c, generator=g, dtype=torch.float64) * (hi - lo) + lo  # noqa: E731
                m.weight.copy_(u(0.5, 1.5))
                m.bias.copy_(u(-0.2, 0.2))
                m.running_mean.copy_(u(-0.2, 0.2))
                m.running_var.copy_(u(0.5, 2.0))


def _capture(module: nn.Module, model: nn.Module, image: torch.Tensor) -> torch.Tensor:
    got = {}
    h = module.register_forward_hook(lambda m, i, o: got.__setitem__("o", o.detach()))
    try:
        with torch.no_grad():
            model(image)
    finally:
        h.remove()
    return got["o"]


def calibrate_heads(model: I2UVHandNet, image: torch.Tensor, g: torch.Generator) -> None:
    dec = model.decoder
    for i in (4, 3, 2, 1, 0):
        head = dec.head[str(i)]
        p = _capture(head, model, image)  # [N,3,h,w] pre-sigmoid
        mean = p.mean(dim=(0, 2, 3))
        std = p.std(dim=(0, 2, 3)).clamp_min(1e-12)
        a = HEAD_STD / std
        mu = torch.rand(3, generator=g, dtype=torch.float64) * 0.6 - 0.3
        with torch.no_grad():
            head.weight.mul_(a.view(3, 1, 1, 1).to(head.weight.dtype))
            head.bias.copy_((a * (head.bias - mean) + mu).to(head.bias.dtype))
    conv3 = model.srnet.conv3
    r = _capture(conv3, model, image)
    a = SR_STD / r.std().clamp_min(1e-12)
    with torch.no_grad():
        conv3.weight.mul_(a)
        conv3.bias.mul_(a)


def stats(name: str, t: torch.Tensor) -> str:
    sat = ((t < 0.01) | (t > 0.99)).double().mean().item()
    return (f"{name:4s} {str(list(t.shape)):18s} mean={t.mean().item():.4f} std={t.std().item():.4f} "
            f"min={t.min().item():.4f} max={t.max().item():.4f} saturated={100 * sat:.2f}%")


def check_outputs(out: dict) -> list:
    problems = []
    for k in OUTPUT_NAMES:
        t = out[k].double()
        if not torch.isfinite(t).all():
            problems.append(f"{k}: non-finite values")
        if k == "sr":
            continue
        if t.std().item() <= 0.03:
            problems.append(f"{k}: std {t.std().item():.4f} <= 0.03")
        for c in range(3):
            if t[:, c].std().item() <= 0.03:
                problems.append(f"{k}[channel {c}]: std {t[:, c].std().item():.4f} <= 0.03")
        sat = ((t < 0.01) | (t > 0.99)).double().mean().item()
        if sat > 0.01:
            problems.append(f"{k}: {100 * sat:.2f}% of values saturated (<0.01 or >0.99)")
    corr = (out["sr"].double() - out["uv0"].double()).std().item()
    if corr < 1e-3:
        problems.append(f"sr: residual correction std {corr:.2e} is negligible")
    return problems


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", choices=["tiny18", "tiny50", "small", "paper"], required=True)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    cfg = CONFIGS[args.config]
    S = cfg.input_size
    torch.manual_seed(args.seed)  # default init of the convs
    g = torch.Generator().manual_seed(args.seed + 1)

    model = I2UVHandNet(cfg)
    model = model.float().double().eval()  # weights rounded to f32, computed in f64
    randomise_bn(model, g)
    image = torch.randn(args.batch, 3, S, S, generator=g, dtype=torch.float64).float().double()
    calibrate_heads(model, image, g)
    model = model.float().double().eval()  # the file stores f32: compute with exactly those

    with torch.no_grad():
        out64 = model(image)
    out = {k: out64[k].float().contiguous() for k in OUTPUT_NAMES}

    os.makedirs(args.out, exist_ok=True)
    wpath = os.path.join(args.out, "weights.safetensors")
    iopath = os.path.join(args.out, "io.safetensors")
    save_weights(model, wpath)
    io = {"image": image.float().contiguous(), **out}
    write_safetensors(iopath, io, metadata={"config": args.config, "seed": str(args.seed),
                                    "batch": str(args.batch), "input_size": str(S),
                                    "computed_in": "float64, eval mode, cast to f32"})

    # Round trip: reload the weights file, recompute in f64, compare.
    re = load_weights(wpath, dtype=torch.float64)
    with torch.no_grad():
        out2 = re(image)
    diff = max((out2[k] - out64[k]).abs().max().item() for k in OUTPUT_NAMES)
    print(f"config={args.config} backbone={cfg.backbone} width={cfg.backbone_width} S={S} N={args.batch} "
          f"seed={args.seed}")
    for k in OUTPUT_NAMES:
        print("  " + stats(k, out[k]))
    print(f"  sr-uv0 correction std={(out['sr'] - out['uv0']).std().item():.4f}")
    print(f"  reload max |diff| = {diff:.3e}")
    sizes = {p: os.path.getsize(p) for p in (wpath, iopath)}
    for p, s in sizes.items():
        print(f"  wrote {p} ({s / 1e6:.2f} MB)")
    problems = check_outputs(out)
    if diff != 0.0:
        problems.append(f"reloaded weights give different outputs (max diff {diff:.3e})")
    expect = {"uv4": S // 16, "uv3": S // 8, "uv2": S // 4, "uv1": S // 2, "uv0": S, "sr": S}
    for k, r in expect.items():
        if list(out[k].shape) != [args.batch, 3, r, r]:
            problems.append(f"{k}: shape {list(out[k].shape)}, expected {[args.batch, 3, r, r]}")
    if problems:
        print("FIXTURE CHECK FAILED:\n  " + "\n  ".join(problems))
        sys.exit(1)
    print("  checks passed: UV maps non-degenerate (std > 0.03 per channel, <= 1% saturated), shapes ok")


if __name__ == "__main__":
    main()
