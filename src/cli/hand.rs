//! `i2uv hand` (pose a hand, write OBJ or a picture; `hand import` converts a WebXR GLB) and
//! `i2uv uvmap` (a hand's UV position map as an image).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};

use std::collections::{BTreeMap, HashMap};

use crate::cpu::Rng;
use crate::gpu::{GpuContext, Recorder, Tensor};
use crate::hand::importer::{import_glb, write_template_dir};
use crate::hand::render::{hstack, keypoint_colour, render, write_png, Drawable, View};
use crate::hand::uv::{map_shape, vertex_shape, DEFAULT_PADDING, EMPTY};
use crate::hand::{
    CropBox, FineHand, Intrinsics, MeshToUv, Placement, TemplateMesh, UvFrame, UvLayout,
};
use crate::hand::{HandModel, HandPose, HandShape, Side, NAMED_POSES};
use crate::model::weights::{write_tensor_file, Param};

/// Options of `i2uv hand`.
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct HandArgs {
    #[command(subcommand)]
    pub action: Option<HandAction>,
    #[command(flatten)]
    pub hand: PoseArgs,
}

#[derive(Subcommand, Debug)]
pub enum HandAction {
    /// Convert a WebXR hand GLB into a template directory (OBJ + rig safetensors).
    Import(ImportArgs),
}

#[derive(Args, Debug)]
pub struct ImportArgs {
    /// The GLB, e.g. package/dist/profiles/generic-hand/right.glb of @webxr-input-profiles/assets.
    #[arg(long)]
    pub glb: PathBuf,
    /// Template directory to write (generic-hand.obj, generic-hand-rig.safetensors, LICENSE).
    #[arg(long)]
    pub out: PathBuf,
    /// Licence text to copy beside the template.
    #[arg(long)]
    pub licence: Option<PathBuf>,
    /// Where the GLB comes from (kept in the rig's metadata and the OBJ header).
    #[arg(
        long,
        default_value = "@webxr-input-profiles/assets 1.0.20, dist/profiles/generic-hand/right.glb (MIT)"
    )]
    pub source: String,
}

/// What to pose: shared by `hand` and `uvmap`.
#[derive(Args, Debug, Clone)]
pub struct PoseArgs {
    /// A named pose (open, relaxed, fist, pinch, point, ok, thumbs-up, victory, spread, three,
    /// four, call, rock, grasp, sphere, tripod, key, flat, hook), a JSON file, or `random`.
    #[arg(long, default_value = "open")]
    pub pose: String,
    /// Shape: a JSON file, `random`, or `default`.
    #[arg(long, default_value = "default")]
    pub shape: String,
    /// Seed of `random` poses and shapes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// right or left (left is the mirror image).
    #[arg(long, default_value = "right")]
    pub side: String,
    /// The fine topology (each triangle split in four) with pose-dependent surface detail.
    #[arg(long)]
    pub fine: bool,
    /// A template directory instead of the built-in generic hand.
    #[arg(long)]
    pub template: Option<PathBuf>,
    /// Output: `.obj` writes the mesh, `.png` a shaded picture.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Views of a `.png` (comma-separated): palm, back, thumb, little, top, oblique.
    #[arg(long, default_value = "palm,thumb,back")]
    pub views: String,
    /// Colouring of a `.png`: `skin`, or `detail` (the fine surface detail, with --fine: blue
    /// creases, red raised nails).
    #[arg(long, default_value = "skin")]
    pub colour: String,
    /// Draw the 21 keypoints on a `.png`.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub keypoints: bool,
}

pub fn hand(args: &HandArgs) -> anyhow::Result<()> {
    match &args.action {
        Some(HandAction::Import(a)) => import(a),
        None => pose_hand(&args.hand),
    }
}

/// The model, pose, shape and side that `args` name.
pub fn resolve(args: &PoseArgs) -> anyhow::Result<(HandModel, HandPose, HandShape, Side)> {
    let model = match &args.template {
        Some(dir) => HandModel::load_dir(dir)?,
        None => HandModel::generic()?,
    };
    let mut rng = Rng::new(args.seed);
    let pose = if args.pose == "random" {
        HandPose::random(&mut rng, &model.rig.dofs, false)
    } else if NAMED_POSES.contains(&args.pose.as_str()) {
        HandPose::named(&args.pose)?
    } else if Path::new(&args.pose).exists() {
        let text = std::fs::read_to_string(&args.pose)
            .with_context(|| format!("reading {}", args.pose))?;
        HandPose::from_json(&text).with_context(|| format!("in {}", args.pose))?
    } else {
        HandPose::named(&args.pose)?
    };
    let shape = match args.shape.as_str() {
        "default" => HandShape::default(),
        "random" => HandShape::random(&mut rng),
        file => {
            let text =
                std::fs::read_to_string(file).with_context(|| format!("reading shape {file}"))?;
            HandShape::from_json(&text).with_context(|| format!("in {file}"))?
        }
    };
    let side: Side = args.side.parse()?;
    Ok((model, pose, shape, side))
}

/// A posed hand, coarse or fine: vertices (template frame), mesh, keypoints.
pub struct Made {
    pub model: HandModel,
    /// Per-vertex detail displacement (metres) of a fine hand.
    pub detail: Option<Vec<f64>>,
    pub pose: HandPose,
    pub side: Side,
    pub vertices: Vec<[f32; 3]>,
    pub mesh: TemplateMesh,
    pub keypoints: Vec<[f32; 3]>,
}

pub fn make(args: &PoseArgs) -> anyhow::Result<Made> {
    let (model, pose, shape, side) = resolve(args)?;
    let posed = model.pose(&pose, &shape, side)?;
    let (vertices, mesh, detail) = if args.fine {
        let fine = FineHand::new(&model)?;
        let v = fine.pose(&model, &pose, &shape, side, true)?;
        (
            v.clone(),
            fine.mesh_for(v, side)?,
            Some(fine.detail_offsets(&pose)),
        )
    } else {
        let v = posed.vertices.clone();
        (v.clone(), model.mesh(v, side)?, None)
    };
    Ok(Made {
        model,
        detail,
        pose,
        side,
        vertices,
        mesh,
        keypoints: posed.keypoints,
    })
}

fn pose_hand(args: &PoseArgs) -> anyhow::Result<()> {
    let Some(out) = &args.out else {
        anyhow::bail!("--out FILE.obj or FILE.png is required (or use `hand import`)");
    };
    let made = make(args)?;
    let ext = out.extension().and_then(|e| e.to_str()).unwrap_or("");
    match ext {
        "obj" => {
            let comments = vec![
                format!(
                    "i2uv hand: pose {}, shape {}, seed {}, side {:?}{}",
                    args.pose,
                    args.shape,
                    args.seed,
                    made.side,
                    if args.fine { ", fine" } else { "" }
                ),
                format!("pose JSON: {}", serde_json::to_string(&made.pose)?),
                format!(
                    "keypoints (FreiHAND order, metres): {}",
                    serde_json::to_string(&made.keypoints)?
                ),
            ];
            made.mesh.write_obj(out, &comments)?;
        }
        "png" => {
            let points: Vec<([f32; 3], [u8; 3])> = if args.keypoints {
                made.keypoints
                    .iter()
                    .enumerate()
                    .map(|(k, &p)| (p, keypoint_colour(k)))
                    .collect()
            } else {
                Vec::new()
            };
            let colours: Option<Vec<[f32; 3]>> = match (args.colour.as_str(), &made.detail) {
                ("skin", _) => None,
                ("detail", Some(d)) => Some(d.iter().map(|&x| detail_colour(x)).collect()),
                ("detail", None) => anyhow::bail!("--colour detail needs --fine"),
                (other, _) => anyhow::bail!("--colour {other}: skin or detail"),
            };
            let mut panels = Vec::new();
            for v in args.views.split(',') {
                let d = Drawable {
                    positions: &made.vertices,
                    faces: &made.mesh.faces,
                    colours: colours.as_deref(),
                };
                let view = View::named(v.trim())?;
                let view = if made.side == Side::Left {
                    // The mirror image is seen from the mirrored direction.
                    View {
                        forward: view.forward * glam::DVec3::new(-1.0, 1.0, 1.0),
                        up: view.up,
                    }
                } else {
                    view
                };
                panels.push(render(&d, &view, 360, 480, &points, &[]));
            }
            write_png(out, &hstack(&panels))?;
        }
        other => anyhow::bail!("--out must end in .obj or .png, not '.{other}'"),
    }
    println!("wrote {}", out.display());
    Ok(())
}

fn import(args: &ImportArgs) -> anyhow::Result<()> {
    let imported = import_glb(&args.glb, &args.source)?;
    let licence = match &args.licence {
        Some(p) => {
            Some(std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
        }
        None => None,
    };
    write_template_dir(&imported, &args.out, &args.source, licence.as_deref())?;
    let t = &imported.template;
    println!(
        "wrote {} ({} vertices, {} texture coordinates, {} triangles, {} joints)",
        args.out.display(),
        t.vertex_count(),
        t.uvs.len(),
        t.face_count(),
        imported.rig.joint_count()
    );
    Ok(())
}

/// Skin tone, blue where the detail cuts in (creases), red where it rises (nails); full colour
/// at 1.5 mm.
fn detail_colour(x: f64) -> [f32; 3] {
    let skin = [0.93f32, 0.76, 0.64];
    let t = (x.abs() / 1.5e-3).min(1.0) as f32;
    let target = if x < 0.0 {
        [0.15, 0.3, 0.95]
    } else {
        [0.95, 0.15, 0.1]
    };
    [0, 1, 2].map(|c| skin[c] + (target[c] - skin[c]) * t)
}

/// Options of `i2uv uvmap`.
#[derive(Args, Debug)]
pub struct UvmapArgs {
    #[command(flatten)]
    pub hand: PoseArgs,
    /// Resolution R of the R×R map.
    #[arg(long, default_value_t = 256)]
    pub res: usize,
    /// Texels of edge padding around the mask.
    #[arg(long, default_value_t = DEFAULT_PADDING)]
    pub padding: usize,
    /// Network input size S the crop is resized to (only names the crop-pixel scale).
    #[arg(long, default_value_t = 256)]
    pub input_size: usize,
    /// Also write the map, mask and camera frame as a safetensors file.
    #[arg(long)]
    pub tensor: Option<PathBuf>,
    /// Map this OBJ (any mesh with texture coordinates, e.g. a posed MANO hand) instead of
    /// posing the template: its raw vertex positions become the map, with no camera.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
}

pub fn uvmap(args: &UvmapArgs) -> anyhow::Result<()> {
    let Some(out) = &args.hand.out else {
        anyhow::bail!("--out FILE.png is required");
    };
    let (mesh, values, frame) = match &args.mesh {
        Some(path) => {
            let mesh = TemplateMesh::read_obj(path)?;
            let values = mesh.positions.clone();
            (mesh, values, None)
        }
        None => {
            let made = make(&args.hand)?;
            let (values, frame, _) = camera_values(&made)?;
            (made.mesh, values, Some(frame))
        }
    };
    let layout = UvLayout::build(&mesh, args.res, args.padding)?;
    let ctx = GpuContext::new()?;
    let op = MeshToUv::new(&ctx, &layout)?;
    let v = mesh.vertex_count();
    let flat: Vec<f32> = values.iter().flatten().copied().collect();
    let input = Tensor::from_data(&ctx, vertex_shape(1, v), &flat, "vertices")?;
    let maps = Tensor::empty(&ctx, map_shape(1, args.res), "uv map")?;
    let mut rec = Recorder::new(&ctx);
    op.record(&mut rec, &input, &maps)?;
    rec.run()?;
    let map = maps.download(&ctx)?;
    write_png(out, &uv_picture(&layout, &map))?;
    if let Some(path) = &args.tensor {
        let mut t = BTreeMap::new();
        let r = args.res;
        t.insert(
            "uv".to_string(),
            Param {
                shape: vec![1, 3, r, r],
                data: map.clone(),
            },
        );
        t.insert(
            "mask".to_string(),
            Param {
                shape: vec![1, 1, r, r],
                data: layout.mask(),
            },
        );
        t.insert(
            "vertices".to_string(),
            Param {
                shape: vec![1, v, 3],
                data: flat.clone(),
            },
        );
        let mut meta = HashMap::from([
            ("format".to_string(), "i2uv-uvmap".to_string()),
            ("input_size".to_string(), args.input_size.to_string()),
        ]);
        if let Some(frame) = &frame {
            meta.insert("frame".to_string(), serde_json::to_string(frame)?);
        }
        write_tensor_file(path, &t, meta)?;
        println!("wrote {}", path.display());
    }
    println!(
        "wrote {} (R = {}, {} texels in the mask, {} of padding)",
        out.display(),
        args.res,
        layout.covered_count(),
        layout.padding_count()
    );
    Ok(())
}

/// (UV values, frame, camera-space vertices).
pub type CameraValues = (Vec<[f32; 3]>, UvFrame, Vec<[f32; 3]>);

/// UV values of a posed hand seen by a default camera: the hand half a metre in front of a
/// 500 px camera, palm toward it, cropped around it with a 10 % margin. Returns the values, the
/// frame and the camera-space vertices.
pub fn camera_values(made: &Made) -> anyhow::Result<CameraValues> {
    let place = Placement::facing_camera(made.keypoints[0], 0.5, 0.0, 0.0);
    let cam = place.apply(&made.vertices);
    let root = place.apply(&made.keypoints[..1])[0];
    let k = Intrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: 160.0,
        cy: 160.0,
    };
    let pixels: Vec<[f64; 2]> = cam
        .iter()
        .map(|p| {
            let z = p[2] as f64;
            [k.fx * p[0] as f64 / z + k.cx, k.fy * p[1] as f64 / z + k.cy]
        })
        .collect();
    let frame = UvFrame {
        intrinsics: k,
        crop: CropBox::around(&pixels, 1.1)?,
        root_depth: root[2] as f64,
    };
    Ok((frame.to_uv_values(&cam)?, frame, cam))
}

/// The map as a picture: left, values as RGB (x, y, and z with its contrast stretched) inside
/// the mask, padding dimmed, empty texels black; right, the mask (white) and padding (grey).
/// Small maps are enlarged (nearest texel) to at least 512 pixels.
pub fn uv_picture(layout: &UvLayout, map: &[f32]) -> image::RgbImage {
    let r = layout.res;
    let plane = r * r;
    let scale = (512 / r).max(1) as u32;
    let side = r as u32 * scale;
    let mut img = image::RgbImage::from_pixel(2 * side + 8, side, image::Rgb([255, 255, 255]));
    let zs: Vec<f32> = (0..plane)
        .filter(|&k| layout.texels[k].covered)
        .map(|k| map[2 * plane + k])
        .collect();
    let (zlo, zhi) = zs
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &z| {
            (a.min(z), b.max(z))
        });
    let (xs, ys): (Vec<f32>, Vec<f32>) = (0..plane)
        .filter(|&k| layout.texels[k].covered)
        .map(|k| (map[k], map[plane + k]))
        .unzip();
    let range = |v: &[f32]| {
        v.iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            })
    };
    let ((xlo, xhi), (ylo, yhi)) = (range(&xs), range(&ys));
    let norm = |x: f32, lo: f32, hi: f32| ((x - lo) / (hi - lo).max(1e-6)).clamp(0.0, 1.0);
    for row in 0..r {
        for col in 0..r {
            let k = row * r + col;
            let t = layout.texels[k];
            let (value, mask) = if t.triangle == EMPTY {
                ([0u8; 3], [0u8; 3])
            } else {
                let c = [
                    norm(map[k], xlo, xhi),
                    norm(map[plane + k], ylo, yhi),
                    norm(map[2 * plane + k], zlo, zhi),
                ];
                let dim = if t.covered { 1.0 } else { 0.45 };
                (
                    c.map(|x| (x * dim * 255.0).round() as u8),
                    if t.covered { [255; 3] } else { [110; 3] },
                )
            };
            for dy in 0..scale {
                for dx in 0..scale {
                    let (x, y) = (col as u32 * scale + dx, row as u32 * scale + dy);
                    img.put_pixel(x, y, image::Rgb(value));
                    img.put_pixel(side + 8 + x, y, image::Rgb(mask));
                }
            }
        }
    }
    img
}
