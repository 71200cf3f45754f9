// 1×1 convolution (stride 1 or 2, no padding) with the fused epilogue of conv2d.wgsl, for
// adapters with subgroups of 8 (ops/conv2d.rs, Method::Pointwise: lavapipe):
//
//   out[n, co, oy, ox] = act(acc * scale[co] + shift[co] (+ residual[n, co, oy, ox]))
//   acc = sum over ci of x[n, ci, oy*S, ox*S] * w[co, ci]
//
// A 1×1 conv is a matrix product, and on lavapipe its cost is the loads (every storage load is
// a loop over the 8 SIMD lanes, see conv2d.wgsl). Per input channel, a lane of the direct kernel
// loads its 16 pixels and the 16 weights of its channel block: 32 values for 256 multiply-adds.
// Here a lane owns few pixels and many output channels, and the lanes of a subgroup, which
// share the channel block, share the weight loads: per input channel a lane loads its 8 pixels
// and 4·NV/8 weights, then takes the others' weights with subgroupBroadcast. With NV = 16
// (64 output channels) that is 16 values for 512 multiply-adds.
//
// The 512 accumulators do not fit in registers: lavapipe keeps them in its spill area, so the
// channels go in pairs and each accumulator visit does the multiply-adds of both, which halves
// the spill traffic per multiply-add; four per visit gain nothing more (docs/performance.md).
//
// Register block. An invocation owns 8 output pixels, as two quads (4 consecutive pixels of one
// output row; ow is a multiple of 4, so a quad never straddles rows, while the two quads may
// lie in different rows or images), times COB = 4·NV output channels. Accumulator [px * NV + v]
// holds channels 4v..4v+3 of pixel px (quad px / 4).
//
// Weights. The layer's direct packing is read as it is: [cout/16][cin][16] (conv2d.wgsl with
// CV = 4), so output-channel vec4 v of block cb is sub-block (cb·NV + v) / 4, vec4 v % 4. The
// input channels go in chunks of 8: lane l loads vec4s l, l + 8, ... of the chunk's 8·NV (NV
// of them, `own`), i.e. channel k, vec4 v sits in own[k·NV/8 + v/8] of lane v % 8. Channels
// past cin (the last chunk) read as zero inputs at clamped indices; output channels past cout
// read clamped weights and are never stored.
//
// The activation and the residual are run-time parameters (p.act, p.res: uniform branches,
// cheap) rather than constants, so that one pipeline per stride, block and workgroup size
// serves every layer: lavapipe takes about 9 s to compile each.
//
// The host pads the pixel groups to a multiple of 8 so that a subgroup never straddles two
// channel blocks; padding lanes compute but do not store.

const STRIDE: u32 = 1u;
// Output-channel vec4s per invocation: 8 or 16.
const NV: u32 = 16u;
const WG: u32 = 32u;

const COB: u32 = NV * 4u;

// #include include/conv2d_io.wgsl
// #include include/conv2d_epilogue.wgsl
// #include include/from_lane.wgsl

var<private> lane: u32;
// Whether the pixel group exists (padding lanes only help load weights).
var<private> live: bool;
var<private> acc: array<vec4<f32>, 128>;
// This lane's share of the current chunk's weights.
var<private> own: array<vec4<f32>, 16>;
// Per quad: index of its first input value in channel 0 (plane stride p.h * p.w), of its first
// output value in channel 0 (plane stride p.oh * p.ow), and whether it exists.
var<private> in0: u32;
var<private> in1: u32;
var<private> out0: u32;
var<private> out1: u32;
var<private> ok0: bool;
var<private> ok1: bool;

// Quad q of the whole batch (the last real one stands in for those beyond it).
fn place(q: u32, quad_in: ptr<private, u32>, quad_out: ptr<private, u32>) -> bool {
    let per_image = p.oh * p.ow / 4u;
    let real = p.n * per_image;
    let qq = min(q, real - 1u);
    let n = qq / per_image;
    let rem = qq % per_image;
    let oy = rem / (p.ow / 4u);
    let ox = (rem % (p.ow / 4u)) * 4u;
    *quad_in = n * p.cin * p.h * p.w + (oy * p.w + ox) * STRIDE;
    *quad_out = n * p.cout * p.oh * p.ow + oy * p.ow + ox;
    return q < real;
}

// The 4 inputs of a quad in channel ci (zero past cin).
fn quad(first: u32, ci: u32) -> vec4<f32> {
    let s = first + min(ci, p.cin - 1u) * p.h * p.w;
    var v: vec4<f32>;
    if STRIDE == 1u {
        v = x0[s / 4u];
    } else {
        // Columns 2·ox .. 2·ox + 6 (s is a multiple of 8): components .x and .z of two vec4s.
        let i = s / 4u;
        v = vec4<f32>(x0[i].x, x0[i].z, x0[i + 1u].x, x0[i + 1u].z);
    }
    return select(vec4<f32>(0.0), v, ci < p.cin);
}

// Vec4 lane + 8m of the chunk from c8 (m a literal): channel c8 + (lane + 8m) / NV, output vec4
// (lane + 8m) % NV of the block.
fn load_own(cb: u32, c8: u32, m: u32) -> vec4<f32> {
    let flat = lane + 8u * m;
    let ci = c8 + flat / NV;
    let v = cb * NV + flat % NV;
    return wt[min(((v / 4u) * p.cin + ci) * 4u + v % 4u, arrayLength(&wt) - 1u)];
}

fn load_chunk(cb: u32, c8: u32) {
    own[0] = load_own(cb, c8, 0u);
    own[1] = load_own(cb, c8, 1u);
    own[2] = load_own(cb, c8, 2u);
    own[3] = load_own(cb, c8, 3u);
    own[4] = load_own(cb, c8, 4u);
    own[5] = load_own(cb, c8, 5u);
    own[6] = load_own(cb, c8, 6u);
    own[7] = load_own(cb, c8, 7u);
    if NV > 8u {
        own[8] = load_own(cb, c8, 8u);
        own[9] = load_own(cb, c8, 9u);
        own[10] = load_own(cb, c8, 10u);
        own[11] = load_own(cb, c8, 11u);
        own[12] = load_own(cb, c8, 12u);
        own[13] = load_own(cb, c8, 13u);
        own[14] = load_own(cb, c8, 14u);
        own[15] = load_own(cb, c8, 15u);
    }
}

// acc[px * NV + v] += x * w + y * u for the 8 pixels of two input channels (v a literal): the
// accumulators live in the spill area, so each visit does two multiply-adds.
fn mac(v: u32, a: vec4<f32>, b: vec4<f32>, w: vec4<f32>, c: vec4<f32>, d: vec4<f32>, u: vec4<f32>) {
    acc[v] = fma(vec4<f32>(c.x), u, fma(vec4<f32>(a.x), w, acc[v]));
    acc[NV + v] = fma(vec4<f32>(c.y), u, fma(vec4<f32>(a.y), w, acc[NV + v]));
    acc[2u * NV + v] = fma(vec4<f32>(c.z), u, fma(vec4<f32>(a.z), w, acc[2u * NV + v]));
    acc[3u * NV + v] = fma(vec4<f32>(c.w), u, fma(vec4<f32>(a.w), w, acc[3u * NV + v]));
    acc[4u * NV + v] = fma(vec4<f32>(d.x), u, fma(vec4<f32>(b.x), w, acc[4u * NV + v]));
    acc[5u * NV + v] = fma(vec4<f32>(d.y), u, fma(vec4<f32>(b.y), w, acc[5u * NV + v]));
    acc[6u * NV + v] = fma(vec4<f32>(d.z), u, fma(vec4<f32>(b.z), w, acc[6u * NV + v]));
    acc[7u * NV + v] = fma(vec4<f32>(d.w), u, fma(vec4<f32>(b.w), w, acc[7u * NV + v]));
}

// Output vec4 v (a literal) of chunk channel k (a literal), from the lane that loaded it.
fn weight(k: u32, v: u32) -> vec4<f32> {
    return from_lane(own[k * NV / 8u + v / 8u], v % 8u);
}

// Output vec4s v0 .. v0 + 7 (v0 a literal) of chunk channels k and k + 1, whose inputs are a, b
// (channel k) and c, d (channel k + 1).
fn mac8(k: u32, v0: u32, a: vec4<f32>, b: vec4<f32>, c: vec4<f32>, d: vec4<f32>) {
    mac(v0, a, b, weight(k, v0), c, d, weight(k + 1u, v0));
    mac(v0 + 1u, a, b, weight(k, v0 + 1u), c, d, weight(k + 1u, v0 + 1u));
    mac(v0 + 2u, a, b, weight(k, v0 + 2u), c, d, weight(k + 1u, v0 + 2u));
    mac(v0 + 3u, a, b, weight(k, v0 + 3u), c, d, weight(k + 1u, v0 + 3u));
    mac(v0 + 4u, a, b, weight(k, v0 + 4u), c, d, weight(k + 1u, v0 + 4u));
    mac(v0 + 5u, a, b, weight(k, v0 + 5u), c, d, weight(k + 1u, v0 + 5u));
    mac(v0 + 6u, a, b, weight(k, v0 + 6u), c, d, weight(k + 1u, v0 + 6u));
    mac(v0 + 7u, a, b, weight(k, v0 + 7u), c, d, weight(k + 1u, v0 + 7u));
}

// Chunk channels k and k + 1 (k a literal): input channels ci and ci + 1.
fn channels(k: u32, ci: u32) {
    let a = quad(in0, ci);
    let b = quad(in1, ci);
    let c = quad(in0, ci + 1u);
    let d = quad(in1, ci + 1u);
    mac8(k, 0u, a, b, c, d);
    if NV > 8u {
        mac8(k, 8u, a, b, c, d);
    }
}

// Writes output channel co of a quad (its first output value in channel 0: first).
fn store4(ok: bool, first: u32, co: u32, v: vec4<f32>, scale: f32, shift: f32) {
    if live && ok && co < p.cout {
        let o = (first + co * p.oh * p.ow) / 4u;
        write_out(o, v, scale, shift);
    }
}

// The epilogue of output vec4 v (a literal): for both quads, transposes the 4×4 block (pixels ×
// channels) into one vec4 of pixels per channel.
fn finish_vec(cb: u32, v: u32) {
    let e = min(cb * NV + v, p.shift_at - 1u);
    let scale = epi[e];
    let shift = epi[p.shift_at + e];
    let co = (cb * NV + v) * 4u;
    let a = acc[v];
    let b = acc[NV + v];
    let c = acc[2u * NV + v];
    let d = acc[3u * NV + v];
    store4(ok0, out0, co, vec4<f32>(a.x, b.x, c.x, d.x), scale.x, shift.x);
    store4(ok0, out0, co + 1u, vec4<f32>(a.y, b.y, c.y, d.y), scale.y, shift.y);
    store4(ok0, out0, co + 2u, vec4<f32>(a.z, b.z, c.z, d.z), scale.z, shift.z);
    store4(ok0, out0, co + 3u, vec4<f32>(a.w, b.w, c.w, d.w), scale.w, shift.w);
    let a1 = acc[4u * NV + v];
    let b1 = acc[5u * NV + v];
    let c1 = acc[6u * NV + v];
    let d1 = acc[7u * NV + v];
    store4(ok1, out1, co, vec4<f32>(a1.x, b1.x, c1.x, d1.x), scale.x, shift.x);
    store4(ok1, out1, co + 1u, vec4<f32>(a1.y, b1.y, c1.y, d1.y), scale.y, shift.y);
    store4(ok1, out1, co + 2u, vec4<f32>(a1.z, b1.z, c1.z, d1.z), scale.z, shift.z);
    store4(ok1, out1, co + 3u, vec4<f32>(a1.w, b1.w, c1.w, d1.w), scale.w, shift.w);
}

// Written out for every v: choosing the accumulators of a v computed at run time (a chain of
// selects) is slower, even with 1024 input channels, though it compiles faster on lavapipe.
fn finish(cb: u32) {
    finish_vec(cb, 0u);
    finish_vec(cb, 1u);
    finish_vec(cb, 2u);
    finish_vec(cb, 3u);
    finish_vec(cb, 4u);
    finish_vec(cb, 5u);
    finish_vec(cb, 6u);
    finish_vec(cb, 7u);
    if NV > 8u {
        finish_vec(cb, 8u);
        finish_vec(cb, 9u);
        finish_vec(cb, 10u);
        finish_vec(cb, 11u);
        finish_vec(cb, 12u);
        finish_vec(cb, 13u);
        finish_vec(cb, 14u);
        finish_vec(cb, 15u);
    }
}

// p.invocations is a multiple of 8, so whole subgroups return at the bounds check, or none of
// their lanes.
@compute @workgroup_size(WG)
fn conv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(subgroup_invocation_id) l: u32) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    lane = l;
    let g = id % p.groups;
    let cb = id / p.groups;
    live = g < (p.n * p.oh * p.ow / 4u + 1u) / 2u;
    ok0 = place(2u * g, &in0, &out0);
    ok1 = place(2u * g + 1u, &in1, &out1);
    for (var c8 = 0u; c8 < p.cin; c8 += 8u) {
        load_chunk(cb, c8);
        channels(0u, c8);
        channels(2u, c8 + 2u);
        channels(4u, c8 + 4u);
        channels(6u, c8 + 6u);
    }
    finish(cb);
}
