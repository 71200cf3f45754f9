//! `i2uv hand` and `i2uv uvmap` from the command line.

use std::process::Command;

use i2uv::hand::{HandModel, HandPose, TemplateMesh};

fn i2uv(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_i2uv"))
        .args(args)
        .output()
        .expect("the binary runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn tmp(name: &str) -> String {
    let dir = std::env::temp_dir().join(format!("i2uv-hand-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name).display().to_string()
}

#[test]
fn hand_writes_posed_obj_files_that_read_back() {
    let model = HandModel::generic().unwrap();
    let obj = tmp("fist.obj");
    let (ok, text) = i2uv(&["hand", "--pose", "fist", "--seed", "3", "--out", &obj]);
    assert!(ok, "{text}");
    let m = TemplateMesh::read_obj(std::path::Path::new(&obj)).unwrap();
    assert_eq!(m.faces, model.template.faces);
    assert_eq!(m.uvs, model.template.uvs);
    // A JSON pose, a left hand, the fine topology.
    let json = tmp("pose.json");
    std::fs::write(&json, HandPose::named("point").unwrap().to_json()).unwrap();
    let fine = tmp("left.obj");
    let (ok, text) = i2uv(&[
        "hand", "--pose", &json, "--side", "left", "--fine", "--out", &fine,
    ]);
    assert!(ok, "{text}");
    let f = TemplateMesh::read_obj(std::path::Path::new(&fine)).unwrap();
    assert_eq!(f.face_count(), 4 * model.template.face_count());
    let (ok, text) = i2uv(&[
        "hand",
        "--pose",
        "random",
        "--shape",
        "random",
        "--out",
        &tmp("r.png"),
    ]);
    assert!(ok, "{text}");
}

#[test]
fn bad_arguments_are_clear_errors() {
    let (ok, text) = i2uv(&["hand", "--pose", "wave", "--out", &tmp("x.obj")]);
    assert!(!ok && text.contains("unknown pose 'wave'"), "{text}");
    let (ok, text) = i2uv(&["hand", "--side", "middle", "--out", &tmp("x.obj")]);
    assert!(!ok && text.contains("side 'middle'"), "{text}");
    let (ok, text) = i2uv(&["hand", "--out", &tmp("x.stl")]);
    assert!(!ok && text.contains(".obj or .png"), "{text}");
    let bad = tmp("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let (ok, text) = i2uv(&["uvmap", "--mesh", &bad, "--out", &tmp("x.png")]);
    assert!(!ok && text.contains("line 4"), "{text}");
}

#[test]
fn uvmap_writes_a_picture_and_tensors() {
    let png = tmp("uv.png");
    let st = tmp("uv.safetensors");
    let (ok, text) = i2uv(&[
        "uvmap", "--pose", "ok", "--res", "48", "--out", &png, "--tensor", &st,
    ]);
    assert!(ok, "{text}");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    let (meta, t) = i2uv::model::weights::read_tensor_file(std::path::Path::new(&st)).unwrap();
    assert_eq!(t["uv"].shape, vec![1, 3, 48, 48]);
    assert_eq!(t["mask"].shape, vec![1, 1, 48, 48]);
    assert!(meta.unwrap()["frame"].contains("root_depth"));
    // Inside the mask, x and y lie in the crop (0..1) and the wrist-relative depth near 0.5.
    let (uv, mask) = (&t["uv"].data, &t["mask"].data);
    let plane = 48 * 48;
    for k in (0..plane).filter(|&k| mask[k] == 1.0) {
        assert!(uv[k] > 0.0 && uv[k] < 1.0 && uv[plane + k] > 0.0 && uv[plane + k] < 1.0);
        assert!((uv[2 * plane + k] - 0.5).abs() < 0.5);
    }
}
