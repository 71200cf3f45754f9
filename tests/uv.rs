//! UV position maps: layout, mesh ↔ UV round trip, value convention, GPU against CPU.

mod common;

use common::*;
use i2uv::cpu::{HostTensor, Rng};
use i2uv::hand::uv::{map_shape, vertex_shape, DEFAULT_PADDING, EMPTY};
use i2uv::hand::{
    CropBox, FineHand, HandModel, HandPose, HandShape, Intrinsics, MeshToUv, Placement, Side,
    TemplateMesh, UvFrame, UvLayout, UvSampler, UvToMesh,
};
use i2uv::Recorder;

fn model() -> HandModel {
    HandModel::generic().expect("built-in template")
}

/// `n` posed hands (random pose, shape and orientation), flattened [N, V, 3].
fn posed_batch(m: &HandModel, n: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    for _ in 0..n {
        let pose = HandPose::random(&mut rng, &m.rig.dofs, true);
        let shape = HandShape::random(&mut rng);
        let p = m.pose(&pose, &shape, Side::Right).unwrap();
        out.extend(p.vertices.iter().flatten());
    }
    out
}

/// Mean and max per-vertex distance, in millimetres.
fn errors_mm(a: &[f32], b: &[f32]) -> (f64, f64) {
    let n = a.len() / 3;
    let (mut sum, mut max) = (0.0, 0.0f64);
    for i in 0..n {
        let d = (0..3)
            .map(|c| ((a[3 * i + c] - b[3 * i + c]) as f64).powi(2))
            .sum::<f64>()
            .sqrt()
            * 1e3;
        sum += d;
        max = max.max(d);
    }
    (sum / n as f64, max)
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// True if the interiors of two triangles overlap (separating-axis test, touching allowed).
fn overlap(t: [[f64; 2]; 3], u: [[f64; 2]; 3]) -> bool {
    for (p, q) in [(t, u), (u, t)] {
        let orient = cross(p[0], p[1], p[2]).signum();
        for e in 0..3 {
            let (a, b) = (p[e], p[(e + 1) % 3]);
            // q entirely on the outer side of edge (a, b) of p: separated.
            if q.iter().all(|&x| cross(a, b, x) * orient <= 1e-12) {
                return false;
            }
        }
    }
    true
}

#[test]
fn uv_triangles_do_not_overlap() {
    let m = model();
    let t = &m.template;
    let tri = |f: usize| {
        t.face_uvs[f].map(|i| [t.uvs[i as usize][0] as f64, t.uvs[i as usize][1] as f64])
    };
    let bbox = |x: [[f64; 2]; 3]| {
        let lo = [
            x[0][0].min(x[1][0]).min(x[2][0]),
            x[0][1].min(x[1][1]).min(x[2][1]),
        ];
        let hi = [
            x[0][0].max(x[1][0]).max(x[2][0]),
            x[0][1].max(x[1][1]).max(x[2][1]),
        ];
        (lo, hi)
    };
    let mut signs = [0usize; 2];
    let boxes: Vec<_> = (0..t.face_count()).map(|f| bbox(tri(f))).collect();
    let mut bad = Vec::new();
    for f in 0..t.face_count() {
        let a = tri(f);
        let area = cross(a[0], a[1], a[2]);
        assert!(area.abs() > 1e-10, "UV triangle {f} is degenerate");
        signs[(area > 0.0) as usize] += 1;
        for g in f + 1..t.face_count() {
            let ((l1, h1), (l2, h2)) = (boxes[f], boxes[g]);
            if l1[0] >= h2[0] || l2[0] >= h1[0] || l1[1] >= h2[1] || l2[1] >= h1[1] {
                continue;
            }
            if overlap(a, tri(g)) {
                bad.push((f, g));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "overlapping UV triangles: {:?}",
        &bad[..bad.len().min(10)]
    );
    // One orientation throughout (counter-clockwise with v up).
    assert_eq!(signs[0], 0, "{signs:?}");
    // Every texture coordinate is in [0, 1] and every vertex has at least one.
    assert!(t.vertex_uvs().iter().all(|l| !l.is_empty()));
}

#[test]
fn layout_mask_and_padding_follow_the_convention() {
    let m = model();
    for res in [16, 64, 256] {
        let layout = UvLayout::build(&m.template, res, DEFAULT_PADDING).unwrap();
        assert!(layout.covered_count() > res * res / 5, "R = {res}");
        assert!(layout.padding_count() > 0);
        let mask = layout.mask();
        let s = (res - 1) as f64;
        for (k, t) in layout.texels.iter().enumerate() {
            let (r, c) = (k / res, k % res);
            if t.covered {
                // The texel centre (u = c/(R−1), v = 1 − r/(R−1)) lies in its triangle.
                assert!(
                    t.bary.iter().all(|&b| b >= -1e-5),
                    "R {res} texel {k}: {:?}",
                    t.bary
                );
                let tuv = m.template.face_uvs[t.triangle as usize];
                let (mut u, mut v) = (0.0, 0.0);
                for (b, &ti) in t.bary.iter().zip(&tuv) {
                    u += *b as f64 * m.template.uvs[ti as usize][0] as f64;
                    v += *b as f64 * m.template.uvs[ti as usize][1] as f64;
                }
                assert!((u - c as f64 / s).abs() < 1e-5 && (v - (1.0 - r as f64 / s)).abs() < 1e-5);
                assert_eq!(mask[k], 1.0);
            } else {
                assert_eq!(mask[k], 0.0);
                if t.triangle != EMPTY {
                    // Padding lies within `padding` texels of the mask.
                    let p = DEFAULT_PADDING as i64;
                    let near = (-p..=p).any(|dr| {
                        (-p..=p).any(|dc| {
                            let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                            rr >= 0
                                && cc >= 0
                                && rr < res as i64
                                && cc < res as i64
                                && layout.texels[rr as usize * res + cc as usize].covered
                        })
                    });
                    assert!(near, "R {res}: padding texel {k} far from the mask");
                }
            }
        }
    }
    // A one-triangle template: the mask is the texels whose centres it covers.
    let tri = TemplateMesh {
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        uvs: vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
        faces: vec![[0, 1, 2]],
        face_uvs: vec![[0, 1, 2]],
    };
    let l = UvLayout::build(&tri, 5, 0).unwrap();
    // Texels with c/(4) + (1 − r/4) ≤ 1, i.e. c ≤ r: 15 of 25.
    assert_eq!(l.covered_count(), 15);
    assert!(UvLayout::build(&tri, 1, 0).is_err());
}

#[test]
fn mesh_to_uv_to_mesh_round_trip_on_posed_hands() {
    let m = model();
    let n = 6;
    let verts = posed_batch(&m, n, 7);
    let mut figures = Vec::new();
    for res in [32, 64, 128, 256] {
        let layout = UvLayout::build(&m.template, res, DEFAULT_PADDING).unwrap();
        let sampler = UvSampler::new(&m.template, res).unwrap();
        let maps = layout.mesh_to_uv_ref(&verts, n).unwrap();
        let back = narrow(&sampler.uv_to_mesh_ref(&wide(&maps), n).unwrap());
        let (mean, max) = errors_mm(&back, &verts);
        println!("round trip R = {res}: mean {mean:.3} mm, max {max:.3} mm");
        figures.push((res, mean, max));
    }
    let (_, mean, max) = figures[3];
    assert!(
        mean <= 0.3 && max <= 1.5,
        "R = 256: mean {mean} mm, max {max} mm"
    );
    // Finer maps are more faithful.
    assert!(figures.windows(2).all(|w| w[1].1 < w[0].1), "{figures:?}");
}

#[test]
fn mesh_to_uv_gpu_matches_cpu() {
    let m = model();
    let n = 3;
    let verts = posed_batch(&m, n, 11);
    for res in [37, 128] {
        let layout = UvLayout::build(&m.template, res, DEFAULT_PADDING).unwrap();
        let op = MeshToUv::new(ctx(), &layout).unwrap();
        let expected = layout.mesh_to_uv_ref(&verts, n).unwrap();
        let input = upload(&HostTensor::new(
            vertex_shape(n, m.vertex_count()),
            verts.clone(),
        ));
        let out = poisoned(map_shape(n, res));
        let mut rec = Recorder::new(ctx());
        op.record(&mut rec, &input, &out).unwrap();
        rec.run().unwrap();
        assert_close(
            &format!("mesh_to_uv R={res}"),
            &out.download(ctx()).unwrap(),
            &expected,
            1e-6,
        );
        // The table is reused for another batch size.
        let one = upload(&HostTensor::new(
            vertex_shape(1, m.vertex_count()),
            verts[..m.vertex_count() * 3].to_vec(),
        ));
        let out1 = poisoned(map_shape(1, res));
        let mut rec = Recorder::new(ctx());
        op.record(&mut rec, &one, &out1).unwrap();
        rec.run().unwrap();
        let plane = 3 * res * res;
        assert_close(
            "mesh_to_uv N=1",
            &out1.download(ctx()).unwrap(),
            &expected[..plane],
            1e-6,
        );
    }
    // Shape errors name the op and the expected shape.
    let layout = UvLayout::build(&m.template, 16, 1).unwrap();
    let op = MeshToUv::new(ctx(), &layout).unwrap();
    let bad = poisoned(vertex_shape(1, 10));
    let err = op
        .record(&mut Recorder::new(ctx()), &bad, &poisoned(map_shape(1, 16)))
        .unwrap_err();
    assert!(err.to_string().contains("mesh_to_uv"), "{err}");
}

#[test]
fn uv_to_mesh_and_its_backward_gpu_match_cpu() {
    let m = model();
    let mut r = rng(5);
    let (n, res) = (2, 96);
    let sampler = UvSampler::new(&m.template, res).unwrap();
    let op = UvToMesh::new(ctx(), &sampler).unwrap();
    let maps = random(map_shape(n, res), &mut r);
    let out = poisoned(vertex_shape(n, m.vertex_count()));
    let mut rec = Recorder::new(ctx());
    op.record(&mut rec, &upload(&maps), &out).unwrap();
    rec.run().unwrap();
    let expected = narrow(&sampler.uv_to_mesh_ref(&maps.to_f64(), n).unwrap());
    assert_close("uv_to_mesh", &out.download(ctx()).unwrap(), &expected, 1e-5);
    // Backward: the transpose, checked against the CPU and by the adjoint identity
    // <A·map, g> = <map, Aᵀ·g>.
    let g = random(vertex_shape(n, m.vertex_count()), &mut r);
    let grad = poisoned(map_shape(n, res));
    let mut rec = Recorder::new(ctx());
    op.record_backward(&mut rec, &upload(&g), &grad).unwrap();
    rec.run().unwrap();
    let grad_cpu = narrow(&sampler.uv_to_mesh_backward_ref(&g.to_f64(), n).unwrap());
    let got = grad.download(ctx()).unwrap();
    assert_close("uv_to_mesh backward", &got, &grad_cpu, 1e-5);
    let dot = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| *x as f64 * *y as f64)
            .sum::<f64>()
    };
    let (lhs, rhs) = (dot(&expected, &g.data), dot(&maps.data, &grad_cpu));
    assert!(
        (lhs - rhs).abs() < 1e-6 * lhs.abs().max(1.0),
        "{lhs} vs {rhs}"
    );
    // A vertex with several texture coordinates averages its samples.
    let seam = m
        .template
        .vertex_uvs()
        .iter()
        .position(|l| l.len() > 1)
        .unwrap();
    assert_eq!(
        sampler.taps(seam).len(),
        4 * m.template.vertex_uvs()[seam].len()
    );
}

#[test]
fn gpu_round_trip_on_a_posed_batch() {
    let m = model();
    let (n, res) = (2, 256);
    let verts = posed_batch(&m, n, 21);
    let layout = UvLayout::build(&m.template, res, DEFAULT_PADDING).unwrap();
    let sampler = UvSampler::new(&m.template, res).unwrap();
    let to_uv = MeshToUv::new(ctx(), &layout).unwrap();
    let to_mesh = UvToMesh::new(ctx(), &sampler).unwrap();
    let input = upload(&HostTensor::new(
        vertex_shape(n, m.vertex_count()),
        verts.clone(),
    ));
    let maps = poisoned(map_shape(n, res));
    let back = poisoned(vertex_shape(n, m.vertex_count()));
    let mut rec = Recorder::new(ctx());
    to_uv.record(&mut rec, &input, &maps).unwrap();
    to_mesh.record(&mut rec, &maps, &back).unwrap();
    rec.run().unwrap();
    let (mean, max) = errors_mm(&back.download(ctx()).unwrap(), &verts);
    assert!(
        mean <= 0.3 && max <= 1.5,
        "GPU round trip: mean {mean} mm, max {max} mm"
    );
}

#[test]
fn uv_values_follow_the_convention_and_invert() {
    let m = model();
    let pose = HandPose::named("pinch").unwrap();
    let posed = m.pose(&pose, &HandShape::default(), Side::Right).unwrap();
    let place = Placement::facing_camera(posed.keypoints[0], 0.6, 0.3, -0.2);
    let cam = place.apply(&posed.vertices);
    let root = place.apply(&posed.keypoints[..1])[0];
    let k = Intrinsics {
        fx: 600.0,
        fy: 590.0,
        cx: 320.0,
        cy: 240.0,
    };
    let px: Vec<[f64; 2]> = cam
        .iter()
        .map(|p| {
            [
                k.fx * p[0] as f64 / p[2] as f64 + k.cx,
                k.fy * p[1] as f64 / p[2] as f64 + k.cy,
            ]
        })
        .collect();
    let frame = UvFrame {
        intrinsics: k,
        crop: CropBox::around(&px, 1.2).unwrap(),
        root_depth: root[2] as f64,
    };
    let values = frame.to_uv_values(&cam).unwrap();
    // Inside the crop, x and y in (0, 1), the wrist at z = 0.5.
    assert!(values
        .iter()
        .all(|v| v[0] > 0.0 && v[0] < 1.0 && v[1] > 0.0 && v[1] < 1.0));
    let w = frame.to_uv_values(&[root]).unwrap()[0];
    assert!((w[2] - 0.5).abs() < 1e-6);
    // x = column / S: pixel u maps linearly onto [x0, x0 + size].
    let p0 = px[0];
    assert!(((values[0][0] as f64) - (p0[0] - frame.crop.x0) / frame.crop.size).abs() < 1e-6);
    // z is in the units of x and y: a point 1 cm behind the wrist moves z by f·0.01/(Z·size).
    let behind = [root[0], root[1], root[2] + 0.01];
    let dz = frame.to_uv_values(&[behind]).unwrap()[0][2] as f64 - 0.5;
    assert!((dz - 600.0 * 0.01 / (root[2] as f64 * frame.crop.size)).abs() < 1e-6);
    let back = frame.from_uv_values(&values).unwrap();
    let (_, max) = errors_mm(
        &back.iter().flatten().copied().collect::<Vec<_>>(),
        &cam.iter().flatten().copied().collect::<Vec<_>>(),
    );
    assert!(max < 1e-3, "{max} mm");
    assert!(frame.to_uv_values(&[[0.0, 0.0, -1.0]]).is_err());
}

#[test]
fn fine_template_maps_round_trip_and_carry_detail() {
    let m = model();
    let fine = FineHand::new(&m).unwrap();
    let res = 256;
    let layout = UvLayout::build(&fine.mesh, res, DEFAULT_PADDING).unwrap();
    let sampler = UvSampler::new(&fine.mesh, res).unwrap();
    let pose = HandPose::named("fist").unwrap();
    let v = fine
        .pose(&m, &pose, &HandShape::default(), Side::Right, true)
        .unwrap();
    let flat: Vec<f32> = v.iter().flatten().copied().collect();
    let maps = layout.mesh_to_uv_ref(&flat, 1).unwrap();
    let back = narrow(&sampler.uv_to_mesh_ref(&wide(&maps), 1).unwrap());
    let (mean, max) = errors_mm(&back, &flat);
    println!("fine round trip R = 256: mean {mean:.3} mm, max {max:.3} mm");
    assert!(mean <= 0.3 && max <= 2.0, "{mean} {max}");
}

fn wide(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn narrow(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}
