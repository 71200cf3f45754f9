// Inference batch norm (ops/batch_norm.rs): y = x·scale[c] + shift[c].
//
// Each channel plane is covered by `segs` invocations; invocation s of plane p writes elements
// s, s + segs, s + 2·segs, ... (`per` of them), so the channel's scale and shift are loaded once
// per invocation and neighbouring invocations touch neighbouring elements. The invocation index
// is gid.x + gid.y * row (gpu::grid_1d): i = p · segs + s.

struct Params {
    len: u32,
    row: u32,
    plane: u32,
    channels: u32,
    segs: u32,
    per: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> scale: array<f32>;
@group(0) @binding(3) var<storage, read> shift: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn batch_norm(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let p = i / params.segs;
    let s = i % params.segs;
    let c = p % params.channels;
    let a = scale[c];
    let b = shift[c];
    let base = p * params.plane;
    for (var j = 0u; j < params.per; j++) {
        let e = s + j * params.segs;
        if e < params.plane {
            y[base + e] = fma(x[base + e], a, b);
        }
    }
}
