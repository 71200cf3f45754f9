// Weight gradient of a conv (ops/conv2d_grad.rs), vectorised: input and output widths multiples
// of 4 (other shapes take dw_generic in conv2d_grad_util.wgsl).
//
//   dW[co, ci, ky, kx] = sum over n, oy, ox of dy[n, co, oy, ox] * x[n, ci, oy*S + ky - PAD, ox*S + kx - PAD]
//
// One invocation holds CO output channels × CI input channels × the KS taps of one kernel row ky
// in registers (vec4 accumulators over 4 pixel lanes, summed at the end), for one chunk of the
// N * OH output rows. It walks its rows in order and each row in runs of 8 output pixels (4 on
// maps 4 wide, RUN = 4, which would leave half of each run empty): per run
// it loads 2 vec4s of dy for each of its CO channels, then for each of its CI input channels one
// window of input row iy (QV aligned vec4s, zero outside the image, exactly as conv2d.wgsl reads
// it) and does 2 * CO * KS vec4 FMAs with it. The host sums the chunks in order afterwards
// (reduce in conv2d_grad_util.wgsl), so the result does not depend on scheduling.
//
// The input may be split along C over up to three tensors x0, x1, x2 (never concatenated).
//
// Shared dy loads (SHARE = 1, chosen by the host for adapters with subgroups of exactly 8, i.e.
// lavapipe, where every storage load is a loop over the lanes). The 8 lanes of a subgroup then
// take neighbouring blocks of input channels with the same output channels, kernel row and chunk,
// so they need the same 2·CO dy vec4s per run: each lane loads at most 2 of them and
// subgroupBroadcast hands them to the others. The host pads the input-channel blocks to a
// multiple of 8 so that a subgroup never straddles two output-channel blocks; padding lanes read
// zeros and store nothing. Without SHARE, neighbouring lanes differ in their output channels.
//
// Entry point dw3 (3×3, stride 1, ALL_ROWS = 1) holds all 9 taps instead of one kernel row and
// walks its output rows in order within each run of 8 columns: output row oy reads input rows
// oy − 1, oy, oy + 1, of which the previous row already loaded two, so per run and input channel
// it loads one new window instead of three and does 3× the FMAs per dy load.
//
// Entry point dw3w (same constants, ALL_ROWS = 1) computes dw3's gradient in the Winograd
// domain, F(2×2, 3×3); the host takes it on lavapipe (see its section below).

const KS: u32 = 3u;
const STRIDE: u32 = 1u;
const PAD: u32 = 1u;
// Output channels (1..8) and input channels (1..4) per invocation.
const CO: u32 = 8u;
const CI: u32 = 4u;
const WG: u32 = 32u;
// 1: the input is split over x0, x1, x2 (entry point dw reads x0 only when 0).
const CAT: u32 = 0u;
// 1: entry point dw3 (accumulators for every kernel row).
const ALL_ROWS: u32 = 0u;
// 1: the lanes of each subgroup of 8 share the dy loads (see above).
const SHARE: u32 = 0u;
// Output pixels per run: 8, or 4 for maps 4 wide (the runs would be half empty).
const RUN: u32 = 8u;

const PRE: u32 = (4u - PAD % 4u) % 4u;
const QV: u32 = (PRE + KS + (RUN - 1u) * STRIDE + 3u) / 4u;
const NACC: u32 = CO * CI * KS * (1u + ALL_ROWS * (KS - 1u));

struct Params {
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    cin: u32,
    cout: u32,
    c0: u32,
    c1: u32,
    c2: u32,
    // N * OH output rows, rows per chunk, chunks.
    rows: u32,
    rpc: u32,
    chunks: u32,
    // Runs of 8 pixels per output row.
    cols: u32,
    // Blocks of CO output and CI input channels.
    cob_blocks: u32,
    cib_blocks: u32,
    // cout * cin * KS * KS: the stride between chunks in `out`.
    total: u32,
    invocations: u32,
    row: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x0: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> x1: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> x2: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> dy: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

alias Win = array<vec4<f32>, 7>;

struct Px {
    a: vec4<f32>,
    b: vec4<f32>,
}

// Accumulator (co, ci, kx) at (co * CI + ci) * KS + kx.
var<private> acc: array<vec4<f32>, NACC>;
// dy of the current run: channel k at [2k] (pixels 0..3) and [2k + 1] (pixels 4..7).
var<private> dyv: array<vec4<f32>, 16>;
// The window of the current input channel.
var<private> q: Win;
// First window column of the current run, in vec4s.
var<private> at_col: i32;

fn ld0(base: u32, j: i32) -> vec4<f32> {
    let w4 = i32(p.w / 4u);
    let v = x0[base + u32(clamp(j, 0, w4 - 1))];
    return select(vec4<f32>(0.0), v, j >= 0 && j < w4);
}

// A single input: channels past cin read as zeros, without branches.
fn ld_single(base: u32, ok: bool, j: i32) -> vec4<f32> {
    let w4 = i32(p.w / 4u);
    let v = x0[base + u32(clamp(j, 0, w4 - 1))];
    return select(vec4<f32>(0.0), v, ok && j >= 0 && j < w4);
}

fn win_single(base: u32, ok: bool) -> Win {
    let k = at_col;
    var w: Win;
    w[0] = ld_single(base, ok, k);
    w[1] = ld_single(base, ok, k + 1);
    if QV > 2u { w[2] = ld_single(base, ok, k + 2); }
    if QV > 3u { w[3] = ld_single(base, ok, k + 3); }
    if QV > 4u { w[4] = ld_single(base, ok, k + 4); }
    if QV > 5u { w[5] = ld_single(base, ok, k + 5); }
    if QV > 6u { w[6] = ld_single(base, ok, k + 6); }
    return w;
}

fn ld1(base: u32, j: i32) -> vec4<f32> {
    let w4 = i32(p.w / 4u);
    let v = x1[base + u32(clamp(j, 0, w4 - 1))];
    return select(vec4<f32>(0.0), v, j >= 0 && j < w4);
}

fn ld2(base: u32, j: i32) -> vec4<f32> {
    let w4 = i32(p.w / 4u);
    let v = x2[base + u32(clamp(j, 0, w4 - 1))];
    return select(vec4<f32>(0.0), v, j >= 0 && j < w4);
}

// Where row iy of channel ci (of a tensor of c channels) of image n starts, in vec4s.
fn row_base(n: u32, c: u32, ci: u32, iy: u32) -> u32 {
    return ((n * c + ci) * p.h + iy) * (p.w / 4u);
}

fn win0(base: u32) -> Win {
    let k = at_col;
    var w: Win;
    w[0] = ld0(base, k);
    w[1] = ld0(base, k + 1);
    if QV > 2u { w[2] = ld0(base, k + 2); }
    if QV > 3u { w[3] = ld0(base, k + 3); }
    if QV > 4u { w[4] = ld0(base, k + 4); }
    if QV > 5u { w[5] = ld0(base, k + 5); }
    if QV > 6u { w[6] = ld0(base, k + 6); }
    return w;
}

fn win1(base: u32) -> Win {
    let k = at_col;
    var w: Win;
    w[0] = ld1(base, k);
    w[1] = ld1(base, k + 1);
    if QV > 2u { w[2] = ld1(base, k + 2); }
    if QV > 3u { w[3] = ld1(base, k + 3); }
    if QV > 4u { w[4] = ld1(base, k + 4); }
    if QV > 5u { w[5] = ld1(base, k + 5); }
    if QV > 6u { w[6] = ld1(base, k + 6); }
    return w;
}

fn win2(base: u32) -> Win {
    let k = at_col;
    var w: Win;
    w[0] = ld2(base, k);
    w[1] = ld2(base, k + 1);
    if QV > 2u { w[2] = ld2(base, k + 2); }
    if QV > 3u { w[3] = ld2(base, k + 3); }
    if QV > 4u { w[4] = ld2(base, k + 4); }
    if QV > 5u { w[5] = ld2(base, k + 5); }
    if QV > 6u { w[6] = ld2(base, k + 6); }
    return w;
}

// The window of channel ci of the concatenation (zeros past cin), row iy of image n.
fn fetch(n: u32, ci: u32, iy: u32) -> Win {
    if CAT == 0u {
        return win_single(row_base(n, p.cin, min(ci, p.cin - 1u), iy), ci < p.cin);
    }
    if ci < p.c0 {
        return win0(row_base(n, p.c0, ci, iy));
    }
    if ci < p.c0 + p.c1 {
        return win1(row_base(n, p.c1, ci - p.c0, iy));
    }
    if ci < p.cin {
        return win2(row_base(n, p.c2, ci - p.c0 - p.c1, iy));
    }
    var z: Win;
    return z;
}

fn at(j: u32) -> f32 {
    return q[j / 4u][j % 4u];
}

// The inputs of the run's 8 pixels for tap kx: window positions PRE + kx + i * S.
fn pixels(kx: u32) -> Px {
    let o = PRE + kx;
    let s = STRIDE;
    let a = vec4<f32>(at(o), at(o + s), at(o + 2u * s), at(o + 3u * s));
    if RUN == 4u {
        return Px(a, vec4<f32>(0.0));
    }
    return Px(a, vec4<f32>(at(o + 4u * s), at(o + 5u * s), at(o + 6u * s), at(o + 7u * s)));
}

// acc[co, ci, kx] += dy[co] · x for the 8 pixels (k a literal).
fn mac1(k: u32, b: u32, x: Px) {
    let i = k * CI * KS + b;
    if RUN == 4u {
        acc[i] = fma(dyv[2u * k], x.a, acc[i]);
    } else {
        acc[i] = fma(dyv[2u * k], x.a, fma(dyv[2u * k + 1u], x.b, acc[i]));
    }
}

// Tap kx of input channel slot ci (literals) for all CO output channels.
fn tap(ci: u32, kx: u32) {
    let x = pixels(kx);
    let b = ci * KS + kx;
    mac1(0u, b, x);
    if CO > 1u { mac1(1u, b, x); }
    if CO > 2u { mac1(2u, b, x); }
    if CO > 3u { mac1(3u, b, x); }
    if CO > 4u { mac1(4u, b, x); }
    if CO > 5u { mac1(5u, b, x); }
    if CO > 6u { mac1(6u, b, x); }
    if CO > 7u { mac1(7u, b, x); }
}

// Every tap of the row for the window in q, input channel slot ci (a literal).
fn taps(ci: u32) {
    tap(ci, 0u);
    if KS > 1u { tap(ci, 1u); }
    if KS > 2u { tap(ci, 2u); }
    if KS > 3u { tap(ci, 3u); }
    if KS > 4u { tap(ci, 4u); }
    if KS > 5u { tap(ci, 5u); }
    if KS > 6u { tap(ci, 6u); }
    if KS > 7u { tap(ci, 7u); }
    if KS > 8u { tap(ci, 8u); }
}

// dy of output channel slot k (a literal) for the run at (n, oy, ox0); zeros past cout or OW.
fn load_dy(k: u32, co0: u32, n: u32, oy: u32, ox0: u32) {
    let co = co0 + k;
    let ok = co < p.cout;
    let base = ((n * p.cout + min(co, p.cout - 1u)) * p.oh + oy) * (p.ow / 4u) + ox0 / 4u;
    let has_b = RUN == 8u && ox0 + 4u < p.ow;
    let a = dy[base];
    dyv[2u * k] = select(vec4<f32>(0.0), a, ok);
    if RUN == 8u {
        let b = dy[base + select(0u, 1u, has_b)];
        dyv[2u * k + 1u] = select(vec4<f32>(0.0), b, ok && has_b);
    }
}

// The dy of the run for the CO output channels from co0 (zeros past cout or OW), into dyv.
// #if SHARE
var<private> lane: u32;

// #include include/from_lane.wgsl

// dy vec4 v of the run: channel co0 + v / 2, pixels ox0 + 4 (v % 2) .. + 3 (zeros past 2·CO);
// with RUN = 4, channel co0 + v.
fn dy_vec(v: u32, co0: u32, n: u32, oy: u32, ox0: u32) -> vec4<f32> {
    let per = RUN / 4u;
    let co = co0 + v / per;
    let second = v % per == 1u;
    let ok = v < per * CO && co < p.cout && (!second || ox0 + 4u < p.ow);
    let base = ((n * p.cout + min(co, p.cout - 1u)) * p.oh + oy) * (p.ow / 4u) + ox0 / 4u;
    let v4 = dy[base + select(0u, 1u, second && ok)];
    return select(vec4<f32>(0.0), v4, ok);
}

fn load_dys(co0: u32, n: u32, oy: u32, ox0: u32) {
    let own0 = dy_vec(lane, co0, n, oy, ox0);
    if RUN == 4u {
        dyv[0] = from_lane(own0, 0u);
        if CO > 1u { dyv[2] = from_lane(own0, 1u); }
        if CO > 2u { dyv[4] = from_lane(own0, 2u); }
        if CO > 3u { dyv[6] = from_lane(own0, 3u); }
        if CO > 4u { dyv[8] = from_lane(own0, 4u); }
        if CO > 5u { dyv[10] = from_lane(own0, 5u); }
        if CO > 6u { dyv[12] = from_lane(own0, 6u); }
        if CO > 7u { dyv[14] = from_lane(own0, 7u); }
        return;
    }
    var own1 = vec4<f32>(0.0);
    if CO > 4u { own1 = dy_vec(lane + 8u, co0, n, oy, ox0); }
    dyv[0] = from_lane(own0, 0u);
    dyv[1] = from_lane(own0, 1u);
    if CO > 1u { dyv[2] = from_lane(own0, 2u); dyv[3] = from_lane(own0, 3u); }
    if CO > 2u { dyv[4] = from_lane(own0, 4u); dyv[5] = from_lane(own0, 5u); }
    if CO > 3u { dyv[6] = from_lane(own0, 6u); dyv[7] = from_lane(own0, 7u); }
    if CO > 4u { dyv[8] = from_lane(own1, 0u); dyv[9] = from_lane(own1, 1u); }
    if CO > 5u { dyv[10] = from_lane(own1, 2u); dyv[11] = from_lane(own1, 3u); }
    if CO > 6u { dyv[12] = from_lane(own1, 4u); dyv[13] = from_lane(own1, 5u); }
    if CO > 7u { dyv[14] = from_lane(own1, 6u); dyv[15] = from_lane(own1, 7u); }
}
// #else
fn load_dys(co0: u32, n: u32, oy: u32, ox0: u32) {
    load_dy(0u, co0, n, oy, ox0);
    if CO > 1u { load_dy(1u, co0, n, oy, ox0); }
    if CO > 2u { load_dy(2u, co0, n, oy, ox0); }
    if CO > 3u { load_dy(3u, co0, n, oy, ox0); }
    if CO > 4u { load_dy(4u, co0, n, oy, ox0); }
    if CO > 5u { load_dy(5u, co0, n, oy, ox0); }
    if CO > 6u { load_dy(6u, co0, n, oy, ox0); }
    if CO > 7u { load_dy(7u, co0, n, oy, ox0); }
}
// #endif

// The invocation's first output and input channel, and the rest of its index (kernel row and
// chunk). With SHARE the input-channel blocks vary fastest (p.cib_blocks is then padded to a
// multiple of 8), otherwise the output-channel blocks.
fn block(id: u32) -> vec3<u32> {
    if SHARE == 1u {
        let t = id / p.cib_blocks;
        return vec3<u32>((t % p.cob_blocks) * CO, (id % p.cib_blocks) * CI, t / p.cob_blocks);
    }
    let t = id / p.cob_blocks;
    return vec3<u32>((id % p.cob_blocks) * CO, (t % p.cib_blocks) * CI, t / p.cib_blocks);
}

// Writes accumulator (k, ci, kx) (literals) of the invocation's block.
fn store(k: u32, ci: u32, kx: u32, co0: u32, ci0: u32, ky: u32, g: u32) {
    let co = co0 + k;
    let c = ci0 + ci;
    if co < p.cout && c < p.cin {
        let v = acc[(k * CI + ci) * KS + kx];
        out[g * p.total + ((co * p.cin + c) * KS + ky) * KS + kx] = (v.x + v.y) + (v.z + v.w);
    }
}

fn store_row(k: u32, ci: u32, co0: u32, ci0: u32, ky: u32, g: u32) {
    store(k, ci, 0u, co0, ci0, ky, g);
    if KS > 1u { store(k, ci, 1u, co0, ci0, ky, g); }
    if KS > 2u { store(k, ci, 2u, co0, ci0, ky, g); }
    if KS > 3u { store(k, ci, 3u, co0, ci0, ky, g); }
    if KS > 4u { store(k, ci, 4u, co0, ci0, ky, g); }
    if KS > 5u { store(k, ci, 5u, co0, ci0, ky, g); }
    if KS > 6u { store(k, ci, 6u, co0, ci0, ky, g); }
    if KS > 7u { store(k, ci, 7u, co0, ci0, ky, g); }
    if KS > 8u { store(k, ci, 8u, co0, ci0, ky, g); }
}

fn store_channel(k: u32, co0: u32, ci0: u32, ky: u32, g: u32) {
    store_row(k, 0u, co0, ci0, ky, g);
    if CI > 1u { store_row(k, 1u, co0, ci0, ky, g); }
    if CI > 2u { store_row(k, 2u, co0, ci0, ky, g); }
    if CI > 3u { store_row(k, 3u, co0, ci0, ky, g); }
}

// Neighbouring invocations share the kernel row and chunk, so they follow the same control
// flow. With SHARE, p.invocations is a multiple of 8, so whole subgroups return at the bounds
// check, or none of their lanes.
fn dw_one(gid: vec3<u32>) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    let b = block(id);
    let co0 = b.x;
    let ci0 = b.y;
    let ky = b.z % KS;
    let g = b.z / KS;
    let r0 = g * p.rpc;
    let r1 = min(r0 + p.rpc, p.rows);
    for (var r = r0; r < r1; r++) {
        let n = r / p.oh;
        let oy = r % p.oh;
        let iy = i32(oy * STRIDE + ky) - i32(PAD);
        if iy < 0 || iy >= i32(p.h) {
            continue;
        }
        let y = u32(iy);
        for (var col = 0u; col < p.cols; col++) {
            let ox0 = col * RUN;
            at_col = i32(ox0 * STRIDE / 4u) - i32((PAD + PRE) / 4u);
            load_dys(co0, n, oy, ox0);
            q = fetch(n, ci0, y);
            taps(0u);
            if CI > 1u {
                q = fetch(n, ci0 + 1u, y);
                taps(1u);
            }
            if CI > 2u {
                q = fetch(n, ci0 + 2u, y);
                taps(2u);
            }
            if CI > 3u {
                q = fetch(n, ci0 + 3u, y);
                taps(3u);
            }
        }
    }
    store_channel(0u, co0, ci0, ky, g);
    if CO > 1u { store_channel(1u, co0, ci0, ky, g); }
    if CO > 2u { store_channel(2u, co0, ci0, ky, g); }
    if CO > 3u { store_channel(3u, co0, ci0, ky, g); }
    if CO > 4u { store_channel(4u, co0, ci0, ky, g); }
    if CO > 5u { store_channel(5u, co0, ci0, ky, g); }
    if CO > 6u { store_channel(6u, co0, ci0, ky, g); }
    if CO > 7u { store_channel(7u, co0, ci0, ky, g); }
}

// ---- dw3 ------------------------------------------------------------------------------------

// Window queues: input channel slot ci, rows oy − 1, oy, oy + 1 at [3 ci], [3 ci + 1], [3 ci + 2].
var<private> wq: array<Win, 12>;

// The window of input row iy (zeros outside the image) of channel ci of the concatenation.
fn fetch_row(n: u32, ci: u32, iy: i32) -> Win {
    if iy < 0 || iy >= i32(p.h) {
        var z: Win;
        return z;
    }
    return fetch(n, ci, u32(iy));
}

fn pixels3(slot: u32, kx: u32) -> Px {
    let o = PRE + kx;
    let a = vec4<f32>(wq[slot][o / 4u][o % 4u], wq[slot][(o + 1u) / 4u][(o + 1u) % 4u],
                      wq[slot][(o + 2u) / 4u][(o + 2u) % 4u], wq[slot][(o + 3u) / 4u][(o + 3u) % 4u]);
    if RUN == 4u {
        return Px(a, vec4<f32>(0.0));
    }
    return Px(a, vec4<f32>(wq[slot][(o + 4u) / 4u][(o + 4u) % 4u], wq[slot][(o + 5u) / 4u][(o + 5u) % 4u],
                           wq[slot][(o + 6u) / 4u][(o + 6u) % 4u], wq[slot][(o + 7u) / 4u][(o + 7u) % 4u]));
}

// Accumulator (co, ci, ky, kx) at ((co * CI + ci) * 3 + ky) * 3 + kx; k, b literals.
fn mac3(k: u32, b: u32, x: Px) {
    let i = k * CI * 9u + b;
    if RUN == 4u {
        acc[i] = fma(dyv[2u * k], x.a, acc[i]);
    } else {
        acc[i] = fma(dyv[2u * k], x.a, fma(dyv[2u * k + 1u], x.b, acc[i]));
    }
}

fn tap3(ci: u32, ky: u32, kx: u32) {
    let x = pixels3(3u * ci + ky, kx);
    let b = (ci * 3u + ky) * 3u + kx;
    mac3(0u, b, x);
    if CO > 1u { mac3(1u, b, x); }
    if CO > 2u { mac3(2u, b, x); }
    if CO > 3u { mac3(3u, b, x); }
    if CO > 4u { mac3(4u, b, x); }
    if CO > 5u { mac3(5u, b, x); }
    if CO > 6u { mac3(6u, b, x); }
    if CO > 7u { mac3(7u, b, x); }
}

// Every tap of input channel slot ci (a literal) with the queued rows.
fn taps3(ci: u32) {
    tap3(ci, 0u, 0u);
    tap3(ci, 0u, 1u);
    tap3(ci, 0u, 2u);
    tap3(ci, 1u, 0u);
    tap3(ci, 1u, 1u);
    tap3(ci, 1u, 2u);
    tap3(ci, 2u, 0u);
    tap3(ci, 2u, 1u);
    tap3(ci, 2u, 2u);
}

// Refills slot ci's queue for output row oy of image n: rows oy − 1 and oy.
fn refill(ci: u32, n: u32, c: u32, oy: i32) {
    wq[3u * ci] = fetch_row(n, c, oy - 1);
    wq[3u * ci + 1u] = fetch_row(n, c, oy);
}

fn advance(ci: u32) {
    wq[3u * ci] = wq[3u * ci + 1u];
    wq[3u * ci + 1u] = wq[3u * ci + 2u];
}

fn store3(k: u32, ci: u32, t: u32, co0: u32, ci0: u32, g: u32) {
    let co = co0 + k;
    let c = ci0 + ci;
    if co < p.cout && c < p.cin {
        let v = acc[(k * CI + ci) * 9u + t];
        out[g * p.total + (co * p.cin + c) * 9u + t] = (v.x + v.y) + (v.z + v.w);
    }
}

// Literal indices only: one dynamic index would move the accumulators out of registers.
fn store3_row(k: u32, ci: u32, co0: u32, ci0: u32, g: u32) {
    store3(k, ci, 0u, co0, ci0, g);
    store3(k, ci, 1u, co0, ci0, g);
    store3(k, ci, 2u, co0, ci0, g);
    store3(k, ci, 3u, co0, ci0, g);
    store3(k, ci, 4u, co0, ci0, g);
    store3(k, ci, 5u, co0, ci0, g);
    store3(k, ci, 6u, co0, ci0, g);
    store3(k, ci, 7u, co0, ci0, g);
    store3(k, ci, 8u, co0, ci0, g);
}

fn store3_channel(k: u32, co0: u32, ci0: u32, g: u32) {
    store3_row(k, 0u, co0, ci0, g);
    if CI > 1u { store3_row(k, 1u, co0, ci0, g); }
    if CI > 2u { store3_row(k, 2u, co0, ci0, g); }
    if CI > 3u { store3_row(k, 3u, co0, ci0, g); }
}

fn dw3_one(gid: vec3<u32>) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    let b = block(id);
    let co0 = b.x;
    let ci0 = b.y;
    let g = b.z;
    let r0 = g * p.rpc;
    let r1 = min(r0 + p.rpc, p.rows);
    for (var col = 0u; col < p.cols; col++) {
        let ox0 = col * RUN;
        at_col = i32(ox0 / 4u) - i32((PAD + PRE) / 4u);
        for (var r = r0; r < r1; r++) {
            let n = r / p.oh;
            let oy = r % p.oh;
            if r == r0 || oy == 0u {
                refill(0u, n, ci0, i32(oy));
                if CI > 1u { refill(1u, n, ci0 + 1u, i32(oy)); }
                if CI > 2u { refill(2u, n, ci0 + 2u, i32(oy)); }
                if CI > 3u { refill(3u, n, ci0 + 3u, i32(oy)); }
            }
            wq[2u] = fetch_row(n, ci0, i32(oy) + 1);
            if CI > 1u { wq[5u] = fetch_row(n, ci0 + 1u, i32(oy) + 1); }
            if CI > 2u { wq[8u] = fetch_row(n, ci0 + 2u, i32(oy) + 1); }
            if CI > 3u { wq[11u] = fetch_row(n, ci0 + 3u, i32(oy) + 1); }
            load_dys(co0, n, oy, ox0);
            taps3(0u);
            advance(0u);
            if CI > 1u {
                taps3(1u);
                advance(1u);
            }
            if CI > 2u {
                taps3(2u);
                advance(2u);
            }
            if CI > 3u {
                taps3(3u);
                advance(3u);
            }
        }
    }
    store3_channel(0u, co0, ci0, g);
    if CO > 1u { store3_channel(1u, co0, ci0, g); }
    if CO > 2u { store3_channel(2u, co0, ci0, g); }
    if CO > 3u { store3_channel(3u, co0, ci0, g); }
    if CO > 4u { store3_channel(4u, co0, ci0, g); }
    if CO > 5u { store3_channel(5u, co0, ci0, g); }
    if CO > 6u { store3_channel(6u, co0, ci0, g); }
    if CO > 7u { store3_channel(7u, co0, ci0, g); }
}

// ---- dw3w: dw3 in the Winograd domain, F(2×2, 3×3) --------------------------------------------
//
// Per 2×2 tile of dy and input channel pair, dW = Gᵀ [ Σ_tiles (A dY Aᵀ) ⊙ (Bᵀ d B) ] G with d the
// 4×4 input patch (rows oy − 1 .. oy + 2, zeros outside the image). An invocation keeps the 16
// sums of each of its CO × CI channel pairs (64 vec4s for 8 × 4 instead of dw3's 288) and walks
// its chunk's tile rows (pairs of output rows, so a chunk never splits a tile) within each run of
// RUN columns (RUN / 2 tiles side by side). Why it pays on lavapipe: dw3 is bound by accumulator
// updates in the spill area; here a run of 2 rows updates each sum once, a dot product over the
// run's tiles, 4.5× fewer updates and 2.25× fewer products, for transforms of only adds in
// registers. The signs of A's last row and the ½ of G are moved into the final transform, which
// each chunk applies to its own sums (linear), so `reduce` sums the chunks' taps as for dw3.
// Rows past OH read zero dy; columns past OW read zero dy (load_dys).

// Tiles side by side per run (components of the vec4s below).
const WT: u32 = RUN / 2u;

// The 4 input rows oy − 1 .. oy + 2 of channel slot s at [4s] .. [4s + 3].
var<private> wr: array<Win, 16>;
// Bᵀ d B of slot s: position (a, b) at [16s + 4a + b], over the tiles.
var<private> vt: array<vec4<f32>, 64>;
// A' dY A'ᵀ of output channel slot k (A' is A with its last row's sign flipped): [16k + 4a + b].
var<private> mt: array<vec4<f32>, 128>;
// The run's dy of row oy (dyv holds row oy + 1), and whether row oy + 1 exists.
var<private> dy_top: array<vec4<f32>, 16>;
var<private> below: bool;
// Pair (k, s): position (a, b) of the 4×4 sums at [(k * CI + s) * 16 + 4a + b].
var<private> wacc: array<f32, 512>;

struct Four {
    e0: vec4<f32>,
    e1: vec4<f32>,
    e2: vec4<f32>,
    e3: vec4<f32>,
}

fn wv(slot: u32, j: u32) -> f32 {
    return wr[slot][j / 4u][j % 4u];
}

// Column k of every tile's patch in a row: window position 3 + 2t + k for tile t.
fn wcol(slot: u32, k: u32) -> vec4<f32> {
    let o = 3u + k;
    if WT == 2u {
        return vec4<f32>(wv(slot, o), wv(slot, o + 2u), 0.0, 0.0);
    }
    return vec4<f32>(wv(slot, o), wv(slot, o + 2u), wv(slot, o + 4u), wv(slot, o + 6u));
}

// Bᵀ applied to four values.
fn bt2(d0: vec4<f32>, d1: vec4<f32>, d2: vec4<f32>, d3: vec4<f32>) -> Four {
    return Four(d0 - d2, d1 + d2, d2 - d1, d1 - d3);
}

fn wrow(slot: u32) -> Four {
    return bt2(wcol(slot, 0u), wcol(slot, 1u), wcol(slot, 2u), wcol(slot, 3u));
}

fn put_v(s: u32, b: u32, c: Four) {
    vt[16u * s + b] = c.e0;
    vt[16u * s + 4u + b] = c.e1;
    vt[16u * s + 8u + b] = c.e2;
    vt[16u * s + 12u + b] = c.e3;
}

// Bᵀ d B of slot s (a literal) for the run's tiles.
fn transform_input(s: u32) {
    let h0 = wrow(4u * s);
    let h1 = wrow(4u * s + 1u);
    let h2 = wrow(4u * s + 2u);
    let h3 = wrow(4u * s + 3u);
    put_v(s, 0u, bt2(h0.e0, h1.e0, h2.e0, h3.e0));
    put_v(s, 1u, bt2(h0.e1, h1.e1, h2.e1, h3.e1));
    put_v(s, 2u, bt2(h0.e2, h1.e2, h2.e2, h3.e2));
    put_v(s, 3u, bt2(h0.e3, h1.e3, h2.e3, h3.e3));
}

// dy of the tiles' left (even) and right (odd) columns from the run's pixels 0..3 and 4..7.
fn evens(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    if WT == 2u {
        return vec4<f32>(a.x, a.z, 0.0, 0.0);
    }
    return vec4<f32>(a.x, a.z, b.x, b.z);
}

fn odds(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    if WT == 2u {
        return vec4<f32>(a.y, a.w, 0.0, 0.0);
    }
    return vec4<f32>(a.y, a.w, b.y, b.w);
}

// A' applied to two values: (y0, y0 + y1, y0 − y1, y1).
fn at2(y0: vec4<f32>, y1: vec4<f32>) -> Four {
    return Four(y0, y0 + y1, y0 - y1, y1);
}

fn put_m(k: u32, b: u32, u: vec4<f32>, v: vec4<f32>) {
    mt[16u * k + b] = u;
    mt[16u * k + 4u + b] = u + v;
    mt[16u * k + 8u + b] = u - v;
    mt[16u * k + 12u + b] = v;
}

// A' dY A'ᵀ of output channel slot k (a literal) for the run's tiles.
fn transform_dy(k: u32) {
    let z = vec4<f32>(0.0);
    let c = select(z, dyv[2u * k], below);
    let d = select(z, dyv[2u * k + 1u], below);
    let w0 = at2(evens(dy_top[2u * k], dy_top[2u * k + 1u]), odds(dy_top[2u * k], dy_top[2u * k + 1u]));
    let w1 = at2(evens(c, d), odds(c, d));
    put_m(k, 0u, w0.e0, w1.e0);
    put_m(k, 1u, w0.e1, w1.e1);
    put_m(k, 2u, w0.e2, w1.e2);
    put_m(k, 3u, w0.e3, w1.e3);
}

// Σ over the tiles of m ⊙ v.
fn over_tiles(m: vec4<f32>, v: vec4<f32>) -> f32 {
    if WT == 2u {
        return fma(m.y, v.y, m.x * v.x);
    }
    return fma(m.w, v.w, fma(m.z, v.z, fma(m.y, v.y, m.x * v.x)));
}

// Position j of pair (k, s) (literals).
fn wmac(k: u32, s: u32, j: u32) {
    let i = (k * CI + s) * 16u + j;
    wacc[i] += over_tiles(mt[16u * k + j], vt[16u * s + j]);
}

fn wmac_co(k: u32, j: u32) {
    wmac(k, 0u, j);
    if CI > 1u { wmac(k, 1u, j); }
    if CI > 2u { wmac(k, 2u, j); }
    if CI > 3u { wmac(k, 3u, j); }
}

// Position j of every pair: position-major, so that the CI channels' vt[j] (CI × 4 floats) stay
// in registers while the output channels go by.
fn wmac_pos(j: u32) {
    wmac_co(0u, j);
    if CO > 1u { wmac_co(1u, j); }
    if CO > 2u { wmac_co(2u, j); }
    if CO > 3u { wmac_co(3u, j); }
    if CO > 4u { wmac_co(4u, j); }
    if CO > 5u { wmac_co(5u, j); }
    if CO > 6u { wmac_co(6u, j); }
    if CO > 7u { wmac_co(7u, j); }
}

fn wmac_row(a: u32) {
    wmac_pos(4u * a);
    wmac_pos(4u * a + 1u);
    wmac_pos(4u * a + 2u);
    wmac_pos(4u * a + 3u);
}

fn wsums(i: u32) -> vec4<f32> {
    return vec4<f32>(wacc[i], wacc[i + 1u], wacc[i + 2u], wacc[i + 3u]);
}

// Rows oy − 1 and oy of slot s for output row oy of image n.
fn wrefill(s: u32, n: u32, c: u32, oy: i32) {
    wr[4u * s] = fetch_row(n, c, oy - 1);
    wr[4u * s + 1u] = fetch_row(n, c, oy);
}

// Rows oy + 1 and oy + 2 of slot s.
fn wnext(s: u32, n: u32, c: u32, oy: i32) {
    wr[4u * s + 2u] = fetch_row(n, c, oy + 1);
    wr[4u * s + 3u] = fetch_row(n, c, oy + 2);
}

fn wadvance(s: u32) {
    wr[4u * s] = wr[4u * s + 2u];
    wr[4u * s + 1u] = wr[4u * s + 3u];
}

// (S G)ᵀ applied to four sums (S flips the sign of the last, ½ of G included).
fn gt2(q: vec4<f32>) -> vec3<f32> {
    let h = 0.5 * (q.y + q.z);
    return vec3<f32>(q.x + h, 0.5 * (q.y - q.z), h - q.w);
}

// The 9 taps of pair (k, s) (literals), (S G)ᵀ P (S G), into chunk g's partial sums.
fn wstore(k: u32, s: u32, co0: u32, ci0: u32, g: u32) {
    let co = co0 + k;
    let c = ci0 + s;
    if co < p.cout && c < p.cin {
        let i = (k * CI + s) * 16u;
        let q0 = gt2(wsums(i));
        let q1 = gt2(wsums(i + 4u));
        let q2 = gt2(wsums(i + 8u));
        let q3 = gt2(wsums(i + 12u));
        let h = 0.5 * (q1 + q2);
        let r0 = q0 + h;
        let r1 = 0.5 * (q1 - q2);
        let r2 = h - q3;
        let o = g * p.total + (co * p.cin + c) * 9u;
        out[o] = r0.x;
        out[o + 1u] = r0.y;
        out[o + 2u] = r0.z;
        out[o + 3u] = r1.x;
        out[o + 4u] = r1.y;
        out[o + 5u] = r1.z;
        out[o + 6u] = r2.x;
        out[o + 7u] = r2.y;
        out[o + 8u] = r2.z;
    }
}

fn wstore_co(k: u32, co0: u32, ci0: u32, g: u32) {
    wstore(k, 0u, co0, ci0, g);
    if CI > 1u { wstore(k, 1u, co0, ci0, g); }
    if CI > 2u { wstore(k, 2u, co0, ci0, g); }
    if CI > 3u { wstore(k, 3u, co0, ci0, g); }
}

// p.rows counts tile rows (N · ⌈OH / 2⌉) and p.rpc tile rows per chunk.
fn dw3w_one(gid: vec3<u32>) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    let b = block(id);
    let co0 = b.x;
    let ci0 = b.y;
    let g = b.z;
    let tr = (p.oh + 1u) / 2u;
    let r0 = g * p.rpc;
    let r1 = min(r0 + p.rpc, p.rows);
    for (var col = 0u; col < p.cols; col++) {
        let ox0 = col * RUN;
        at_col = i32(ox0 / 4u) - i32((PAD + PRE) / 4u);
        for (var r = r0; r < r1; r++) {
            let n = r / tr;
            let oy = (r % tr) * 2u;
            let y = i32(oy);
            if r == r0 || oy == 0u {
                wrefill(0u, n, ci0, y);
                if CI > 1u { wrefill(1u, n, ci0 + 1u, y); }
                if CI > 2u { wrefill(2u, n, ci0 + 2u, y); }
                if CI > 3u { wrefill(3u, n, ci0 + 3u, y); }
            }
            wnext(0u, n, ci0, y);
            if CI > 1u { wnext(1u, n, ci0 + 1u, y); }
            if CI > 2u { wnext(2u, n, ci0 + 2u, y); }
            if CI > 3u { wnext(3u, n, ci0 + 3u, y); }
            transform_input(0u);
            if CI > 1u { transform_input(1u); }
            if CI > 2u { transform_input(2u); }
            if CI > 3u { transform_input(3u); }
            load_dys(co0, n, oy, ox0);
            dy_top = dyv;
            below = oy + 1u < p.oh;
            load_dys(co0, n, min(oy + 1u, p.oh - 1u), ox0);
            transform_dy(0u);
            if CO > 1u { transform_dy(1u); }
            if CO > 2u { transform_dy(2u); }
            if CO > 3u { transform_dy(3u); }
            if CO > 4u { transform_dy(4u); }
            if CO > 5u { transform_dy(5u); }
            if CO > 6u { transform_dy(6u); }
            if CO > 7u { transform_dy(7u); }
            wmac_row(0u);
            wmac_row(1u);
            wmac_row(2u);
            wmac_row(3u);
            wadvance(0u);
            if CI > 1u { wadvance(1u); }
            if CI > 2u { wadvance(2u); }
            if CI > 3u { wadvance(3u); }
        }
    }
    wstore_co(0u, co0, ci0, g);
    if CO > 1u { wstore_co(1u, co0, ci0, g); }
    if CO > 2u { wstore_co(2u, co0, ci0, g); }
    if CO > 3u { wstore_co(3u, co0, ci0, g); }
    if CO > 4u { wstore_co(4u, co0, ci0, g); }
    if CO > 5u { wstore_co(5u, co0, ci0, g); }
    if CO > 6u { wstore_co(6u, co0, ci0, g); }
    if CO > 7u { wstore_co(7u, co0, ci0, g); }
}

// The entry points.
// #if SHARE
@compute @workgroup_size(WG)
fn dw(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(subgroup_invocation_id) l: u32) {
    lane = l;
    dw_one(gid);
}

@compute @workgroup_size(WG)
fn dw3(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(subgroup_invocation_id) l: u32) {
    lane = l;
    dw3_one(gid);
}

@compute @workgroup_size(WG)
fn dw3w(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(subgroup_invocation_id) l: u32) {
    lane = l;
    dw3w_one(gid);
}
// #else
@compute @workgroup_size(WG)
fn dw(@builtin(global_invocation_id) gid: vec3<u32>) {
    dw_one(gid);
}

@compute @workgroup_size(WG)
fn dw3(@builtin(global_invocation_id) gid: vec3<u32>) {
    dw3_one(gid);
}

@compute @workgroup_size(WG)
fn dw3w(@builtin(global_invocation_id) gid: vec3<u32>) {
    dw3w_one(gid);
}
// #endif
