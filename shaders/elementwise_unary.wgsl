// Unary element-wise kernels (ops/elementwise.rs). One invocation per element; large tensors are
// spread over a 2D grid (gpu::grid_1d), so the flat index is gid.x + gid.y * row.

struct Params {
    len: u32,
    row: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

// A numerically safe logistic: exp of a non-positive argument only.
fn sigmoid_of(v: f32) -> f32 {
    let s = 1.0 / (1.0 + exp(-abs(v)));
    return select(1.0 - s, s, v >= 0.0);
}

@compute @workgroup_size(256)
fn relu(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i < params.len {
        y[i] = max(x[i], 0.0);
    }
}

@compute @workgroup_size(256)
fn sigmoid(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i < params.len {
        y[i] = sigmoid_of(x[i]);
    }
}
