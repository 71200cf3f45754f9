// Synthetic data, reader side (src/synth/reader.rs): packed RGBA8 pixels of a batch → the
// network's input and the masks. One invocation per (sample, pixel).
//
// pixels: [N, S, S] u32, bytes R, G, B, M (M: the mask byte, 255 hand seen, 128 hand hidden,
// 0 other). image: [N, 3, S, S], (x / 255 − mean) / std per channel (torchvision's ImageNet
// normalisation, docs/conventions.md §1). mask: [N, 1, S, S], 1 where M = 255. silhouette: [N, 1, S, S],
// 1 where M ≥ 128.

struct Params {
    len: u32,      // N * S * S
    row: u32,      // invocations per row of the dispatch grid
    plane: u32,    // S * S
    pad: u32,
    mean: vec4<f32>,
    inv_std: vec4<f32>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> pixels: array<u32>;
@group(0) @binding(2) var<storage, read_write> image: array<f32>;
@group(0) @binding(3) var<storage, read_write> mask: array<f32>;
@group(0) @binding(4) var<storage, read_write> silhouette: array<f32>;

@compute @workgroup_size(256)
fn normalize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let n = i / params.plane;
    let k = i % params.plane;
    let p = pixels[i];
    let rgb = vec3<f32>(f32(p & 255u), f32((p >> 8u) & 255u), f32((p >> 16u) & 255u)) / 255.0;
    let m = (p >> 24u) & 255u;
    let x = (rgb - params.mean.xyz) * params.inv_std.xyz;
    let o = n * 3u * params.plane + k;
    image[o] = x.x;
    image[o + params.plane] = x.y;
    image[o + 2u * params.plane] = x.z;
    mask[i] = select(0.0, 1.0, m == 255u);
    silhouette[i] = select(0.0, 1.0, m >= 128u);
}
