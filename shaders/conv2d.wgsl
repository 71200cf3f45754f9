// Direct 2D convolution with a fused epilogue (ops/conv2d.rs): the fast path, for inputs and
// outputs whose widths are multiples of 4 (every conv of the network); conv2d_generic.wgsl covers
// the rest.
//
//   out[n, co, oy, ox] = act(acc * scale[co] + shift[co] (+ residual[n, co, oy, ox]))
//   acc = sum over ci, ky, kx of x[n, ci, oy*S - PAD + ky, ox*S - PAD + kx] * w[co, ci, ky, kx]
//
// Why it looks like this: on lavapipe every storage load is a loop over the 8 SIMD lanes with a
// bounds check per component (a vec4 load costs about as much as 40 FMAs), while arithmetic on
// registers is cheap, so the kernel is organised to do as many FMAs per load as registers allow.
// lavapipe also keeps a local array in registers only when every index into it is a constant, and
// it does not reliably unroll loops, so the register block and the taps of a kernel row are
// written out (through functions whose index arguments are literals) rather than looped over.
//
// Register block. An invocation owns U "units" (U ≤ 4): runs of 8 consecutive output pixels in U
// consecutive output rows, same columns, times COB = 4*CV output channels. The accumulators of a
// unit are one array<vec4<f32>, 32>, element [px * 4 + cv] holding channels 4cv..4cv+3 of pixel px.
//
// Inner loop. For each input channel ci and kernel row ky, each unit needs one input row, as a
// window of QV aligned vec4s (zero outside the image) covering the 8*S + KS - 1 columns its pixels
// read. With stride 1, unit r reads input row oy0 + r + ky - PAD, so consecutive ky share rows
// between units: the windows form a queue of U rows and each ky loads just one new row. For each
// of the KS taps of the row the invocation loads the COB weights of the tap (CV vec4s; the host
// packs weights as [cout/COB][cin][KS][KS][COB]) once for all units and does 8 * COB FMAs per unit,
// reading the window at positions fixed at compile time.
//
// The input may be split along C over up to three tensors x0, x1, x2 (a concatenation that is
// never materialised): entry point conv_cat runs the channel loop over each in turn. Neighbouring invocations
// (lavapipe's SIMD lanes) take neighbouring column runs with the same output-channel block, so
// they follow the same control flow; zero padding is done with clamped indices and selects.
//
// Shared weights (SHARE = 1, chosen by the host for adapters with subgroups of exactly 8, i.e.
// lavapipe). The weight loads are then most of a kernel row's loads (CV vec4s per tap, against
// one input window per row), yet all 8 lanes of a subgroup load the same ones. So each lane loads
// at most 5 of the row's KS * CV vec4s (vec4 j is loaded by lane j % 8) and subgroupBroadcast
// hands them to the other lanes. The host pads the pixel groups to a multiple of 8 so that a
// subgroup never straddles two output-channel blocks; padding lanes compute but do not store.
// Without subgroups the shared code is not compiled at all (the `// #if SHARE` blocks).

const KS: u32 = 3u;
const STRIDE: u32 = 1u;
const PAD: u32 = 1u;
// Output-channel vec4s per invocation (1..4).
const CV: u32 = 4u;
// Units (runs of 8 output pixels in consecutive rows) per invocation (1..4).
const U: u32 = 4u;
// 0: none, 1: ReLU, 2: sigmoid.
const ACT: u32 = 0u;
// 1: add the residual tensor before the activation.
const RES: u32 = 0u;
const WG: u32 = 32u;
// 1: the lanes of each subgroup of 8 share the weight loads (see above).
const SHARE: u32 = 0u;

const COB: u32 = CV * 4u;
// A window starts at the aligned column PRE positions left of the first tap's column.
const PRE: u32 = (4u - PAD % 4u) % 4u;
// Window length in vec4s: positions 0 .. PRE + KS - 1 + 7 * S (at most 7 vec4s for KS ≤ 9).
const QV: u32 = (PRE + KS + 7u * STRIDE + 3u) / 4u;
// Positions used in the window's last vec4 (1..4).
const TAIL: u32 = (PRE + KS - 1u + 7u * STRIDE) % 4u + 1u;

// #include include/conv2d_io.wgsl

// A window of input positions; only the first QV vec4s are used.
alias Win = array<vec4<f32>, 7>;

// The input values of a unit's 8 pixels for one tap.
struct Px {
    a: vec4<f32>,
    b: vec4<f32>,
}

// The COB weights of one tap.
struct Wt {
    w0: vec4<f32>,
    w1: vec4<f32>,
    w2: vec4<f32>,
    w3: vec4<f32>,
}

fn load_wt(i: u32) -> Wt {
    var w: Wt;
    w.w0 = wt[i];
    if CV > 1u { w.w1 = wt[i + 1u]; }
    if CV > 2u { w.w2 = wt[i + 2u]; }
    if CV > 3u { w.w3 = wt[i + 3u]; }
    return w;
}

// A kernel row's weights: KS * CV vec4s from index wi. `begin_row` runs before the row's taps,
// `tap_weights(wi, kx)` gives the COB weights of tap kx (a literal).
// #if SHARE
const ROW: u32 = KS * CV;
// This lane's share of the row: vec4s lane, lane + 8, ... (at most 5 for KS * CV <= 36).
var<private> own0: vec4<f32>;
var<private> own1: vec4<f32>;
var<private> own2: vec4<f32>;
var<private> own3: vec4<f32>;
var<private> own4: vec4<f32>;

fn begin_row(wi: u32) {
    own0 = wt[wi + min(lane, ROW - 1u)];
    if ROW > 8u { own1 = wt[wi + min(lane + 8u, ROW - 1u)]; }
    if ROW > 16u { own2 = wt[wi + min(lane + 16u, ROW - 1u)]; }
    if ROW > 24u { own3 = wt[wi + min(lane + 24u, ROW - 1u)]; }
    if ROW > 32u { own4 = wt[wi + min(lane + 32u, ROW - 1u)]; }
}

// #include include/from_lane.wgsl

// Vec4 j (a literal) of the row, from the lane that loaded it.
fn row_vec(j: u32) -> vec4<f32> {
    var src = own0;
    if j >= 8u { src = own1; }
    if j >= 16u { src = own2; }
    if j >= 24u { src = own3; }
    if j >= 32u { src = own4; }
    return from_lane(src, j % 8u);
}

fn tap_weights(wi: u32, kx: u32) -> Wt {
    var w: Wt;
    w.w0 = row_vec(kx * CV);
    if CV > 1u { w.w1 = row_vec(kx * CV + 1u); }
    if CV > 2u { w.w2 = row_vec(kx * CV + 2u); }
    if CV > 3u { w.w3 = row_vec(kx * CV + 3u); }
    return w;
}
// #else
fn begin_row(wi: u32) {}

fn tap_weights(wi: u32, kx: u32) -> Wt {
    return load_wt(wi + kx * CV);
}
// #endif

// acc[i] += x * w for the COB channels of pixel i (i is a literal at every call).
fn mac_px(acc: ptr<private, array<vec4<f32>, 32>>, i: u32, x: f32, w: Wt) {
    let xv = vec4<f32>(x);
    (*acc)[i * 4u] = fma(xv, w.w0, (*acc)[i * 4u]);
    if CV > 1u { (*acc)[i * 4u + 1u] = fma(xv, w.w1, (*acc)[i * 4u + 1u]); }
    if CV > 2u { (*acc)[i * 4u + 2u] = fma(xv, w.w2, (*acc)[i * 4u + 2u]); }
    if CV > 3u { (*acc)[i * 4u + 3u] = fma(xv, w.w3, (*acc)[i * 4u + 3u]); }
}

fn mac(acc: ptr<private, array<vec4<f32>, 32>>, x: Px, w: Wt) {
    mac_px(acc, 0u, x.a.x, w);
    mac_px(acc, 1u, x.a.y, w);
    mac_px(acc, 2u, x.a.z, w);
    mac_px(acc, 3u, x.a.w, w);
    mac_px(acc, 4u, x.b.x, w);
    mac_px(acc, 5u, x.b.y, w);
    mac_px(acc, 6u, x.b.z, w);
    mac_px(acc, 7u, x.b.w, w);
}

fn activate(v: vec4<f32>) -> vec4<f32> {
    if ACT == 1u {
        return max(v, vec4<f32>(0.0));
    }
    if ACT == 2u {
        let s = 1.0 / (1.0 + exp(-abs(v)));
        return select(1.0 - s, s, v >= vec4<f32>(0.0));
    }
    return v;
}

// Per-invocation state. Position: batch, first output row and column, first window column
// (in vec4s: ox0*S - PAD - PRE is a multiple of 4).
var<private> at_n: u32;
var<private> at_oy: u32;
var<private> at_ox: u32;
var<private> at_col: i32;
// Whether the pixel group exists (padding lanes only help load weights), and the lane.
var<private> live: bool;
var<private> lane: u32;
// Accumulators of the U units.
var<private> acc0: array<vec4<f32>, 32>;
var<private> acc1: array<vec4<f32>, 32>;
var<private> acc2: array<vec4<f32>, 32>;
var<private> acc3: array<vec4<f32>, 32>;
// The input-row windows of the U units: position j of a window (element j / 4, component
// j % 4) is input column 4 * at_col + j. With stride 1 they form a queue over kernel rows.
var<private> r0: Win;
var<private> r1: Win;
var<private> r2: Win;
var<private> r3: Win;

// #include include/conv2d_rows.wgsl

// Vec4 e (a literal) of a window of input tensor seg (a literal): a single value where the
// window uses only one of its positions (the first vec4 with PRE = 3, the last with TAIL = 1),
// since every load costs a loop over the lanes per component.
fn part(seg: u32, r: Row, k: i32, e: u32) -> vec4<f32> {
    if e == 0u && PRE == 3u {
        return vec4<f32>(0.0, 0.0, 0.0, ls(seg, r, k, 3u));
    }
    if e == QV - 1u && TAIL == 1u {
        return vec4<f32>(ls(seg, r, k + i32(e), 0u), 0.0, 0.0, 0.0);
    }
    return ld(seg, r, k + i32(e));
}

// The window of input row iy of channel ci of input tensor seg (c channels; seg a literal at
// every call site of `channel`, so the branches fold away).
fn fetch(seg: u32, c: u32, ci: u32, iy: i32) -> Win {
    let r = row_at(c, ci, iy);
    let k = at_col;
    var q: Win;
    q[0] = part(seg, r, k, 0u);
    q[1] = part(seg, r, k, 1u);
    if QV > 2u { q[2] = part(seg, r, k, 2u); }
    if QV > 3u { q[3] = part(seg, r, k, 3u); }
    if QV > 4u { q[4] = part(seg, r, k, 4u); }
    if QV > 5u { q[5] = part(seg, r, k, 5u); }
    if QV > 6u { q[6] = part(seg, r, k, 6u); }
    return q;
}

// Input row of unit u (output row at_oy + u) for kernel row ky.
fn iy_of(u: u32, ky: u32) -> i32 {
    return i32((at_oy + u) * STRIDE + ky) - i32(PAD);
}

// Position j of a window (j is a literal at every call, so this folds to a register).
fn at(q: ptr<private, Win>, j: u32) -> f32 {
    return (*q)[j / 4u][j % 4u];
}

// The inputs of a unit's 8 pixels for tap kx: window positions PRE + kx + i * S.
fn pixels(q: ptr<private, Win>, kx: u32) -> Px {
    let o = PRE + kx;
    let s = STRIDE;
    return Px(
        vec4<f32>(at(q, o), at(q, o + s), at(q, o + 2u * s), at(q, o + 3u * s)),
        vec4<f32>(at(q, o + 4u * s), at(q, o + 5u * s), at(q, o + 6u * s), at(q, o + 7u * s)),
    );
}

// Tap kx (a literal) of the current kernel row for every unit; the row's weights start at wi.
fn tap(wi: u32, kx: u32) {
    let w = tap_weights(wi, kx);
    mac(&acc0, pixels(&r0, kx), w);
    if U > 1u { mac(&acc1, pixels(&r1, kx), w); }
    if U > 2u { mac(&acc2, pixels(&r2, kx), w); }
    if U > 3u { mac(&acc3, pixels(&r3, kx), w); }
}

// The KS taps of one kernel row, whose weights start at vec4 index wi, written out.
fn row_taps(wi: u32) {
    begin_row(wi);
    tap(wi, 0u);
    if KS > 1u { tap(wi, 1u); }
    if KS > 2u { tap(wi, 2u); }
    if KS > 3u { tap(wi, 3u); }
    if KS > 4u { tap(wi, 4u); }
    if KS > 5u { tap(wi, 5u); }
    if KS > 6u { tap(wi, 6u); }
    if KS > 7u { tap(wi, 7u); }
    if KS > 8u { tap(wi, 8u); }
}

// Stride 1: rotates the row queue for the next kernel row; the newest row (that of the last
// unit) is `fresh`.
fn rotate(fresh: Win) {
    if U == 1u {
        r0 = fresh;
    } else if U == 2u {
        r0 = r1;
        r1 = fresh;
    } else if U == 3u {
        r0 = r1;
        r1 = r2;
        r2 = fresh;
    } else {
        r0 = r1;
        r1 = r2;
        r2 = r3;
        r3 = fresh;
    }
}

// All kernel rows of channel ci of input tensor seg (c channels, seg a literal); the weights of
// the channel start at vec4 index wi. Every call site of a function is inlined before the
// constants fold, so the (large) taps are called from one place here, and `channel` from as few
// places as possible: once in `conv`, three times in `conv_cat`.
fn channel(seg: u32, c: u32, ci: u32, wi: u32) {
    if STRIDE == 1u {
        if U > 1u { r1 = fetch(seg, c, ci, iy_of(0u, 0u)); }
        if U > 2u { r2 = fetch(seg, c, ci, iy_of(1u, 0u)); }
        if U > 3u { r3 = fetch(seg, c, ci, iy_of(2u, 0u)); }
    }
    for (var ky = 0u; ky < KS; ky++) {
        if STRIDE == 1u {
            rotate(fetch(seg, c, ci, iy_of(U - 1u, ky)));
        } else {
            r0 = fetch(seg, c, ci, iy_of(0u, ky));
            if U > 1u { r1 = fetch(seg, c, ci, iy_of(1u, ky)); }
            if U > 2u { r2 = fetch(seg, c, ci, iy_of(2u, ky)); }
            if U > 3u { r3 = fetch(seg, c, ci, iy_of(3u, ky)); }
        }
        row_taps(wi + ky * KS * CV);
    }
}

// Writes output channel co for pixels 4g..4g+3 of unit u.
fn store4(u: u32, co: u32, g: u32, v: vec4<f32>, scale: f32, shift: f32) {
    let oy = at_oy + u;
    let ox = at_ox + 4u * g;
    if live && co < p.cout && oy < p.oh && ox < p.ow {
        let o = (((at_n * p.cout + co) * p.oh + oy) * p.ow + ox) / 4u;
        var y = fma(v, vec4<f32>(scale), vec4<f32>(shift));
        if RES == 1u {
            y += res[o];
        }
        out[o] = activate(y);
    }
}

// Accumulator (pixel 4g + k, channel vec4 cv) of unit u, for a (u, g, cv) computed at run time
// and k a literal: a chain of selects over the candidates. The epilogue loops over (u, cv, g)
// so that its stores exist once rather than U * CV * 8 times: lavapipe's compile time grows
// with the number of memory accesses in the code, and a computed index into the accumulators
// would take them out of registers.
fn take(v: vec4<f32>, acc: ptr<private, array<vec4<f32>, 32>>, is_u: bool, g: u32, cv: u32, k: u32) -> vec4<f32> {
    var r = select(v, (*acc)[k * 4u], is_u && g == 0u && cv == 0u);
    r = select(r, (*acc)[(4u + k) * 4u], is_u && g == 1u && cv == 0u);
    if CV > 1u {
        r = select(r, (*acc)[k * 4u + 1u], is_u && g == 0u && cv == 1u);
        r = select(r, (*acc)[(4u + k) * 4u + 1u], is_u && g == 1u && cv == 1u);
    }
    if CV > 2u {
        r = select(r, (*acc)[k * 4u + 2u], is_u && g == 0u && cv == 2u);
        r = select(r, (*acc)[(4u + k) * 4u + 2u], is_u && g == 1u && cv == 2u);
    }
    if CV > 3u {
        r = select(r, (*acc)[k * 4u + 3u], is_u && g == 0u && cv == 3u);
        r = select(r, (*acc)[(4u + k) * 4u + 3u], is_u && g == 1u && cv == 3u);
    }
    return r;
}

fn pick(u: u32, g: u32, cv: u32, k: u32) -> vec4<f32> {
    var v = take(vec4<f32>(0.0), &acc0, u == 0u, g, cv, k);
    if U > 1u { v = take(v, &acc1, u == 1u, g, cv, k); }
    if U > 2u { v = take(v, &acc2, u == 2u, g, cv, k); }
    if U > 3u { v = take(v, &acc3, u == 3u, g, cv, k); }
    return v;
}

// Applies the epilogue and writes the block: for each unit u, channel vec4 cv and pixels
// 4g..4g+3, transposes the 4×4 block (pixels × channels) into one vec4 of pixels per channel.
fn finish(cb: u32) {
    for (var j = 0u; j < U * CV * 2u; j++) {
        let g = j % 2u;
        let cv = (j / 2u) % CV;
        let u = j / (2u * CV);
        let a = pick(u, g, cv, 0u);
        let b = pick(u, g, cv, 1u);
        let c = pick(u, g, cv, 2u);
        let d = pick(u, g, cv, 3u);
        let scale = epi[cb * CV + cv];
        let shift = epi[p.shift_at + cb * CV + cv];
        let co = cb * COB + cv * 4u;
        store4(u, co, g, vec4<f32>(a.x, b.x, c.x, d.x), scale.x, shift.x);
        store4(u, co + 1u, g, vec4<f32>(a.y, b.y, c.y, d.y), scale.y, shift.y);
        store4(u, co + 2u, g, vec4<f32>(a.z, b.z, c.z, d.z), scale.z, shift.z);
        store4(u, co + 3u, g, vec4<f32>(a.w, b.w, c.w, d.w), scale.w, shift.w);
    }
}

// Position of the invocation: output-channel block and pixel group. Pixel groups beyond the
// real ones (padding, with SHARE) take the last real one's position.
fn start(id: u32) -> u32 {
    let per_image = p.blocks * p.cols;
    let real = p.n * per_image;
    live = id % p.groups < real;
    let g = min(id % p.groups, real - 1u);
    let rem = g % per_image;
    at_n = g / per_image;
    at_oy = (rem / p.cols) * U;
    at_ox = (rem % p.cols) * 8u;
    at_col = i32(at_ox * STRIDE / 4u) - i32((PAD + PRE) / 4u);
    return id / p.groups;
}

// One input tensor (x1 and x2 are not read).
fn conv_one(gid: vec3<u32>, zero: u32) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    let cb = start(id);
    let per_channel = KS * KS * CV;
    let wi = cb * p.cin * per_channel;
    for (var ci = 0u; ci < p.c0 + zero; ci++) {
        channel(0u, p.c0, ci, wi + ci * per_channel);
    }
    finish(cb);
}

// Up to three input tensors read as one concatenation along C (c1 or c2 may be 0).
fn conv_three(gid: vec3<u32>, zero: u32) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    let cb = start(id);
    let per_channel = KS * KS * CV;
    let wi = cb * p.cin * per_channel;
    for (var ci = 0u; ci < p.c0 + zero; ci++) {
        channel(0u, p.c0, ci, wi + ci * per_channel);
    }
    let w1 = wi + p.c0 * per_channel;
    for (var ci = 0u; ci < p.c1 + zero; ci++) {
        channel(1u, p.c1, ci, w1 + ci * per_channel);
    }
    let w2 = w1 + p.c1 * per_channel;
    for (var ci = 0u; ci < p.c2 + zero; ci++) {
        channel(2u, p.c2, ci, w2 + ci * per_channel);
    }
    finish(cb);
}

// `zero` is num_workgroups.z >> 16, always 0 (grids are [x, y, 1], at most 65535 per dimension)
// but opaque to the driver. It keeps the channel-loop bounds from being computed from uniforms
// alone: lavapipe (Mesa 22.3) "inlines" uniforms that bound loops, recompiling the pipeline with
// their values at every bind and never freeing the variant, so a replayed recording grew by
// megabytes per submission (tests/memory_growth.rs).

// The entry points. With SHARE, p.invocations is a multiple of 8, so whole subgroups return at
// the bounds check, or none of their lanes.
// #if SHARE
@compute @workgroup_size(WG)
fn conv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(subgroup_invocation_id) l: u32) {
    lane = l;
    conv_one(gid, nwg.z >> 16u);
}

@compute @workgroup_size(WG)
fn conv_cat(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(subgroup_invocation_id) l: u32) {
    lane = l;
    conv_three(gid, nwg.z >> 16u);
}
// #else
@compute @workgroup_size(WG)
fn conv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    conv_one(gid, nwg.z >> 16u);
}

@compute @workgroup_size(WG)
fn conv_cat(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    conv_three(gid, nwg.z >> 16u);
}
// #endif
