// Binary element-wise kernels (ops/elementwise.rs). One invocation per element; large tensors are
// spread over a 2D grid (gpu::grid_1d), so the flat index is gid.x + gid.y * row.

struct Params {
    len: u32,
    row: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn add(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i < params.len {
        out[i] = a[i] + b[i];
    }
}

@compute @workgroup_size(256)
fn add_relu(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i < params.len {
        out[i] = max(a[i] + b[i], 0.0);
    }
}
