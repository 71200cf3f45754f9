// UV position map → vertices and its backward (hand/uv.rs).
//
// uv_to_mesh: one invocation per (n, vertex): bilinear samples (align_corners=True: x = u·(R−1),
// y = (1 − v)·(R−1)) at each of the vertex's texture coordinates, averaged.
//   samples: V + 1 offsets (u32, word index into this buffer), then (u, v) f32 pairs.
//   maps: [N, 3, R, R]; out: [N, V, 3].
// uv_to_mesh_backward: one invocation per (n, texel): the gather of the transpose,
// ∂L/∂map[n, c, k] = Σ_(vertex, w) reading texel k  w · ∂L/∂vertex[n, vertex, c].
//   transpose: R² + 1 offsets (u32, word index), then (vertex u32, weight f32) pairs.
//   grad_vertices: [N, V, 3]; grad_maps: [N, 3, R, R], every element written.

struct Params {
    len: u32,      // N * V (forward) or N * R * R (backward)
    row: u32,
    res: u32,      // R
    vertices: u32, // V
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> lookup: array<u32>;
@group(0) @binding(2) var<storage, read> input: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn uv_to_mesh(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let n = i / params.vertices;
    let v = i % params.vertices;
    let res = params.res;
    let plane = res * res;
    let s = f32(res - 1u);
    let start = lookup[v];
    let end = lookup[v + 1u];
    var acc = vec3<f32>(0.0);
    let base = n * 3u * plane;
    for (var j = start; j < end; j += 2u) {
        let u = bitcast<f32>(lookup[j]);
        let t = bitcast<f32>(lookup[j + 1u]);
        let x = clamp(u * s, 0.0, s);
        let y = clamp((1.0 - t) * s, 0.0, s);
        let x0 = min(u32(floor(x)), res - 2u);
        let y0 = min(u32(floor(y)), res - 2u);
        let fx = x - f32(x0);
        let fy = y - f32(y0);
        let k = y0 * res + x0;
        for (var c = 0u; c < 3u; c++) {
            let m = base + c * plane + k;
            let top = mix(input[m], input[m + 1u], fx);
            let bottom = mix(input[m + res], input[m + res + 1u], fx);
            acc[c] += mix(top, bottom, fy);
        }
    }
    let count = f32(max((end - start) / 2u, 1u));
    let o = i * 3u;
    out[o] = acc.x / count;
    out[o + 1u] = acc.y / count;
    out[o + 2u] = acc.z / count;
}

@compute @workgroup_size(256)
fn uv_to_mesh_backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let plane = params.res * params.res;
    let n = i / plane;
    let k = i % plane;
    var acc = vec3<f32>(0.0);
    let base = n * params.vertices * 3u;
    for (var j = lookup[k]; j < lookup[k + 1u]; j += 2u) {
        let v = lookup[j];
        let w = bitcast<f32>(lookup[j + 1u]);
        let g = base + v * 3u;
        acc += w * vec3<f32>(input[g], input[g + 1u], input[g + 2u]);
    }
    let o = n * 3u * plane + k;
    out[o] = acc.x;
    out[o + plane] = acc.y;
    out[o + 2u * plane] = acc.z;
}
