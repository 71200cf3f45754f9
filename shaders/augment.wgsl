// Training augmentation (train/augment.rs): a per-sample similarity about the crop centre and a
// colour change (a permutation of the RGB channels, saturation, brightness).
//
// Per-sample coefficients live in a storage buffer `sample` of SAMPLE_STRIDE floats per sample
// (written each step by the host, so one recording replays with new draws):
//   [0..4)  A, row-major 2×2, and [4..6) b: the inverse map in pixels, src = A·dst + b
//   [6..10) M, row-major 2×2, and [10..12) t: the forward map in position units, x' = M·x + t
//   [12] zs, [13] zt: z' = zs·z + zt
//   [14..23) G, row-major 3×3, and [23..26) bias: out_c = Σ_k G[c][k] · in_k + bias_c (the colour
//            change in normalised units, ImageNet re-normalisation included)
//
// Bilinear taps sit at integer pixel coordinates (pixel centres, docs/conventions.md §3); a tap outside
// the image reads `fill` of its channel, so borders blend continuously into the fill.

struct WarpParams {
    // Invocations: output pixels N·H·W (one per pixel, all channels).
    len: u32,
    row: u32,
    h: u32,
    w: u32,
    channels: u32,
    stride: u32,
    // 1: apply the colour change (images, 3 channels); 0: plain warp (masks).
    colour: u32,
    _pad: u32,
    // Fill value of each channel (the first `channels` are used; at most 4).
    fill: vec4<f32>,
}

@group(0) @binding(0) var<uniform> wp: WarpParams;
@group(0) @binding(1) var<storage, read> sample: array<f32>;
@group(0) @binding(2) var<storage, read> src: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(256)
fn warp(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * wp.row;
    if i >= wp.len {
        return;
    }
    let plane = wp.h * wp.w;
    let p = i % plane;
    let n = i / plane;
    let ox = f32(p % wp.w);
    let oy = f32(p / wp.w);
    let s = n * wp.stride;
    let px = sample[s] * ox + sample[s + 1u] * oy + sample[s + 4u];
    let py = sample[s + 2u] * ox + sample[s + 3u] * oy + sample[s + 5u];
    let fx = floor(px);
    let fy = floor(py);
    let wx1 = px - fx;
    let wx0 = 1.0 - wx1;
    let wy1 = py - fy;
    let wy0 = 1.0 - wy1;
    // Far outside (or NaN) coordinates are clamped before the integer conversion; every tap of
    // such a pixel is then outside and reads the fill.
    let x0 = i32(clamp(fx, -2.0, f32(wp.w) + 1.0));
    let y0 = i32(clamp(fy, -2.0, f32(wp.h) + 1.0));
    let x1 = x0 + 1;
    let y1 = y0 + 1;
    // A negative coordinate wraps to a huge u32, so one comparison tests both bounds.
    let vx0 = u32(x0) < wp.w;
    let vx1 = u32(x1) < wp.w;
    let vy0 = u32(y0) < wp.h;
    let vy1 = u32(y1) < wp.h;
    let cx0 = u32(clamp(x0, 0, i32(wp.w) - 1));
    let cx1 = u32(clamp(x1, 0, i32(wp.w) - 1));
    let r0 = u32(clamp(y0, 0, i32(wp.h) - 1)) * wp.w;
    let r1 = u32(clamp(y1, 0, i32(wp.h) - 1)) * wp.w;
    let v00 = vx0 && vy0;
    let v10 = vx1 && vy0;
    let v01 = vx0 && vy1;
    let v11 = vx1 && vy1;
    let w = vec4<f32>(wx0 * wy0, wx1 * wy0, wx0 * wy1, wx1 * wy1);
    var sampled = vec4<f32>(0.0);
    for (var c = 0u; c < wp.channels; c++) {
        let fill = wp.fill[c];
        let base = (n * wp.channels + c) * plane;
        let t = vec4<f32>(
            select(fill, src[base + r0 + cx0], v00),
            select(fill, src[base + r0 + cx1], v10),
            select(fill, src[base + r1 + cx0], v01),
            select(fill, src[base + r1 + cx1], v11),
        );
        sampled[c] = w.x * t.x + w.y * t.y + w.z * t.z + w.w * t.w;
    }
    for (var c = 0u; c < wp.channels; c++) {
        var v = sampled[c];
        if wp.colour != 0u {
            let g = s + 14u + 3u * c;
            v = sample[g] * sampled.x + sample[g + 1u] * sampled.y + sample[g + 2u] * sampled.z
                + sample[s + 23u + c];
        }
        dst[(n * wp.channels + c) * plane + p] = v;
    }
}

struct PosParams {
    // Invocations: points N·P.
    len: u32,
    row: u32,
    // Points per sample, and the strides between the x/y/z components and between points.
    points: u32,
    comp_stride: u32,
    point_stride: u32,
    stride: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> pp: PosParams;
@group(0) @binding(1) var<storage, read> psample: array<f32>;
@group(0) @binding(2) var<storage, read> pos: array<f32>;
@group(0) @binding(3) var<storage, read_write> pout: array<f32>;

@compute @workgroup_size(256)
fn positions(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * pp.row;
    if i >= pp.len {
        return;
    }
    let k = i % pp.points;
    let n = i / pp.points;
    let s = n * pp.stride;
    let at = n * 3u * pp.points + k * pp.point_stride;
    let x = pos[at];
    let y = pos[at + pp.comp_stride];
    let z = pos[at + 2u * pp.comp_stride];
    pout[at] = psample[s + 6u] * x + psample[s + 7u] * y + psample[s + 10u];
    pout[at + pp.comp_stride] = psample[s + 8u] * x + psample[s + 9u] * y + psample[s + 11u];
    pout[at + 2u * pp.comp_stride] = psample[s + 12u] * z + psample[s + 13u];
}
