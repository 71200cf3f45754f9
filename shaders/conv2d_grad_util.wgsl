// The small kernels of conv training (ops/conv2d_grad.rs): packing the OIHW weights for the
// forward kernel (conv2d.wgsl), plain or transposed and flipped for the input gradient; the zero
// insertion that turns a stride-2 input gradient into a stride-1 conv; the split of a gradient
// along C into the concatenated inputs (overwrite or add); a simple weight-gradient kernel for
// shapes the vectorised one (conv2d_grad.wgsl) does not take; the bias gradient; and the fixed-
// order sum of per-chunk partial results. Every output element is written by one invocation.

const WG: u32 = 64u;
const KS: u32 = 3u;
const STRIDE: u32 = 1u;
const PAD: u32 = 1u;

// ---------------------------------------------------------------------------------------------
// Packing: packed[((cb * cin + ci) * KK + t) * cob + j] = weight of output channel cb * cob + j,
// input channel ci, tap t (0 where the channel is padding). For the input gradient the packed
// conv maps cout channels to cin ones (cin_p = original cout, cout_p = original cin) and reads
// W[co = ci_p][ci = co_p][k-1-ky][k-1-kx].

struct PackParams {
    len: u32,
    row: u32,
    cout: u32,
    cin: u32,
    kk: u32,
    cob: u32,
    transpose: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> pk: PackParams;
@group(0) @binding(1) var<storage, read> pk_w: array<f32>;
@group(0) @binding(2) var<storage, read_write> pk_out: array<vec4<f32>>;

// Weight of packed output channel co (zero past cout), input channel ci, tap t.
fn pk_weight(co: u32, ci: u32, t: u32) -> f32 {
    let c = min(co, pk.cout - 1u);
    var v: f32;
    if pk.transpose == 1u {
        v = pk_w[(ci * pk.cout + c) * pk.kk + (pk.kk - 1u - t)];
    } else {
        v = pk_w[(c * pk.cin + ci) * pk.kk + t];
    }
    return select(0.0, v, co < pk.cout);
}

// One invocation per 4 consecutive packed values (cob is a multiple of 4): one vec4 store, as
// every storage access costs a loop over the lanes on lavapipe.
@compute @workgroup_size(WG)
fn pack(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.x + gid.y * pk.row;
    if g >= pk.len {
        return;
    }
    let quads = pk.cob / 4u;
    let block = g / quads;
    let t = block % pk.kk;
    let ci = (block / pk.kk) % pk.cin;
    let co = (block / (pk.kk * pk.cin)) * pk.cob + (g % quads) * 4u;
    pk_out[g] = vec4<f32>(
        pk_weight(co, ci, t),
        pk_weight(co + 1u, ci, t),
        pk_weight(co + 2u, ci, t),
        pk_weight(co + 3u, ci, t),
    );
}

// The bias into the shifts of the forward epilogue (which start at float `at`).
struct BiasParams {
    len: u32,
    row: u32,
    at: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> bp: BiasParams;
@group(0) @binding(1) var<storage, read> bp_bias: array<f32>;
@group(0) @binding(2) var<storage, read_write> bp_epi: array<f32>;

@compute @workgroup_size(WG)
fn bias_shift(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * bp.row;
    if i >= bp.len {
        return;
    }
    bp_epi[bp.at + i] = bp_bias[i];
}

// ---------------------------------------------------------------------------------------------
// Zero insertion: z[n, c, t, u] = dy[n, c, t / S, u / S] where t and u are multiples of S (and
// inside dy), else 0. A stride-1 conv of z with the flipped, transposed weights and padding
// k - 1 - pad is the input gradient of a stride-S conv. A strided 1×1 conv's input gradient is
// this spreading applied to the transposed conv's output instead (optionally added into z).

struct DilateParams {
    len: u32,
    row: u32,
    oh: u32,
    ow: u32,
    zh: u32,
    zw: u32,
    stride: u32,
    // 1: add into z instead of overwriting it.
    accumulate: u32,
}

@group(0) @binding(0) var<uniform> dp: DilateParams;
@group(0) @binding(1) var<storage, read> dp_dy: array<f32>;
@group(0) @binding(2) var<storage, read_write> dp_z: array<f32>;

@compute @workgroup_size(WG)
fn dilate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * dp.row;
    if i >= dp.len {
        return;
    }
    let u = i % dp.zw;
    let t = (i / dp.zw) % dp.zh;
    let plane = i / (dp.zw * dp.zh);
    let y = t / dp.stride;
    let x = u / dp.stride;
    var v = 0.0;
    if t % dp.stride == 0u && u % dp.stride == 0u && y < dp.oh && x < dp.ow {
        v = dp_dy[(plane * dp.oh + y) * dp.ow + x];
    }
    if dp.accumulate != 0u {
        dp_z[i] += v;
    } else {
        dp_z[i] = v;
    }
}

@group(0) @binding(2) var<storage, read_write> dp4_z: array<vec4<f32>>;

// dy at (plane, t, u) of z, or 0 where z holds an inserted zero.
fn dilated(plane: u32, t: u32, u: u32) -> f32 {
    let y = t / dp.stride;
    let x = u / dp.stride;
    let hit = t % dp.stride == 0u && u % dp.stride == 0u && y < dp.oh && x < dp.ow;
    let v = dp_dy[(plane * dp.oh + min(y, dp.oh - 1u)) * dp.ow + min(x, dp.ow - 1u)];
    return select(0.0, v, hit);
}

// dilate for stride 2 and rows of a multiple of 4 values, by vec4s of z (len counts vec4s):
// the odd components are always zeros, so two values are read per store.
@compute @workgroup_size(WG)
fn dilate4(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * dp.row;
    if i >= dp.len {
        return;
    }
    let quads = dp.zw / 4u;
    let u = (i % quads) * 4u;
    let t = (i / quads) % dp.zh;
    let plane = i / (quads * dp.zh);
    var v = vec4<f32>(dilated(plane, t, u), 0.0, dilated(plane, t, u + 2u), 0.0);
    if dp.accumulate != 0u {
        v += dp4_z[i];
    }
    dp4_z[i] = v;
}

// ---------------------------------------------------------------------------------------------
// Split along C: out[n, c, p] (= or +=) src[n, off + c, p] for the c_out channels of one input.

struct SplitParams {
    len: u32,
    row: u32,
    plane: u32,
    c_src: u32,
    c_out: u32,
    off: u32,
    accumulate: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> sp: SplitParams;

// 1: planes of a multiple of 4 values, split by vec4s (len and plane then count vec4s): a
// quarter of the storage accesses, each of which is a loop over the lanes on lavapipe.
const V4: u32 = 0u;
// #if V4
alias SplitValue = vec4<f32>;
// #else
alias SplitValue = f32;
// #endif

@group(0) @binding(1) var<storage, read> sp_src: array<SplitValue>;
@group(0) @binding(2) var<storage, read_write> sp_out: array<SplitValue>;

@compute @workgroup_size(WG)
fn split(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * sp.row;
    if i >= sp.len {
        return;
    }
    let p = i % sp.plane;
    let c = (i / sp.plane) % sp.c_out;
    let n = i / (sp.plane * sp.c_out);
    var v = sp_src[(n * sp.c_src + sp.off + c) * sp.plane + p];
    if sp.accumulate == 1u {
        v += sp_out[i];
    }
    sp_out[i] = v;
}

// ---------------------------------------------------------------------------------------------
// Reductions over the N * OH output rows, split into `chunks` chunks of `rpc` rows; chunk g of
// an element e goes to out[g * total + e] (the reduce kernel then sums the chunks in order).

struct RedParams {
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    cin: u32,
    cout: u32,
    c0: u32,
    c1: u32,
    c2: u32,
    rows: u32,
    rpc: u32,
    chunks: u32,
    total: u32,
    invocations: u32,
    row: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> rp: RedParams;
@group(0) @binding(1) var<storage, read> g_x0: array<f32>;
@group(0) @binding(2) var<storage, read> g_x1: array<f32>;
@group(0) @binding(3) var<storage, read> g_x2: array<f32>;
@group(0) @binding(4) var<storage, read> g_dy: array<f32>;
@group(0) @binding(5) var<storage, read_write> g_out: array<f32>;

// Input channel ci of the concatenation at (n, iy, ix), inside the image.
fn g_input(n: u32, ci: u32, iy: u32, ix: u32) -> f32 {
    let hw = rp.h * rp.w;
    let p = iy * rp.w + ix;
    if ci < rp.c0 {
        return g_x0[(n * rp.c0 + ci) * hw + p];
    }
    if ci < rp.c0 + rp.c1 {
        return g_x1[(n * rp.c1 + ci - rp.c0) * hw + p];
    }
    let c = ci - rp.c0 - rp.c1;
    return g_x2[(n * rp.c2 + c) * hw + p];
}

// One weight element (co, ci, ky, kx) over one chunk of rows.
@compute @workgroup_size(WG)
fn dw_generic(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x + gid.y * rp.row;
    if id >= rp.invocations {
        return;
    }
    let e = id % rp.total;
    let g = id / rp.total;
    let kk = KS * KS;
    let kx = e % KS;
    let ky = (e / KS) % KS;
    let ci = (e / kk) % rp.cin;
    let co = e / (kk * rp.cin);
    let r0 = g * rp.rpc;
    let r1 = min(r0 + rp.rpc, rp.rows);
    var acc = 0.0;
    for (var r = r0; r < r1; r++) {
        let n = r / rp.oh;
        let oy = r % rp.oh;
        let iy = i32(oy * STRIDE + ky) - i32(PAD);
        if iy < 0 || iy >= i32(rp.h) {
            continue;
        }
        let dyb = ((n * rp.cout + co) * rp.oh + oy) * rp.ow;
        for (var ox = 0u; ox < rp.ow; ox++) {
            let ix = i32(ox * STRIDE + kx) - i32(PAD);
            if ix >= 0 && ix < i32(rp.w) {
                acc = fma(g_dy[dyb + ox], g_input(n, ci, u32(iy), u32(ix)), acc);
            }
        }
    }
    g_out[g * rp.total + e] = acc;
}

@group(0) @binding(0) var<uniform> bq: RedParams;
@group(0) @binding(1) var<storage, read> b_dy: array<f32>;
@group(0) @binding(2) var<storage, read_write> b_out: array<f32>;

// The bias gradient of output channel co over one chunk of rows.
@compute @workgroup_size(WG)
fn db(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x + gid.y * bq.row;
    if id >= bq.invocations {
        return;
    }
    let co = id % bq.cout;
    let g = id / bq.cout;
    let r0 = g * bq.rpc;
    let r1 = min(r0 + bq.rpc, bq.rows);
    var acc = 0.0;
    for (var r = r0; r < r1; r++) {
        let n = r / bq.oh;
        let oy = r % bq.oh;
        let base = ((n * bq.cout + co) * bq.oh + oy) * bq.ow;
        var s = 0.0;
        for (var ox = 0u; ox < bq.ow; ox++) {
            s += b_dy[base + ox];
        }
        acc += s;
    }
    b_out[g * bq.cout + co] = acc;
}

@group(0) @binding(0) var<uniform> rq: RedParams;
@group(0) @binding(1) var<storage, read> r_partial: array<f32>;
@group(0) @binding(2) var<storage, read_write> r_out: array<f32>;

// out[e] = sum over chunks g (in order) of partial[g * total + e].
@compute @workgroup_size(WG)
fn reduce(@builtin(global_invocation_id) gid: vec3<u32>) {
    let e = gid.x + gid.y * rq.row;
    if e >= rq.total {
        return;
    }
    var acc = 0.0;
    for (var g = 0u; g < rq.chunks; g++) {
        acc += r_partial[g * rq.total + e];
    }
    r_out[e] = acc;
}
