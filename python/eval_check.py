#!/usr/bin/env python3
"""Independent computation of i2uv's evaluation metrics (docs/conventions.md section 6) with numpy/scipy.

Follows FreiHAND's eval.py / utils/eval_util.py semantics (Procrustes via
scipy.linalg.orthogonal_procrustes, PCK over linspace(0, 0.05, 100), AUC by trapezoid, F-scores
with nearest neighbours from scipy.spatial.cKDTree). Writes random inputs and the expected
figures to a JSON file that tests/eval_metrics.rs reads:

    python3 python/eval_check.py --seed 0 --out tests/fixtures/metrics/random.json
"""

import argparse
import json

import numpy as np
from scipy.linalg import orthogonal_procrustes
from scipy.spatial import cKDTree


def procrustes(gt, pred):
    t1, t2 = gt.mean(0), pred.mean(0)
    a, b = gt - t1, pred - t2
    s1 = np.linalg.norm(a) + 1e-8
    s2 = np.linalg.norm(b) + 1e-8
    a, b = a / s1, b / s2
    r, s = orthogonal_procrustes(a, b)
    return b @ r.T * s * s1 + t1, (r, s, s1, t1 - t2)


def by_trafo(points, trafo):
    r, s, s1, t = trafo
    m = points.mean(0)
    return (points - m) @ r.T * s * s1 + t + m


def sc_tr(gt, pred):
    s = np.linalg.norm(pred[4] - pred[0])
    p = pred / s if s > 0 else pred.copy()
    p = p * np.linalg.norm(gt[4] - gt[0])
    return p - p[0:1] + gt[0:1]


def fscore(gt, pred, th):
    d1, _ = cKDTree(pred).query(gt)
    d2, _ = cKDTree(gt).query(pred)
    precision = np.mean(d1 < th)
    recall = np.mean(d2 < th)
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


trapezoid = getattr(np, "trapezoid", None) or np.trapz


def measures(dists):
    """dists: [samples, keypoints] -> mean error (m), AUC, PCK curve."""
    t = np.linspace(0.0, 0.05, 100)
    norm = trapezoid(np.ones_like(t), t)
    pck = np.stack([(dists <= th).mean(0) for th in t], 1)  # [kp, t]
    auc = np.mean([trapezoid(p, t) / norm for p in pck])
    return {"mean_mm": float(dists.mean(0).mean() * 1000.0), "auc": float(auc)}


def evaluate(samples):
    d = {k: [] for k in ("xyz", "sc", "pa", "mesh", "mesh_pa")}
    f, fa = [], []
    for s in samples:
        gx, gv, px, pv = (np.asarray(s[k], np.float64)
                          for k in ("gt_xyz", "gt_verts", "pred_xyz", "pred_verts"))
        same = len(gv) == len(pv)
        d["xyz"].append(np.linalg.norm(gx - px, axis=1))
        d["sc"].append(np.linalg.norm(gx - sc_tr(gx, px), axis=1))
        xa, trafo = procrustes(gx, px)
        d["pa"].append(np.linalg.norm(gx - xa, axis=1))
        if same:
            d["mesh"].append(np.linalg.norm(gv - pv, axis=1))
            va, _ = procrustes(gv, pv)
            d["mesh_pa"].append(np.linalg.norm(gv - va, axis=1))
        else:
            va = by_trafo(pv, trafo)
        f.append([fscore(gv, pv, t) for t in (0.005, 0.015)])
        fa.append([fscore(gv, va, t) for t in (0.005, 0.015)])
    f, fa = np.array(f).mean(0), np.array(fa).mean(0)
    out = {
        "samples": len(samples),
        "joints": measures(np.array(d["xyz"])),
        "joints_sc_tr": measures(np.array(d["sc"])),
        "joints_pa": measures(np.array(d["pa"])),
        "mesh": measures(np.array(d["mesh"])) if d["mesh"] else None,
        "mesh_pa": measures(np.array(d["mesh_pa"])) if d["mesh_pa"] else None,
        "f5": float(f[0]), "f15": float(f[1]), "f5_pa": float(fa[0]), "f15_pa": float(fa[1]),
    }
    return out


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def make(rng, n, v, v_pred):
    samples = []
    for i in range(n):
        gx = rng.normal(scale=0.04, size=(21, 3)) + [0.0, 0.0, 0.6]
        gv = rng.normal(scale=0.04, size=(v, 3)) + [0.0, 0.0, 0.6]
        rot, scale = random_rotation(rng), rng.uniform(0.8, 1.25)
        shift = rng.normal(scale=0.02, size=3)
        noise = rng.uniform(0.002, 0.02)
        if i % 2:  # nearly aligned already, so the unaligned figures are not trivial
            rot, scale, shift = np.eye(3), 1.0, rng.normal(scale=0.002, size=3)
            noise = rng.uniform(0.001, 0.006)
        px = gx @ rot.T * scale + shift + rng.normal(scale=noise, size=gx.shape)
        if v_pred == v:
            pv = gv @ rot.T * scale + shift + rng.normal(scale=noise, size=gv.shape)
        else:
            extra = rng.normal(scale=0.04, size=(v_pred - v, 3)) + [0.0, 0.0, 0.6]
            pv = np.concatenate([gv, extra]) @ rot.T * scale + shift
            pv = pv + rng.normal(scale=noise, size=pv.shape)
        samples.append({"gt_xyz": gx.tolist(), "gt_verts": gv.tolist(),
                        "pred_xyz": px.tolist(), "pred_verts": pv.tolist()})
    # one near-perfect prediction so PCK curves reach every range
    s = samples[0]
    s["pred_xyz"] = (np.asarray(s["gt_xyz"]) + rng.normal(scale=0.001, size=(21, 3))).tolist()
    return samples


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    cases = []
    for name, n, v, vp in (("same_topology", 6, 40, 40), ("other_topology", 4, 30, 45)):
        samples = make(rng, n, v, vp)
        cases.append({"name": name, "samples": samples, "expected": evaluate(samples)})
    with open(args.out, "w") as fh:
        json.dump({"seed": args.seed, "cases": cases}, fh)


if __name__ == "__main__":
    main()
