// The paper's UV-map losses, values and gradient (train/loss.rs).
//
// Maps are [N, 3, R, R], the mask M is [1, 1, R, R] (broadcast over N and channels), vertices
// [N, V, 3]. With d = P − G:
//   E_UV    = Σ M·|d| · inv_uv                                  inv_uv = 1 / (3·N·ΣM)
//   E_grad  = Σ_u-pairs w·|d[c+1] − d[c]| · inv_u + Σ_v-pairs w·|d[r+1] − d[r]| · inv_v,
//             w = M·M of the pair, inv_u = 1 / (3·N·Σw_u), inv_v likewise
//   E_verts = Σ |uv_to_mesh(P) − V_gt| · inv_verts               inv_verts = 1 / (3·N·V)
//   E_joints = Σ |R·(uv_to_mesh(P) − V_gt)| · inv_joints         inv_joints = 1 / (3·N·J)
// with R the [J, V] keypoint regressor: the keypoints of the prediction against those of the
// ground-truth mesh, so the labels need no keypoints of their own.
// (ΔP − ΔG = Δd.) Every reduction is a fixed-order sum: loss_rows gives one invocation a whole
// (n, row) of the map, loss_joints one keypoint, loss_verts one vertex, loss_reduce one workgroup sums those partials in
// contiguous chunks and then the chunk sums in order. No atomics: results are bit-identical run
// to run.

struct Params {
    len: u32,        // invocations of this dispatch
    row: u32,        // invocations per row of the dispatch grid (gpu::grid_1d)
    batch: u32,      // N
    res: u32,        // R
    vertices: u32,   // V
    accumulate: u32, // loss_grad_map: 1 = add to grad_pred, 0 = overwrite
    slot: u32,       // loss_reduce: terms[4·slot .. 4·slot + 4]
    joints: u32,     // J, the regressor's rows
    inv_uv: f32,
    inv_u: f32,
    inv_v: f32,
    inv_verts: f32,
    w_uv: f32,
    w_grad: f32,
    w_verts: f32,
    w_joints: f32,
    inv_joints: f32,
}

@group(0) @binding(0) var<uniform> params: Params;

// ---- loss_rows: partial sums per (n, r): partials[(n·R + r)·3 + {0: uv, 1: u pairs, 2: v pairs}].

@group(0) @binding(1) var<storage, read> rows_mask: array<f32>;
@group(0) @binding(2) var<storage, read> rows_pred: array<f32>;
@group(0) @binding(3) var<storage, read> rows_gt: array<f32>;
@group(0) @binding(4) var<storage, read_write> rows_out: array<f32>;

@compute @workgroup_size(64)
fn loss_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let res = params.res;
    let plane = res * res;
    let n = i / res;
    let r = i % res;
    let has_below = r + 1u < res;
    var s_uv = 0.0;
    var s_u = 0.0;
    var s_v = 0.0;
    for (var ch = 0u; ch < 3u; ch++) {
        let base = (n * 3u + ch) * plane + r * res;
        var d_prev = 0.0;
        var m_prev = 0.0;
        for (var c = 0u; c < res; c++) {
            let k = r * res + c;
            let m = rows_mask[k];
            let d = rows_pred[base + c] - rows_gt[base + c];
            s_uv += m * abs(d);
            if c > 0u {
                s_u += m_prev * m * abs(d - d_prev);
            }
            if has_below {
                let mb = rows_mask[k + res];
                let db = rows_pred[base + c + res] - rows_gt[base + c + res];
                s_v += m * mb * abs(db - d);
            }
            d_prev = d;
            m_prev = m;
        }
    }
    rows_out[i * 3u] = s_uv;
    rows_out[i * 3u + 1u] = s_u;
    rows_out[i * 3u + 2u] = s_v;
}

// ---- loss_joints: per (n, j): e = R[j]·(V_pred − V_gt) per channel; sign(e) for loss_verts,
// partial Σ_c |e|.

@group(0) @binding(1) var<storage, read> joints_pred: array<f32>;
@group(0) @binding(2) var<storage, read> joints_gt: array<f32>;
@group(0) @binding(3) var<storage, read> joints_regressor: array<f32>;
@group(0) @binding(4) var<storage, read_write> joints_sign: array<f32>;
@group(0) @binding(5) var<storage, read_write> joints_out: array<f32>;

@compute @workgroup_size(64)
fn loss_joints(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let nv = params.vertices;
    let n = i / params.joints;
    let j = i % params.joints;
    var e = vec3<f32>(0.0);
    for (var v = 0u; v < nv; v++) {
        let w = joints_regressor[j * nv + v];
        if w != 0.0 {
            let o = (n * nv + v) * 3u;
            e += w * vec3<f32>(
                joints_pred[o] - joints_gt[o],
                joints_pred[o + 1u] - joints_gt[o + 1u],
                joints_pred[o + 2u] - joints_gt[o + 2u],
            );
        }
    }
    let s = sign(e);
    joints_sign[i * 3u] = s.x;
    joints_sign[i * 3u + 1u] = s.y;
    joints_sign[i * 3u + 2u] = s.z;
    joints_out[i] = abs(e.x) + abs(e.y) + abs(e.z);
}

// ---- loss_verts: per (n, v): ∂L/∂vertex = λ_verts·inv_verts·sign(d)
// + λ_joints·inv_joints·Σ_j R[j, v]·sign(e_j) (loss_joints ran before), partial Σ_c |d|.

@group(0) @binding(1) var<storage, read> verts_pred: array<f32>;
@group(0) @binding(2) var<storage, read> verts_gt: array<f32>;
@group(0) @binding(3) var<storage, read_write> verts_grad: array<f32>;
@group(0) @binding(4) var<storage, read_write> verts_out: array<f32>;
@group(0) @binding(5) var<storage, read> verts_regressor: array<f32>;
@group(0) @binding(6) var<storage, read> verts_joint_sign: array<f32>;

@compute @workgroup_size(256)
fn loss_verts(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let nv = params.vertices;
    let n = i / nv;
    let v = i % nv;
    var from_joints = vec3<f32>(0.0);
    for (var j = 0u; j < params.joints; j++) {
        let w = verts_regressor[j * nv + v];
        if w != 0.0 {
            let o = (n * params.joints + j) * 3u;
            from_joints += w * vec3<f32>(
                verts_joint_sign[o],
                verts_joint_sign[o + 1u],
                verts_joint_sign[o + 2u],
            );
        }
    }
    from_joints *= params.w_joints * params.inv_joints;
    let scale = params.w_verts * params.inv_verts;
    var s = 0.0;
    for (var c = 0u; c < 3u; c++) {
        let d = verts_pred[i * 3u + c] - verts_gt[i * 3u + c];
        s += abs(d);
        verts_grad[i * 3u + c] = scale * sign(d) + from_joints[c];
    }
    verts_out[i] = s;
}

// ---- loss_grad_map: per (n, texel): ∂L/∂P of the weighted E_UV and E_grad, plus the
// uv_to_mesh backward of E_verts (map_verts), plus map_grad when accumulating. (Strips of several
// texels per invocation sharing the neighbour loads are slower on lavapipe.)

@group(0) @binding(1) var<storage, read> map_mask: array<f32>;
@group(0) @binding(2) var<storage, read> map_pred: array<f32>;
@group(0) @binding(3) var<storage, read> map_gt: array<f32>;
@group(0) @binding(4) var<storage, read> map_verts: array<f32>;
@group(0) @binding(5) var<storage, read_write> map_grad: array<f32>;

fn diff_at(o: u32) -> f32 {
    return map_pred[o] - map_gt[o];
}

@compute @workgroup_size(256)
fn loss_grad_map(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let res = params.res;
    let plane = res * res;
    let n = i / plane;
    let k = i % plane;
    let r = k / res;
    let c = k % res;
    let m = map_mask[k];
    let s_uv = params.w_uv * params.inv_uv * m;
    let s_u = params.w_grad * params.inv_u;
    let s_v = params.w_grad * params.inv_v;
    for (var ch = 0u; ch < 3u; ch++) {
        let o = (n * 3u + ch) * plane + k;
        let d = diff_at(o);
        var g = s_uv * sign(d);
        // Pairs (c − 1, c) and (c, c + 1) along u; (r − 1, r) and (r, r + 1) along v.
        var gu = 0.0;
        if c > 0u {
            gu += map_mask[k - 1u] * m * sign(d - diff_at(o - 1u));
        }
        if c + 1u < res {
            gu -= m * map_mask[k + 1u] * sign(diff_at(o + 1u) - d);
        }
        var gv = 0.0;
        if r > 0u {
            gv += map_mask[k - res] * m * sign(d - diff_at(o - res));
        }
        if r + 1u < res {
            gv -= m * map_mask[k + res] * sign(diff_at(o + res) - d);
        }
        g += s_u * gu + s_v * gv + map_verts[o];
        if params.accumulate != 0u {
            g += map_grad[o];
        }
        map_grad[o] = g;
    }
}

// ---- loss_reduce: one workgroup; terms[4·slot ..] = (E_UV, E_grad, E_verts, E_joints),
// unweighted. len = N·R (rows of red_rows); N·V vertex partials in red_verts, N·J keypoint
// partials in red_joints.

const REDUCE: u32 = 64u;

@group(0) @binding(1) var<storage, read> red_rows: array<f32>;
@group(0) @binding(2) var<storage, read> red_verts: array<f32>;
@group(0) @binding(3) var<storage, read> red_joints: array<f32>;
@group(0) @binding(4) var<storage, read_write> red_terms: array<f32>;

var<workgroup> chunk: array<vec4<f32>, REDUCE>;
var<workgroup> chunk_joints: array<f32, REDUCE>;

@compute @workgroup_size(REDUCE)
fn loss_reduce(@builtin(local_invocation_index) t: u32) {
    let rows = params.len;
    let verts = params.batch * params.vertices;
    let joints = params.batch * params.joints;
    let rows_per = (rows + REDUCE - 1u) / REDUCE;
    let verts_per = (verts + REDUCE - 1u) / REDUCE;
    let joints_per = (joints + REDUCE - 1u) / REDUCE;
    var acc = vec4<f32>(0.0);
    let r_end = min((t + 1u) * rows_per, rows);
    for (var j = t * rows_per; j < r_end; j++) {
        acc += vec4<f32>(red_rows[j * 3u], red_rows[j * 3u + 1u], red_rows[j * 3u + 2u], 0.0);
    }
    let v_end = min((t + 1u) * verts_per, verts);
    for (var j = t * verts_per; j < v_end; j++) {
        acc.w += red_verts[j];
    }
    var acc_joints = 0.0;
    let j_end = min((t + 1u) * joints_per, joints);
    for (var j = t * joints_per; j < j_end; j++) {
        acc_joints += red_joints[j];
    }
    chunk[t] = acc;
    chunk_joints[t] = acc_joints;
    workgroupBarrier();
    if t == 0u {
        var total = vec4<f32>(0.0);
        var total_joints = 0.0;
        for (var j = 0u; j < REDUCE; j++) {
            total += chunk[j];
            total_joints += chunk_joints[j];
        }
        let o = params.slot * 4u;
        red_terms[o] = total.x * params.inv_uv;
        red_terms[o + 1u] = total.y * params.inv_u + total.z * params.inv_v;
        red_terms[o + 2u] = total.w * params.inv_verts;
        red_terms[o + 3u] = total_joints * params.inv_joints;
    }
}
