"""Gradients of the training loss by PyTorch autograd, for the Rust engine's backward to match.

Reads a parity fixture's weights and input (tests/fixtures/tiny18) and the ground truth that
`i2uv gradcheck --write-torch-targets T.safetensors` wrote (GT maps, masks, GT vertices and each
level's uv_to_mesh as a sparse matrix, so that both sides use the same template), and writes
`grads.safetensors`: the gradient of every trainable parameter of

  * the AffineNet loss: sum over levels l = 0..3 of E_UV + E_grad + E_verts (docs/conventions.md §5), with
    batch norm frozen (the fixture's running statistics), names `affine.<param>`;
  * the SRNet loss E_UV_SR + E_verts_SR on the fine template, SRNet fed `sr_input`, names
    `sr.<param>`;

plus the loss values (`loss.affine`, `loss.sr`). Computed in float64, stored as float32.

The ground truth is placed 0.02–0.04 away from PyTorch's own predictions (a checkerboard of signs
over row + column + channel, so |P − G| and every neighbour difference |ΔP − ΔG| stay ≥ 0.02):
the L1 losses are then smooth wherever an f32 forward can land, and the comparison measures the
backward, not which side of a kink f32 rounding fell on. These targets are written back into
targets.safetensors (`gt_uv{l}`, `gt_vertices`, `fine_gt_uv`, `fine_gt_vertices`).

Why batch norm is frozen here: with the fixture's random weights, the training-mode forward in
f32 drifts from float64 by 1e-3 at I^0 (the affine connection feeds each level's positions into
the next level's sampling), which moves predictions across the margins; with the running
statistics the f32 forward stays within 2e-5. Training-mode batch norm is checked op by op
(`i2uv gradcheck`).

The loss definitions are those of src/train/loss.rs:
  E_UV    = sum M |P - G| / (3 N sum M)
  E_grad  = E_u + E_v, E_u = sum over pairs (r,c),(r,c+1) both in M of |dP - dG| / (3 N #pairs)
  E_verts = sum |uv_to_mesh(P) - V| / (3 N V)

Usage:
  i2uv gradcheck --write-torch-targets tests/fixtures/tiny18/targets.safetensors
  python python/make_grad_fixture.py tests/fixtures/tiny18
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Dict

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from i2uv_ref import load_weights, write_safetensors  # noqa: E402


def read(path: str) -> Dict[str, torch.Tensor]:
    from safetensors import safe_open

    with safe_open(path, framework="pt") as f:
        return {k: f.get_tensor(k) for k in f.keys()}


def uv_to_mesh(maps: torch.Tensor, t: Dict[str, torch.Tensor], prefix: str, vertices: int) -> torch.Tensor:
    """maps [N,3,R,R] -> vertices [N,V,3] through the sparse tap table (vertex, texel, weight)."""
    n = maps.shape[0]
    flat = maps.reshape(n, 3, -1)
    vi = t[f"{prefix}_vertex"].reshape(-1).long()
    ti = t[f"{prefix}_texel"].reshape(-1).long()
    wi = t[f"{prefix}_weight"].reshape(-1).to(maps.dtype)
    taps = flat[:, :, ti] * wi  # [N, 3, taps]
    out = torch.zeros(n, 3, vertices, dtype=maps.dtype)
    out = out.index_add(2, vi, taps)
    return out.permute(0, 2, 1)


def level_loss(p, g, mask, verts_pred, verts_gt, with_grad=True):
    n = p.shape[0]
    m = mask.reshape(1, 1, *mask.shape[-2:]).to(p.dtype)
    e_uv = (m * (p - g).abs()).sum() / (3 * n * m.sum())
    total = e_uv
    if with_grad:
        mu = m[..., :, 1:] * m[..., :, :-1]
        mv = m[..., 1:, :] * m[..., :-1, :]
        du = (p[..., :, 1:] - p[..., :, :-1]) - (g[..., :, 1:] - g[..., :, :-1])
        dv = (p[..., 1:, :] - p[..., :-1, :]) - (g[..., 1:, :] - g[..., :-1, :])
        e_u = (mu * du.abs()).sum() / (3 * n * mu.sum())
        e_v = (mv * dv.abs()).sum() / (3 * n * mv.sum())
        total = total + e_u + e_v
    e_verts = (verts_pred - verts_gt).abs().mean()
    return total + e_verts


MARGIN = 0.02


def around(p: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Ground truth MARGIN..2*MARGIN from p, signs in a checkerboard over (row + col + channel)."""
    r = p.shape[-1]
    rows = torch.arange(r).view(r, 1)
    cols = torch.arange(r).view(1, r)
    ch = torch.arange(p.shape[1]).view(-1, 1, 1)
    sign = torch.where((rows + cols + ch) % 2 == 0, 1.0, -1.0).to(p.dtype)
    u = torch.rand(p.shape, generator=g, dtype=p.dtype)
    return p - sign * (MARGIN + MARGIN * u)


def points_around(v: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Points MARGIN..2*MARGIN from v, random signs."""
    sign = torch.where(torch.rand(v.shape, generator=g, dtype=v.dtype) < 0.5, -1.0, 1.0).to(v.dtype)
    return v + sign * (MARGIN + MARGIN * torch.rand(v.shape, generator=g, dtype=v.dtype))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("fixture", help="directory with weights.safetensors, io.safetensors, targets.safetensors")
    args = ap.parse_args()
    model = load_weights(os.path.join(args.fixture, "weights.safetensors"), torch.float64)
    image = read(os.path.join(args.fixture, "io.safetensors"))["image"].double()
    t = {k: v.double() for k, v in read(os.path.join(args.fixture, "targets.safetensors")).items()}
    n = image.shape[0]
    nv = t["gt_vertices"].shape[1]
    gen = torch.Generator().manual_seed(0)
    out: Dict[str, torch.Tensor] = {}

    # Targets around PyTorch's predictions (batch norm frozen).
    model.eval()
    with torch.no_grad():
        c = model.encoder(image)
        uv = model.decoder([model.lateral[str(k)](c[k - 1]) for k in range(1, 6)])
        for l in range(4):
            t[f"gt_uv{l}"] = around(uv[f"uv{l}"], gen)
        gt_v = points_around(uv_to_mesh(uv["uv0"], t, "taps0", nv), gen)
        t["gt_vertices"] = gt_v.reshape(n, nv, 3, 1)
        y = model.srnet(t["sr_input"])
        nf = t["fine_gt_vertices"].shape[1]
        t["fine_gt_uv"] = around(y, gen)
        t["fine_gt_vertices"] = points_around(uv_to_mesh(y, t, "fine_taps", nf), gen).reshape(n, nf, 3, 1)

    # AffineNet, every level supervised.
    model.zero_grad()
    c = model.encoder(image)
    e = [model.lateral[str(k)](c[k - 1]) for k in range(1, 6)]
    uv = model.decoder(e)
    loss = 0.0
    for l in range(4):
        p = uv[f"uv{l}"]
        vp = uv_to_mesh(p, t, f"taps{l}", gt_v.shape[1])
        loss = loss + level_loss(p, t[f"gt_uv{l}"], t[f"mask{l}"], vp, gt_v)
    loss.backward()
    for name, param in model.named_parameters():
        if not name.startswith("srnet.") and param.grad is not None:
            out[f"affine.{name}"] = param.grad.float()
    out["loss.affine"] = loss.detach().float().reshape(1)

    # SRNet alone on the given input.
    model.zero_grad()
    x = t["sr_input"]
    y = model.srnet(x)
    fine_v = t["fine_gt_vertices"].reshape(n, -1, 3)
    vp = uv_to_mesh(y, t, "fine_taps", fine_v.shape[1])
    loss_sr = level_loss(y, t["fine_gt_uv"], t["fine_mask"], vp, fine_v, with_grad=False)
    loss_sr.backward()
    for name, param in model.srnet.named_parameters():
        out[f"sr.srnet.{name}"] = param.grad.float()
    out["loss.sr"] = loss_sr.detach().float().reshape(1)

    targets = {k: v.float() for k, v in t.items()}
    write_safetensors(os.path.join(args.fixture, "targets.safetensors"), targets, {"margin": str(MARGIN)})
    path = os.path.join(args.fixture, "grads.safetensors")
    write_safetensors(path, out, {"computed_in": "float64, batch norm frozen", "batch": str(n)})
    print(f"wrote {path}: {len(out)} tensors, affine loss {loss.item():.6f}, sr loss {loss_sr.item():.6f}")


if __name__ == "__main__":
    main()
