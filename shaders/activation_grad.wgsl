// Activation backward and small element-wise utilities (ops/activation_grad.rs).
//
// Every entry point covers a flat range of `len` elements. The dispatch has `count` invocations
// (flat index gid.x + gid.y * row, gpu::grid_1d); invocation i handles elements i, i + count,
// i + 2·count, ... (`per` of them), so neighbouring invocations touch neighbouring elements and
// every element has exactly one writer.

struct Params {
    len: u32,
    row: u32,
    count: u32,
    per: u32,
    // 0 none, 1 relu, 2 sigmoid (activation_backward only).
    act: u32,
    // 1: add to what the output holds; 0: overwrite.
    accumulate: u32,
    // accumulate: the scale of src; fill: the value.
    value: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

// dL/dx from the activation's OUTPUT y and dL/dy.
fn act_grad(act: u32, y: f32, g: f32) -> f32 {
    if act == 1u {
        return select(0.0, g, y > 0.0);
    }
    if act == 2u {
        return g * y * (1.0 - y);
    }
    return g;
}

// a = y, b = grad_y, out = grad_x.
@compute @workgroup_size(256)
fn activation_backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.count {
        return;
    }
    for (var j = 0u; j < params.per; j++) {
        let e = i + j * params.count;
        if e < params.len {
            var v = act_grad(params.act, a[e], b[e]);
            if params.accumulate != 0u {
                v += out[e];
            }
            out[e] = v;
        }
    }
}

// Bindings for the utilities below: binding 1 = src (read), binding 2 = dst (read_write).
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

// dst += value · src
@compute @workgroup_size(256)
fn accumulate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.count {
        return;
    }
    for (var j = 0u; j < params.per; j++) {
        let e = i + j * params.count;
        if e < params.len {
            dst[e] = fma(params.value, src[e], dst[e]);
        }
    }
}

// dst = src
@compute @workgroup_size(256)
fn copy(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.count {
        return;
    }
    for (var j = 0u; j < params.per; j++) {
        let e = i + j * params.count;
        if e < params.len {
            dst[e] = src[e];
        }
    }
}

// fill has a single storage binding: binding 1 = dst (read_write), set to value.
@group(0) @binding(1) var<storage, read_write> fill_dst: array<f32>;

@compute @workgroup_size(256)
fn fill(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.count {
        return;
    }
    for (var j = 0u; j < params.per; j++) {
        let e = i + j * params.count;
        if e < params.len {
            fill_dst[e] = params.value;
        }
    }
}
