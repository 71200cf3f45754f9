// Pre-processing of one photo for the network (infer/preprocess.rs): crop, resize, mirror and
// ImageNet normalisation in one pass.
//
// The source image is W × H RGBA8, one pixel per u32 (R in the low byte), already in [0, 255]
// sRGB as the photo stores it (the network sees what torchvision's ToTensor gives: value / 255).
// Output texel (r, c) of the S × S crop samples source pixel (x0 + c'·k, y0 + r·k) with
// k = size / S and c' = S − 1 − c for a mirrored (left) hand, else c; integer pixel coordinates at
// pixel centres (hand/camera.rs). Bilinear, with zeros outside the image. Output NCHW f32:
// (v − mean) / std per channel. Invocation i = gid.x + gid.y * row is the output texel r·S + c
// of batch item `item`.

struct Params {
    len: u32,
    row: u32,
    width: u32,
    height: u32,
    size: u32,
    mirror: u32,
    item: u32,
    _pad: u32,
    x0: f32,
    y0: f32,
    step: f32,
    _pad2: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> image: array<u32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

fn texel(x: i32, y: i32) -> vec3<f32> {
    if x < 0 || y < 0 || x >= i32(params.width) || y >= i32(params.height) {
        return vec3<f32>(0.0);
    }
    let p = image[u32(y) * params.width + u32(x)];
    return vec3<f32>(f32(p & 255u), f32((p >> 8u) & 255u), f32((p >> 16u) & 255u)) / 255.0;
}

@compute @workgroup_size(256)
fn preprocess(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let s = params.size;
    let r = i / s;
    var c = i % s;
    if params.mirror != 0u {
        c = s - 1u - c;
    }
    let sx = params.x0 + f32(c) * params.step;
    let sy = params.y0 + f32(r) * params.step;
    let fx = floor(sx);
    let fy = floor(sy);
    let ax = sx - fx;
    let ay = sy - fy;
    let ix = i32(fx);
    let iy = i32(fy);
    let v = texel(ix, iy) * (1.0 - ax) * (1.0 - ay) + texel(ix + 1, iy) * ax * (1.0 - ay)
        + texel(ix, iy + 1) * (1.0 - ax) * ay + texel(ix + 1, iy + 1) * ax * ay;
    let mean = vec3<f32>(0.485, 0.456, 0.406);
    let stdev = vec3<f32>(0.229, 0.224, 0.225);
    let n = (v - mean) / stdev;
    let plane = s * s;
    let base = params.item * 3u * plane;
    out[base + i] = n.x;
    out[base + plane + i] = n.y;
    out[base + 2u * plane + i] = n.z;
}
