//! The hand template, rig, articulated model and fine topology.

use std::path::Path;

use i2uv::cpu::Rng;
use i2uv::hand::fine::FineHand;
use i2uv::hand::skinning::{TEMPLATE_OBJ, TEMPLATE_RIG};
use i2uv::hand::{
    HandModel, HandPose, HandShape, Rig, Side, TemplateMesh, DEFAULT_SYNERGY_RATE, GESTURE_WEIGHTS,
    NAMED_POSES,
};

fn model() -> HandModel {
    HandModel::generic().expect("the built-in template loads")
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|c| ((a[c] - b[c]) as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("i2uv-hand-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn committed_template_reads_back_with_tobj_and_matches_the_embedded_one() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/hand");
    let m = HandModel::load_dir(&dir).unwrap();
    let g = model();
    assert_eq!(m.template, g.template);
    assert_eq!(m.template.vertex_count(), 1159);
    assert_eq!(m.template.face_count(), 2314);
    assert_eq!(m.template.uvs.len(), 1360);
    assert_eq!(m.rig.joint_count(), 25);
    // Watertight: every edge is shared by exactly two triangles.
    let mut edges = std::collections::HashMap::new();
    for f in &m.template.faces {
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    assert!(edges.values().all(|&c| c == 2));
    for file in ["LICENSE", "README.md", TEMPLATE_OBJ, TEMPLATE_RIG] {
        assert!(dir.join(file).exists(), "weights/hand/{file} is missing");
    }
    // The layout's identity for weights files: stable, blind to positions, sensitive to UVs.
    let h = m.template.layout_hash();
    assert_eq!(h.len(), 16);
    let posed = m
        .pose(
            &HandPose::named("fist").unwrap(),
            &HandShape::default(),
            Side::Right,
        )
        .unwrap();
    assert_eq!(
        m.template
            .with_positions(posed.vertices)
            .unwrap()
            .layout_hash(),
        h
    );
    let mut other = m.template.clone();
    other.uvs[0][0] += 1e-3;
    assert_ne!(other.layout_hash(), h);
    let licence = std::fs::read_to_string(dir.join("LICENSE")).unwrap();
    assert!(licence.contains("MIT License"));
}

#[test]
fn the_committed_rig_is_in_canonical_form() {
    // The importer writes rigs byte-for-byte reproducibly; reading and writing the committed one
    // gives the same bytes, and so does the OBJ.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/hand");
    let bytes = std::fs::read(dir.join(TEMPLATE_RIG)).unwrap();
    assert_eq!(Rig::from_bytes(&bytes).unwrap().to_bytes().unwrap(), bytes);
    let text = std::fs::read_to_string(dir.join(TEMPLATE_OBJ)).unwrap();
    let m = TemplateMesh::from_obj_str(Path::new("x.obj"), &text).unwrap();
    let body: String = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(m.to_obj_string(&[]), body);
}

#[test]
fn obj_and_rig_round_trip_through_files() {
    let m = model();
    let obj = tmp("t.obj");
    let rig = tmp("t-rig.safetensors");
    m.template.write_obj(&obj, &["test".into()]).unwrap();
    m.rig.write(&rig).unwrap();
    let back = HandModel::load(&obj, &rig).unwrap();
    assert_eq!(back.template, m.template);
    assert_eq!(back.rig.parents, m.rig.parents);
    assert_eq!(back.rig.regressor, m.rig.regressor);
    assert_eq!(back.rig.dofs.len(), 21);
}

#[test]
fn obj_errors_are_clear() {
    let cases = [
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
            "line 4",
            "no texture coordinate",
        ),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nf 1/1 2/1 4/1 3/1\n",
            "line 6",
            "4 corners",
        ),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 9/1\n",
            "line 5",
            "vertex index 9",
        ),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/2\n",
            "line 5",
            "texture coordinate index 2",
        ),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1//1 2//1 3//1\n",
            "texture",
            "no texture",
        ),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
            "line 4",
            "in no face",
        ),
    ];
    for (i, (text, place, what)) in cases.iter().enumerate() {
        let path = tmp(&format!("bad{i}.obj"));
        std::fs::write(&path, text).unwrap();
        let err = TemplateMesh::read_obj(&path).unwrap_err().to_string();
        assert!(err.contains(place) && err.contains(what), "case {i}: {err}");
        assert!(
            err.contains(&format!("bad{i}.obj")),
            "case {i} names no file: {err}"
        );
    }
    // A valid triangle with negative (relative) indices reads.
    let path = tmp("ok.obj");
    std::fs::write(
        &path,
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf -3/-3 -2/-2 -1/-1\n",
    )
    .unwrap();
    let m = TemplateMesh::read_obj(&path).unwrap();
    assert_eq!(m.faces, vec![[0, 1, 2]]);
}

#[test]
fn rig_errors_name_the_tensor() {
    let m = model();
    let mut rig = m.rig.clone();
    rig.regressor.pop();
    let err = rig
        .validate(m.vertex_count(), "rig")
        .unwrap_err()
        .to_string();
    assert!(err.contains("regressor"), "{err}");
    // A rig for another template does not fit.
    let path = tmp("small-rig.safetensors");
    m.rig.write(&path).unwrap();
    let obj = tmp("tri.obj");
    std::fs::write(
        &obj,
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
    )
    .unwrap();
    let err = HandModel::load(&obj, &path).unwrap_err().to_string();
    assert!(err.contains("skin_weights"), "{err}");
    assert!(Rig::from_bytes(b"not a file").is_err());
}

#[test]
fn rest_pose_with_unit_shape_reproduces_the_template() {
    let m = model();
    let p = m
        .pose(&HandPose::default(), &HandShape::default(), Side::Right)
        .unwrap();
    let worst = p
        .vertices
        .iter()
        .zip(&m.template.positions)
        .map(|(a, b)| dist(*a, *b))
        .fold(0.0, f64::max);
    assert!(worst < 1e-7, "{worst}");
    // Keypoints at rest: the rig's, in FreiHAND order.
    for (k, (a, b)) in p.keypoints.iter().zip(&m.rig.keypoint_rest).enumerate() {
        let b = [b.x as f32, b.y as f32, b.z as f32];
        assert!(dist(*a, b) < 1e-7, "keypoint {k}");
    }
}

#[test]
fn regressor_follows_the_skeleton_within_2mm() {
    let m = model();
    let mut rng = Rng::new(42);
    let mut worst = (0.0f64, 0usize, 0usize);
    let mut sum = 0.0;
    for i in 0..=100 {
        let pose = if i == 0 {
            HandPose::default()
        } else {
            HandPose::random(&mut rng, &m.rig.dofs, true)
        };
        let posed = m.pose(&pose, &HandShape::default(), Side::Right).unwrap();
        let reg = m.regress(&posed.vertices).unwrap();
        for (k, (r, s)) in reg.iter().zip(&posed.keypoints).enumerate() {
            let d = dist(*r, *s);
            sum += d;
            if d > worst.0 {
                worst = (d, i, k);
            }
        }
        if i == 0 {
            assert!(worst.0 < 2e-3, "at rest: {worst:?}");
        }
    }
    println!(
        "regressor vs skeleton over rest + 100 random poses: mean {:.3} mm, max {:.3} mm (pose {}, keypoint {})",
        sum / (101.0 * 21.0) * 1e3,
        worst.0 * 1e3,
        worst.1,
        worst.2
    );
    assert!(worst.0 < 2e-3, "{worst:?}");
    // Rows are convex combinations, so J = R·V commutes with rigid motions.
    for row in m.rig.regressor.chunks_exact(m.vertex_count()) {
        let s: f32 = row.iter().sum();
        assert!((s - 1.0).abs() < 1e-5 && row.iter().all(|&w| w >= 0.0));
        assert!(row.iter().filter(|&&w| w > 0.0).count() <= 40);
    }
}

#[test]
fn a_left_hand_is_the_mirror_of_the_right() {
    let m = model();
    let mut rng = Rng::new(3);
    for _ in 0..5 {
        let pose = HandPose::random(&mut rng, &m.rig.dofs, true);
        let shape = HandShape::random(&mut rng);
        let r = m.pose(&pose, &shape, Side::Right).unwrap();
        let l = m.pose(&pose, &shape, Side::Left).unwrap();
        for (a, b) in r
            .vertices
            .iter()
            .zip(&l.vertices)
            .chain(r.keypoints.iter().zip(&l.keypoints))
        {
            assert_eq!([-a[0], a[1], a[2]], *b);
        }
        // Outward normals on both: the signed volume is positive.
        let vol = |verts: &[[f32; 3]], mesh: &TemplateMesh| -> f64 {
            mesh.faces
                .iter()
                .map(|f| {
                    let [a, b, c] =
                        f.map(|i| glam::DVec3::from(verts[i as usize].map(|x| x as f64)));
                    a.dot(b.cross(c)) / 6.0
                })
                .sum()
        };
        let rm = m.mesh(r.vertices.clone(), Side::Right).unwrap();
        let lm = m.mesh(l.vertices.clone(), Side::Left).unwrap();
        let (vr, vl) = (vol(&r.vertices, &rm), vol(&l.vertices, &lm));
        assert!(
            vr > 1e-4 && (vr - vl).abs() < 1e-9 * vr.max(1.0),
            "{vr} {vl}"
        );
        // The regressor works on left hands too (it is linear and x-mirroring commutes with it).
        let reg = m.regress(&l.vertices).unwrap();
        assert!(reg
            .iter()
            .zip(&l.keypoints)
            .all(|(a, b)| dist(*a, *b) < 2e-3));
    }
}

#[test]
fn named_poses_lie_within_the_limits_and_json_round_trips() {
    let m = model();
    for name in NAMED_POSES {
        let p = HandPose::named(name).unwrap();
        p.check_limits(&m.rig.dofs, 1e-6)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let back = HandPose::from_json(&p.to_json()).unwrap();
        assert_eq!(back, p);
        assert_eq!(HandPose::from_vector(&p.to_vector()).unwrap(), p);
    }
    assert!(HandPose::named("wave")
        .unwrap_err()
        .to_string()
        .contains("fist"));
    let err = HandPose::from_json(r#"{"index": {"mcp_flx": 1.0}}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("mcp_flx"), "{err}");
    let partial = HandPose::from_json(r#"{"index": {"pip_flex": 1.0}}"#).unwrap();
    assert_eq!(partial.index.pip_flex, 1.0);
    assert_eq!(partial.middle.pip_flex, 0.0);
    let mut rng = Rng::new(9);
    for _ in 0..200 {
        HandPose::random(&mut rng, &m.rig.dofs, true)
            .check_limits(&m.rig.dofs, 1e-5)
            .unwrap();
        let s = HandShape::random(&mut rng);
        s.check().unwrap();
        assert_eq!(HandShape::from_json(&s.to_json()).unwrap(), s);
    }
    assert!(HandShape::from_json(r#"{"scale": 3.0}"#).is_err());
}

#[test]
fn flexion_curls_toward_the_palm_and_shape_scales_bones() {
    let m = model();
    let open = m
        .pose(&HandPose::default(), &HandShape::default(), Side::Right)
        .unwrap();
    let fist = m
        .pose(
            &HandPose::named("fist").unwrap(),
            &HandShape::default(),
            Side::Right,
        )
        .unwrap();
    // The palm faces −x in the template frame: curled fingertips move toward −x and toward
    // the wrist.
    for tip in [8, 12, 16, 20] {
        let (f, o, w) = (fist.keypoints[tip], open.keypoints[tip], open.keypoints[0]);
        assert!(
            f[0] < fist.keypoints[tip - 3][0] - 0.005,
            "tip {tip} not palmar: {f:?}"
        );
        assert!(dist(f, w) < dist(o, w) - 0.03, "tip {tip}: {f:?} vs {o:?}");
    }
    // Longer fingers: the middle finger's bones scale by 1.2, the palm not at all.
    let mut shape = HandShape::default();
    shape.finger_length[2] = 1.2;
    let long = m.pose(&HandPose::default(), &shape, Side::Right).unwrap();
    let len = |p: &[[f32; 3]]| dist(p[9], p[12]);
    let ratio = len(&long.keypoints) / len(&open.keypoints);
    assert!((ratio - 1.2).abs() < 0.02, "{ratio}");
    assert!(dist(long.keypoints[9], open.keypoints[9]) < 1e-6);
    let big = HandShape {
        scale: 1.1,
        ..Default::default()
    };
    let b = m.pose(&HandPose::default(), &big, Side::Right).unwrap();
    let r = dist(b.keypoints[0], b.keypoints[12]) / dist(open.keypoints[0], open.keypoints[12]);
    assert!((r - 1.1).abs() < 1e-3, "{r}");
}

#[test]
fn fine_topology_splits_every_triangle_and_carries_pose_aware_detail() {
    let m = model();
    let fine = FineHand::new(&m).unwrap();
    let (vc, fc) = (m.vertex_count(), m.template.face_count());
    assert_eq!(fine.mesh.face_count(), 4 * fc);
    assert_eq!(fine.vertex_count(), vc + fc * 3 / 2);
    assert_eq!(&fine.mesh.positions[..vc], &m.template.positions[..]);
    for (i, &[a, b]) in fine.midpoints.iter().enumerate() {
        let p = fine.mesh.positions[vc + i];
        let (pa, pb) = (
            m.template.positions[a as usize],
            m.template.positions[b as usize],
        );
        for c in 0..3 {
            assert!((p[c] - 0.5 * (pa[c] + pb[c])).abs() < 1e-7);
        }
    }
    // Without detail at rest, the fine mesh lies on the coarse surface.
    let plain = fine
        .pose(
            &m,
            &HandPose::default(),
            &HandShape::default(),
            Side::Right,
            false,
        )
        .unwrap();
    let off = plain[..vc]
        .iter()
        .zip(&m.template.positions)
        .map(|(a, b)| dist(*a, *b))
        .fold(0.0, f64::max);
    assert!(off < 1e-7, "{off}");
    // Detail: 0.3–1.5 mm, deeper creases with flexion.
    let open = fine.detail_offsets(&HandPose::default());
    let fist = fine.detail_offsets(&HandPose::named("fist").unwrap());
    let max = |d: &[f64]| d.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(
        max(&open) >= 0.3e-3 && max(&open) <= 1.5e-3 + 1e-9,
        "{}",
        max(&open)
    );
    assert!(
        max(&fist) >= 1.0e-3 && max(&fist) <= 1.5e-3 + 1e-9,
        "{}",
        max(&fist)
    );
    let depth = |d: &[f64]| d.iter().filter(|x| **x < 0.0).map(|x| -x).sum::<f64>();
    assert!(depth(&fist) > 1.5 * depth(&open));
    let touched = open.iter().filter(|x| x.abs() > 1e-4).count();
    assert!(touched > 300, "{touched} vertices with detail");
    // The detail is what the coarse mesh cannot express: on coarse vertices it is small or
    // zero compared with the midpoints.
    let posed = fine
        .pose(
            &m,
            &HandPose::named("fist").unwrap(),
            &HandShape::default(),
            Side::Right,
            true,
        )
        .unwrap();
    let base = fine
        .pose(
            &m,
            &HandPose::named("fist").unwrap(),
            &HandShape::default(),
            Side::Right,
            false,
        )
        .unwrap();
    let moved = posed
        .iter()
        .zip(&base)
        .map(|(a, b)| dist(*a, *b))
        .fold(0.0, f64::max);
    assert!(moved > 1e-3 && moved <= 1.5e-3 + 1e-6, "{moved}");
    // The fine regressor is the coarse one on the coarse vertices.
    let reg = fine.regressor(&m);
    let j = i2uv::hand::skinning::regress_with(&reg, &base);
    let jc = m.regress(&base[..vc]).unwrap();
    assert!(j.iter().zip(&jc).all(|(a, b)| dist(*a, *b) < 1e-7));
}

/// Bending of each finger (thumb, index, …, little) in radians: the sum of the angles between
/// consecutive bones, wrist → knuckle → … → tip, from the posed keypoints.
fn curls(k: &[[f32; 3]]) -> [f64; 5] {
    let v = |a: usize, b: usize| {
        let d = [0, 1, 2].map(|c| (k[b][c] - k[a][c]) as f64);
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        d.map(|x| x / n)
    };
    [0, 1, 2, 3, 4].map(|f| {
        let chain = [0, 1 + 4 * f, 2 + 4 * f, 3 + 4 * f, 4 + 4 * f];
        (0..3)
            .map(|i| {
                let (a, b) = (v(chain[i], chain[i + 1]), v(chain[i + 1], chain[i + 2]));
                (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
                    .clamp(-1.0, 1.0)
                    .acos()
            })
            .sum()
    })
}

#[test]
fn gestures_bend_the_fingers_they_name() {
    // Per digit, thumb first. Fingers: E straight (< 0.7 rad of bending), M half-curled
    // (0.5–2.0), F curled (> 2.2). Thumb: E out (< 1.0), F folded over the palm (> 1.3).
    let table = [
        ("open", "EEEEE"),
        ("flat", "EEEEE"),
        ("spread", "EEEEE"),
        ("relaxed", "EMMMM"),
        ("fist", "FFFFF"),
        ("point", "FEFFF"),
        ("victory", "FEEFF"),
        ("three", "FEEEF"),
        ("four", "FEEEE"),
        ("thumbs-up", "EFFFF"),
        ("call", "EFFFE"),
        ("rock", "FEFFE"),
        ("grasp", "-FFFF"),
        ("sphere", "-MMMM"),
        ("tripod", "--MFF"),
        ("hook", "-FFFF"),
        ("key", "-FFFF"),
    ];
    // Tips that touch (thumb 4, index 8, middle 12): within 15 mm.
    let contacts = [
        ("pinch", 4, 8),
        ("ok", 4, 8),
        ("tripod", 4, 8),
        ("tripod", 4, 12),
    ];
    let m = model();
    let posed = |name: &str| {
        m.pose(
            &HandPose::named(name).unwrap(),
            &HandShape::default(),
            Side::Right,
        )
        .unwrap()
    };
    for name in NAMED_POSES {
        let c = curls(&posed(name).keypoints);
        println!(
            "{name:10} bends {:?}",
            c.map(|x| (x * 100.0).round() / 100.0)
        );
    }
    for (name, spec) in table {
        let c = curls(&posed(name).keypoints);
        for (f, want) in spec.chars().enumerate() {
            let ok = match (f, want) {
                (0, 'E') => c[0] < 1.0,
                (0, 'F') => c[0] > 1.3,
                (_, 'E') => c[f] < 0.7,
                (_, 'M') => (0.5..2.0).contains(&c[f]),
                (_, 'F') => c[f] > 2.2,
                _ => true,
            };
            assert!(
                ok,
                "{name}: digit {f} bends {:.2} rad, expected {want}",
                c[f]
            );
        }
    }
    for (name, a, b) in contacts {
        let k = posed(name).keypoints;
        let d = dist(k[a], k[b]);
        assert!(
            d < 0.015,
            "{name}: keypoints {a} and {b} are {:.1} mm apart",
            1e3 * d
        );
    }
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

#[test]
fn natural_poses_mix_gestures_and_synergies_deterministically_within_the_limits() {
    let m = model();
    let dofs = &m.rig.dofs;
    let draw = |seed: u64, synergy: f64| {
        let mut rng = Rng::new(seed);
        (0..2000)
            .map(|_| HandPose::natural(&mut rng, dofs, synergy).unwrap())
            .collect::<Vec<_>>()
    };
    let a = draw(5, DEFAULT_SYNERGY_RATE);
    assert_eq!(a, draw(5, DEFAULT_SYNERGY_RATE));
    assert_ne!(a, draw(6, DEFAULT_SYNERGY_RATE));
    let mut names: Vec<&str> = GESTURE_WEIGHTS.iter().map(|g| g.0).collect();
    names.sort();
    let mut all = NAMED_POSES.to_vec();
    all.sort();
    assert_eq!(names, all, "every named pose has a weight");
    for (p, name) in &a {
        p.check_limits(dofs, 1e-6)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(p.global, [0.0; 3]);
    }
    // The gestures keep their relative weights at any synergy share.
    for (seed, synergy) in [(5, DEFAULT_SYNERGY_RATE), (8, 0.15)] {
        let a = draw(seed, synergy);
        let share = |n: &str| a.iter().filter(|x| x.1 == n).count() as f64 / a.len() as f64;
        assert!(
            (share("synergy") - synergy).abs() < 0.04,
            "{synergy}: {}",
            share("synergy")
        );
        let total: f32 = GESTURE_WEIGHTS.iter().map(|g| g.1).sum();
        for (g, w) in GESTURE_WEIGHTS {
            let want = (1.0 - synergy) * (w / total) as f64;
            assert!(
                (share(g) - want).abs() < 0.02,
                "{synergy}, {g}: {} vs {want}",
                share(g)
            );
        }
    }
    // The synergy sampler: fingers curl together (ring and little most tightly with their
    // neighbours), and the thumb opposes as the fingers close.
    let mut rng = Rng::new(7);
    let poses: Vec<[f32; 21]> = (0..3000)
        .map(|_| HandPose::random(&mut rng, dofs, false).dofs())
        .collect();
    let curl = |f: usize| -> Vec<f64> {
        poses
            .iter()
            .map(|d| (d[5 + 4 * f] + d[7 + 4 * f] + d[8 + 4 * f]) as f64)
            .collect()
    };
    let (i, mi, r, l) = (curl(0), curl(1), curl(2), curl(3));
    let (im, mr, rl) = (pearson(&i, &mi), pearson(&mi, &r), pearson(&r, &l));
    println!("curl correlations: index-middle {im:.2}, middle-ring {mr:.2}, ring-little {rl:.2}");
    assert!(im > 0.4 && mr > 0.7 && rl > 0.7, "{im} {mr} {rl}");
    let mean: Vec<f64> = (0..poses.len())
        .map(|k| (i[k] + mi[k] + r[k] + l[k]) / 4.0)
        .collect();
    let thumb: Vec<f64> = poses.iter().map(|d| (d[0] + d[3] + d[4]) as f64).collect();
    assert!(pearson(&thumb, &mean) > 0.3, "{}", pearson(&thumb, &mean));
    // DIP follows PIP.
    let pip: Vec<f64> = poses.iter().map(|d| d[7] as f64).collect();
    let dip: Vec<f64> = poses.iter().map(|d| d[8] as f64).collect();
    assert!(pearson(&pip, &dip) > 0.9);
}
