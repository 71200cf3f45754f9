// Batch norm with batch statistics, forward and backward (ops/batch_norm_train.rs).
//
// Reductions are deterministic: the host splits every channel plane (n, c) into `segs`
// segments of `seg_len` elements; invocation i = (c·N + n)·segs + s sums its segment in order
// into partials[i] (first sum) and partials[P + i] (second sum, P = C·N·segs). One invocation
// per channel then adds its N·segs partials in order. No atomics, and no workgroup memory: on
// a CPU driver a barrier costs far more than a short serial loop (a tree over workgroup memory
// here was much slower).
//
// Statistics are taken about a per-channel shift K = x[n = 0, c, 0, 0] (sums of x − K and
// (x − K)²), which avoids the cancellation of E[x²] − E[x]² when |mean| ≫ std.
//
// The element-wise kernels cover each plane with `segs_e` invocations, invocation s of plane p
// handling elements s, s + segs_e, ... (`per_e` of them), as shaders/batch_norm.wgsl does.
//
// `stats` / `stat2` hold the statistics the kernel normalises with: in train mode the saved
// batch mean and 1/sqrt(var + eps) (frozen = 0), in frozen mode running_mean and running_var
// (frozen = 1, the inverse std is computed here).

const WG: u32 = 256u;
// Epilogue of the forward: 0 none, 1 relu, 2 sigmoid.
const ACT: u32 = 0u;
// 1 when the forward adds a residual / the backward writes its gradient.
const RESIDUAL: u32 = 0u;
// 1: planes of a multiple of 4 values, which the element-wise passes read and write as vec4s
// (every storage access is a loop over the lanes on lavapipe); `plane`, `seg_len` and `per_e`
// then count vec4s.
const V4: u32 = 0u;
const LANES: u32 = 1u + 3u * V4;

// #if V4
alias T = vec4<f32>;

fn hsum(v: T) -> f32 {
    return (v.x + v.y) + (v.z + v.w);
}

fn first(v: T) -> f32 {
    return v.x;
}
// #else
alias T = f32;

fn hsum(v: T) -> f32 {
    return v;
}

fn first(v: T) -> f32 {
    return v;
}
// #endif

struct Params {
    batch: u32,
    channels: u32,
    plane: u32,
    // Reductions: segments per plane and their length.
    segs: u32,
    seg_len: u32,
    // Element-wise kernels: invocations per plane, elements per invocation, invocations in all,
    // invocations per grid row.
    segs_e: u32,
    per_e: u32,
    len_e: u32,
    row: u32,
    frozen: u32,
    accumulate_x: u32,
    accumulate_res: u32,
    eps: f32,
    momentum: f32,
    // N·H·W as f32 and N·H·W / (N·H·W − 1) (Bessel's correction of the running variance).
    count: f32,
    unbias: f32,
    // Reductions: invocations (C·N·segs) and invocations per grid row.
    len_r: u32,
    row_r: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;

// The segment of reduction invocation i: its plane's first element, and its element range.
struct Segment {
    c: u32,
    base: u32,
    start: u32,
    end: u32,
}

fn segment(i: u32) -> Segment {
    let s = i % params.segs;
    let n = (i / params.segs) % params.batch;
    let c = i / (params.segs * params.batch);
    let start = s * params.seg_len;
    return Segment(c, (n * params.channels + c) * params.plane, start, min(start + params.seg_len, params.plane));
}

fn act_grad(y: T, g: T) -> T {
    if ACT == 1u {
        return select(T(0.0), g, y > T(0.0));
    }
    if ACT == 2u {
        return g * y * (T(1.0) - y);
    }
    return g;
}

// ---- forward statistics ---------------------------------------------------------------------

@group(0) @binding(1) var<storage, read> fs_x: array<T>;
@group(0) @binding(2) var<storage, read_write> fs_partials: array<f32>;

@compute @workgroup_size(WG)
fn bn_stats_partial(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_r;
    if i >= params.len_r {
        return;
    }
    let g = segment(i);
    let shift = first(fs_x[g.c * params.plane]);
    var a = T(0.0);
    var b = T(0.0);
    for (var e = g.base + g.start; e < g.base + g.end; e++) {
        let d = fs_x[e] - T(shift);
        a += d;
        b = fma(d, d, b);
    }
    fs_partials[i] = hsum(a);
    fs_partials[params.len_r + i] = hsum(b);
}

@group(0) @binding(1) var<storage, read> ff_x: array<f32>;
@group(0) @binding(2) var<storage, read> ff_partials: array<f32>;
@group(0) @binding(3) var<storage, read_write> ff_mean: array<f32>;
@group(0) @binding(4) var<storage, read_write> ff_invstd: array<f32>;
@group(0) @binding(5) var<storage, read_write> ff_running_mean: array<f32>;
@group(0) @binding(6) var<storage, read_write> ff_running_var: array<f32>;

@compute @workgroup_size(64)
fn bn_stats_finalize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.x;
    if c >= params.channels {
        return;
    }
    let parts = params.batch * params.segs;
    let p = params.channels * parts;
    var a = 0.0;
    var b = 0.0;
    for (var k = c * parts; k < (c + 1u) * parts; k++) {
        a += ff_partials[k];
        b += ff_partials[p + k];
    }
    let d = a / params.count;
    let mean = ff_x[c * params.plane * LANES] + d;
    let var_b = max(b / params.count - d * d, 0.0);
    ff_mean[c] = mean;
    ff_invstd[c] = 1.0 / sqrt(var_b + params.eps);
    let m = params.momentum;
    ff_running_mean[c] = (1.0 - m) * ff_running_mean[c] + m * mean;
    ff_running_var[c] = (1.0 - m) * ff_running_var[c] + m * (var_b * params.unbias);
}

// ---- forward apply: y = act((x − mean)·invstd·gamma + beta (+ residual)) ------------------

@group(0) @binding(1) var<storage, read> fa_x: array<T>;
@group(0) @binding(2) var<storage, read> fa_residual: array<T>;
@group(0) @binding(3) var<storage, read> fa_stats: array<f32>;
@group(0) @binding(4) var<storage, read> fa_stat2: array<f32>;
@group(0) @binding(5) var<storage, read> fa_gamma: array<f32>;
@group(0) @binding(6) var<storage, read> fa_beta: array<f32>;
@group(0) @binding(7) var<storage, read_write> fa_y: array<T>;

fn invstd_of(v: f32) -> f32 {
    if params.frozen != 0u {
        return 1.0 / sqrt(v + params.eps);
    }
    return v;
}

@compute @workgroup_size(256)
fn bn_apply(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len_e {
        return;
    }
    let p = i / params.segs_e;
    let s = i % params.segs_e;
    let c = p % params.channels;
    // (x − mean)·scale + beta rather than x·scale + shift: exact subtraction of close values
    // keeps the precision when |mean| ≫ std.
    let mean = fa_stats[c];
    let scale = fa_gamma[c] * invstd_of(fa_stat2[c]);
    let beta = fa_beta[c];
    let base = p * params.plane;
    for (var j = 0u; j < params.per_e; j++) {
        let e = base + s + j * params.segs_e;
        if s + j * params.segs_e < params.plane {
            var v = fma(fa_x[e] - T(mean), T(scale), T(beta));
            if RESIDUAL != 0u {
                v += fa_residual[e];
            }
            if ACT == 1u {
                v = max(v, T(0.0));
            } else if ACT == 2u {
                v = T(1.0) / (T(1.0) + exp(-v));
            }
            fa_y[e] = v;
        }
    }
}

// ---- backward reductions: Σ dz and Σ dz·x̂ per channel, dz = dL/d(pre-activation) ----------

@group(0) @binding(1) var<storage, read> bp_x: array<T>;
@group(0) @binding(2) var<storage, read> bp_y: array<T>;
@group(0) @binding(3) var<storage, read> bp_dy: array<T>;
@group(0) @binding(4) var<storage, read> bp_stats: array<f32>;
@group(0) @binding(5) var<storage, read> bp_stat2: array<f32>;
@group(0) @binding(6) var<storage, read_write> bp_partials: array<f32>;
// dL/dresidual = dz (RESIDUAL = 1 only; otherwise a dummy).
@group(0) @binding(7) var<storage, read_write> bp_dres: array<T>;

@compute @workgroup_size(WG)
fn bn_grad_partial(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_r;
    if i >= params.len_r {
        return;
    }
    let g = segment(i);
    let mean = bp_stats[g.c];
    let invstd = invstd_of(bp_stat2[g.c]);
    var a = T(0.0);
    var b = T(0.0);
    for (var k = g.base + g.start; k < g.base + g.end; k++) {
        let dz = act_grad(bp_y[k], bp_dy[k]);
        let xh = (bp_x[k] - T(mean)) * invstd;
        a += dz;
        b = fma(dz, xh, b);
        if RESIDUAL != 0u {
            if params.accumulate_res != 0u {
                bp_dres[k] += dz;
            } else {
                bp_dres[k] = dz;
            }
        }
    }
    bp_partials[i] = hsum(a);
    bp_partials[params.len_r + i] = hsum(b);
}

// Per channel: dbeta = Σ dz, dgamma = Σ dz·x̂, and the coefficients of dx:
// coef = [gamma·invstd, dbeta / M, dgamma / M] in train mode, [gamma·invstd, 0, 0] frozen.
@group(0) @binding(1) var<storage, read> bf_partials: array<f32>;
@group(0) @binding(2) var<storage, read> bf_gamma: array<f32>;
@group(0) @binding(3) var<storage, read> bf_stat2: array<f32>;
@group(0) @binding(4) var<storage, read_write> bf_dgamma: array<f32>;
@group(0) @binding(5) var<storage, read_write> bf_dbeta: array<f32>;
@group(0) @binding(6) var<storage, read_write> bf_coef: array<f32>;

@compute @workgroup_size(64)
fn bn_grad_finalize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.x;
    if c >= params.channels {
        return;
    }
    let parts = params.batch * params.segs;
    let p = params.channels * parts;
    var a = 0.0;
    var b = 0.0;
    for (var k = c * parts; k < (c + 1u) * parts; k++) {
        a += bf_partials[k];
        b += bf_partials[p + k];
    }
    bf_dbeta[c] = a;
    bf_dgamma[c] = b;
    let ch = params.channels;
    bf_coef[c] = bf_gamma[c] * invstd_of(bf_stat2[c]);
    if params.frozen != 0u {
        bf_coef[ch + c] = 0.0;
        bf_coef[2u * ch + c] = 0.0;
    } else {
        bf_coef[ch + c] = a / params.count;
        bf_coef[2u * ch + c] = b / params.count;
    }
}

// dx = coef0·(dz − coef1 − x̂·coef2)
@group(0) @binding(1) var<storage, read> bi_x: array<T>;
@group(0) @binding(2) var<storage, read> bi_y: array<T>;
@group(0) @binding(3) var<storage, read> bi_dy: array<T>;
@group(0) @binding(4) var<storage, read> bi_stats: array<f32>;
@group(0) @binding(5) var<storage, read> bi_stat2: array<f32>;
@group(0) @binding(6) var<storage, read> bi_coef: array<f32>;
@group(0) @binding(7) var<storage, read_write> bi_dx: array<T>;

@compute @workgroup_size(256)
fn bn_grad_input(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len_e {
        return;
    }
    let p = i / params.segs_e;
    let s = i % params.segs_e;
    let ch = params.channels;
    let c = p % ch;
    let mean = bi_stats[c];
    let invstd = invstd_of(bi_stat2[c]);
    let k0 = bi_coef[c];
    let k1 = bi_coef[ch + c];
    let k2 = bi_coef[2u * ch + c];
    let base = p * params.plane;
    for (var j = 0u; j < params.per_e; j++) {
        let e = base + s + j * params.segs_e;
        if s + j * params.segs_e < params.plane {
            let dz = act_grad(bi_y[e], bi_dy[e]);
            let xh = (bi_x[e] - T(mean)) * invstd;
            var v = k0 * (dz - T(k1) - xh * k2);
            if params.accumulate_x != 0u {
                v += bi_dx[e];
            }
            bi_dx[e] = v;
        }
    }
}
