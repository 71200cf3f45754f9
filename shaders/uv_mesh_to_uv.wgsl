// mesh → UV position map (hand/uv.rs). One invocation per (sample n, texel k): the texel's
// precomputed triangle corners and barycentrics (built once per template and R on the CPU, the
// rasterisation of the UV layout with edge padding) interpolate the vertex values.
//
// table: 6 words per texel: v0, v1, v2 (u32; v0 = 0xffffffff for an empty texel), b0, b1, b2.
// vertices: [N, V, 3]; out: [N, 3, R, R], every texel written (empty ones 0).

struct Params {
    len: u32,      // N * R * R
    row: u32,      // invocations per row of the dispatch grid
    plane: u32,    // R * R
    vertices: u32, // V
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> table: array<u32>;
@group(0) @binding(2) var<storage, read> vertices: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn mesh_to_uv(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let n = i / params.plane;
    let k = i % params.plane;
    let o = (n * 3u) * params.plane + k;
    let v0 = table[6u * k];
    if v0 == 0xffffffffu {
        out[o] = 0.0;
        out[o + params.plane] = 0.0;
        out[o + 2u * params.plane] = 0.0;
        return;
    }
    let v1 = table[6u * k + 1u];
    let v2 = table[6u * k + 2u];
    let b = vec3<f32>(
        bitcast<f32>(table[6u * k + 3u]),
        bitcast<f32>(table[6u * k + 4u]),
        bitcast<f32>(table[6u * k + 5u]),
    );
    let base = n * params.vertices * 3u;
    for (var c = 0u; c < 3u; c++) {
        let x = vec3<f32>(
            vertices[base + v0 * 3u + c],
            vertices[base + v1 * 3u + c],
            vertices[base + v2 * 3u + c],
        );
        out[o + c * params.plane] = dot(b, x);
    }
}
