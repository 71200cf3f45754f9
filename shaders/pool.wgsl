// Max pooling (ops/pool.rs), PyTorch semantics: padded positions are −∞, i.e. skipped; NaN wins.
// One invocation per output element, flat index gid.x + gid.y * row (gpu::grid_1d).
// The host guarantees pad ≤ kernel/2, so every window holds at least one input element.

struct Params {
    len: u32,
    row: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    kernel: u32,
    stride: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn max_pool2d(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let ox = i % params.out_w;
    let t = i / params.out_w;
    let oy = t % params.out_h;
    let plane = t / params.out_h;
    // The window clipped to the input: [y0, y1) × [x0, x1), never empty.
    let ys = i32(oy * params.stride) - i32(params.pad);
    let xs = i32(ox * params.stride) - i32(params.pad);
    let y0 = u32(max(ys, 0));
    let x0 = u32(max(xs, 0));
    let y1 = u32(min(ys + i32(params.kernel), i32(params.in_h)));
    let x1 = u32(min(xs + i32(params.kernel), i32(params.in_w)));
    let base = plane * params.in_h * params.in_w;
    var m = x[base + y0 * params.in_w + x0];
    for (var yy = y0; yy < y1; yy++) {
        let r = base + yy * params.in_w;
        for (var xx = x0; xx < x1; xx++) {
            let v = x[r + xx];
            if v > m || v != v {
                m = v;
            }
        }
    }
    y[i] = m;
}
