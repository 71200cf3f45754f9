// 3×3, stride 1, padding 1 convolution by Winograd's minimal filtering F(2×2, 3×3), with the
// same fused epilogue as conv2d.wgsl (ops/conv2d.rs picks it on CPU adapters):
//
//   out[n, co, oy, ox] = act(acc * scale[co] + shift[co] (+ residual[n, co, oy, ox]))
//
// Each 2×2 block of outputs is Aᵀ [ Σ_ci (G g Gᵀ) ⊙ (Bᵀ d B) ] A, where d is the 4×4 input patch
// and g the 3×3 kernel of (co, ci): 16 multiply-adds per input channel instead of 36. The host
// transforms the weights once (U = G g Gᵀ, packed as [cout/COB][cin][16][COB]), so the inner
// loop only transforms the input patches (adds) and accumulates 16 products per output channel.
//
// Why it pays on lavapipe (see conv2d.wgsl): the direct kernel spends its time in the FMAs of
// its register block and in loads. This kernel loads the input rows of its outputs and does
// 2.25× fewer multiply-adds. Its weight loads would then cost most of the time (every storage
// load is a per-lane loop), so the 8 lanes of a subgroup, which share an output-channel block,
// share them: lane l loads transformed positions l and l + 8 of the channel and
// subgroupBroadcast hands each to the others. The kernel is only used with subgroups of 8
// (GpuContext::subgroup_size); the host pads the pixel groups to a multiple of 8 so that a
// subgroup never straddles two channel blocks, and padding lanes compute but do not store.
//
// Register block. An invocation owns TR rows of 4 horizontally adjacent 2×2 tiles (8 output
// columns by 2·TR rows) times 16 output channels (CV = 4 vec4s); the accumulators hold the
// transformed products, element [((r * 16 + k) * 4 + t) * CV + cv] for tile row r, transformed
// position k (0..15, row-major 4×4), tile t and output-channel vec4 cv: 1024 floats per row of
// tiles, which lavapipe keeps in its spill area. The input windows are those of conv2d.wgsl with
// PAD = 1: 4 aligned vec4s per input row, position j being input column at_ox - 4 + j; tile t
// reads positions 3 + 2t .. 6 + 2t of its 4 rows. The host takes TR = 2: the two rows of tiles
// read 6 input rows instead of 8 and share each broadcast weight, which measured 1.1–1.24×
// faster than TR = 1 once the weights were shared (before that, about as fast). Fewer channels
// per invocation ran slower.

// lavapipe takes about a minute to compile this kernel with TR = 2 (LLVM placing its 2048
// accumulators; 10–30 s with TR = 1), so its block is fixed and two pipelines serve every
// layer: the activation and the residual are run-time parameters (uniform branches, cheap)
// rather than constants. Only the concatenation is a constant (CAT): with it the kernel has
// three copies of the channel loop, one per input tensor, because choosing the tensor per
// channel at run time cost 20–40%.
//
const WG: u32 = 32u;
// 1: the input channels are those of x0, x1 and x2 (p.c1 or p.c2 may be 0); 0: only x0.
const CAT: u32 = 0u;
// Rows of tiles per invocation (1 or 2; see above).
const TR: u32 = 1u;

// Output-channel vec4s per invocation, and channels.
const CV: u32 = 4u;
const COB: u32 = CV * 4u;

// #include include/conv2d_io.wgsl
// #include include/conv2d_epilogue.wgsl

// One input row of the invocation: input columns at_ox - 4 .. at_ox + 11, of which the tiles
// read at_ox - 1 .. at_ox + 8, so q0 holds only its .w and q3 only its .x: those two are
// single-value loads (every load costs a loop over the lanes per component; 1.05×, measured).
struct Win {
    q0: vec4<f32>,
    q1: vec4<f32>,
    q2: vec4<f32>,
    q3: vec4<f32>,
}

// The COB transformed weights of one position.
struct Wt {
    w0: vec4<f32>,
    w1: vec4<f32>,
    w2: vec4<f32>,
    w3: vec4<f32>,
}

// A row of the input transform, for the 4 tiles at once (component t is tile t).
struct Hrow {
    e0: vec4<f32>,
    e1: vec4<f32>,
    e2: vec4<f32>,
    e3: vec4<f32>,
}

var<private> at_n: u32;
// Whether the invocation's pixel group exists (padding lanes only help load weights).
var<private> live: bool;
var<private> lane: u32;
// This lane's share of the channel's transformed weights: positions lane and lane + 8.
var<private> own_lo: Wt;
var<private> own_hi: Wt;
var<private> at_oy: u32;
var<private> at_ox: u32;
var<private> at_col: i32;
var<private> acc: array<vec4<f32>, 512>;
// The block's outputs after the output transform, [((dy * 2 + g) * CV + cv) * 4 + i] holding
// the channels of vec4 cv at pixel 4g + i of output row at_oy + dy.
var<private> outv: array<vec4<f32>, 128>;

// #include include/conv2d_rows.wgsl

fn win0(c: u32, ci: u32, iy: i32) -> Win {
    let r = row_at(c, ci, iy);
    let k = at_col;
    let first = vec4<f32>(0.0, 0.0, 0.0, ls0(r, k, 3u));
    let last = vec4<f32>(ls0(r, k + 3, 0u), 0.0, 0.0, 0.0);
    return Win(first, ld0(r, k + 1), ld0(r, k + 2), last);
}

fn win1(c: u32, ci: u32, iy: i32) -> Win {
    let r = row_at(c, ci, iy);
    let k = at_col;
    let first = vec4<f32>(0.0, 0.0, 0.0, ls1(r, k, 3u));
    let last = vec4<f32>(ls1(r, k + 3, 0u), 0.0, 0.0, 0.0);
    return Win(first, ld1(r, k + 1), ld1(r, k + 2), last);
}

fn win2(c: u32, ci: u32, iy: i32) -> Win {
    let r = row_at(c, ci, iy);
    let k = at_col;
    let first = vec4<f32>(0.0, 0.0, 0.0, ls2(r, k, 3u));
    let last = vec4<f32>(ls2(r, k + 3, 0u), 0.0, 0.0, 0.0);
    return Win(first, ld2(r, k + 1), ld2(r, k + 2), last);
}

fn fetch(seg: u32, c: u32, ci: u32, iy: i32) -> Win {
    if seg == 0u {
        return win0(c, ci, iy);
    }
    if seg == 1u {
        return win1(c, ci, iy);
    }
    return win2(c, ci, iy);
}

// Bᵀ d along a row, for the 4 tiles: d_k of tile t is window position 3 + 2t + k, so
// d0 = positions 3, 5, 7, 9 = (q0.w, q1.y, q1.w, q2.y), and so on for k = 1..3.
fn hrow(q: Win) -> Hrow {
    let d0 = vec4<f32>(q.q0.w, q.q1.y, q.q1.w, q.q2.y);
    let d1 = vec4<f32>(q.q1.x, q.q1.z, q.q2.x, q.q2.z);
    let d2 = vec4<f32>(q.q1.y, q.q1.w, q.q2.y, q.q2.w);
    let d3 = vec4<f32>(q.q1.z, q.q2.x, q.q2.z, q.q3.x);
    return Hrow(d0 - d2, d1 + d2, d2 - d1, d1 - d3);
}

fn load_wt(i: u32) -> Wt {
    return Wt(wt[i], wt[i + 1u], wt[i + 2u], wt[i + 3u]);
}

// acc[(k * 4 + t) * CV + cv] += x * w for the 16 channels (i = k * 4 + t is a literal).
fn mac_t(i: u32, x: f32, w: Wt) {
    let xv = vec4<f32>(x);
    acc[i * CV] = fma(xv, w.w0, acc[i * CV]);
    acc[i * CV + 1u] = fma(xv, w.w1, acc[i * CV + 1u]);
    acc[i * CV + 2u] = fma(xv, w.w2, acc[i * CV + 2u]);
    acc[i * CV + 3u] = fma(xv, w.w3, acc[i * CV + 3u]);
}

// Row a (a literal) of Bᵀ applied across 4 consecutive row transforms.
fn down(a: u32, h0: vec4<f32>, h1: vec4<f32>, h2: vec4<f32>, h3: vec4<f32>) -> vec4<f32> {
    if a == 0u {
        return h0 - h2;
    }
    if a == 1u {
        return h1 + h2;
    }
    if a == 2u {
        return h2 - h1;
    }
    return h1 - h3;
}

// #include include/from_lane.wgsl

// The transformed weights of position k (a literal), from the lane that loaded them.
fn shared_wt(k: u32) -> Wt {
    var src = own_lo;
    if k >= 8u {
        src = own_hi;
    }
    let l = k % 8u;
    return Wt(from_lane(src.w0, l), from_lane(src.w1, l), from_lane(src.w2, l), from_lane(src.w3, l));
}

// Transformed position k = 4a + b (literals) for the 4 tiles: c0..c3 are column b of the row
// transforms of the 4 input rows (component t: tile t).
// With TR = 2, d0..d3 are those of the second row of tiles (input rows 2..5).
fn position(a: u32, b: u32, c0: vec4<f32>, c1: vec4<f32>, c2: vec4<f32>, c3: vec4<f32>, d0: vec4<f32>, d1: vec4<f32>, d2: vec4<f32>, d3: vec4<f32>) {
    let k = 4u * a + b;
    let w = shared_wt(k);
    let v = down(a, c0, c1, c2, c3);
    mac_t(k * 4u, v.x, w);
    mac_t(k * 4u + 1u, v.y, w);
    mac_t(k * 4u + 2u, v.z, w);
    mac_t(k * 4u + 3u, v.w, w);
    if TR > 1u {
        let u = down(a, d0, d1, d2, d3);
        mac_t(64u + k * 4u, u.x, w);
        mac_t(64u + k * 4u + 1u, u.y, w);
        mac_t(64u + k * 4u + 2u, u.z, w);
        mac_t(64u + k * 4u + 3u, u.w, w);
    }
}

fn column(b: u32, c0: vec4<f32>, c1: vec4<f32>, c2: vec4<f32>, c3: vec4<f32>, d0: vec4<f32>, d1: vec4<f32>, d2: vec4<f32>, d3: vec4<f32>) {
    position(0u, b, c0, c1, c2, c3, d0, d1, d2, d3);
    position(1u, b, c0, c1, c2, c3, d0, d1, d2, d3);
    position(2u, b, c0, c1, c2, c3, d0, d1, d2, d3);
    position(3u, b, c0, c1, c2, c3, d0, d1, d2, d3);
}

// Input channel ci of tensor seg (c channels): the 4 input rows of the block, their transforms
// and the 16 products of each tile. Called from as few places as possible (once without CAT,
// three times with it), since every call is inlined. The channel's transformed weights start at vec4 index wi.
fn channel(seg: u32, c: u32, ci: u32, wi: u32) {
    own_lo = load_wt(wi + lane * CV);
    own_hi = load_wt(wi + (lane + 8u) * CV);
    let iy = i32(at_oy) - 1;
    let h0 = hrow(fetch(seg, c, ci, iy));
    let h1 = hrow(fetch(seg, c, ci, iy + 1));
    let h2 = hrow(fetch(seg, c, ci, iy + 2));
    let h3 = hrow(fetch(seg, c, ci, iy + 3));
    var h4 = h2;
    var h5 = h3;
    if TR > 1u {
        h4 = hrow(fetch(seg, c, ci, iy + 4));
        h5 = hrow(fetch(seg, c, ci, iy + 5));
    }
    column(0u, h0.e0, h1.e0, h2.e0, h3.e0, h2.e0, h3.e0, h4.e0, h5.e0);
    column(1u, h0.e1, h1.e1, h2.e1, h3.e1, h2.e1, h3.e1, h4.e1, h5.e1);
    column(2u, h0.e2, h1.e2, h2.e2, h3.e2, h2.e2, h3.e2, h4.e2, h5.e2);
    column(3u, h0.e3, h1.e3, h2.e3, h3.e3, h2.e3, h3.e3, h4.e3, h5.e3);
}

fn m(r: u32, k: u32, t: u32, cv: u32) -> vec4<f32> {
    return acc[((r * 16u + k) * 4u + t) * CV + cv];
}

// Aᵀ M A for tile t of tile row r and channel vec4 cv (literals): the tile's 2×2 outputs go to
// `outv`, output rows 2r and 2r + 1 of the block.
fn untransform(r: u32, t: u32, cv: u32) {
    // Aᵀ = [[1, 1, 1, 0], [0, 1, -1, -1]], first down the columns...
    let s00 = m(r, 0u, t, cv) + m(r, 4u, t, cv) + m(r, 8u, t, cv);
    let s01 = m(r, 1u, t, cv) + m(r, 5u, t, cv) + m(r, 9u, t, cv);
    let s02 = m(r, 2u, t, cv) + m(r, 6u, t, cv) + m(r, 10u, t, cv);
    let s03 = m(r, 3u, t, cv) + m(r, 7u, t, cv) + m(r, 11u, t, cv);
    let s10 = m(r, 4u, t, cv) - m(r, 8u, t, cv) - m(r, 12u, t, cv);
    let s11 = m(r, 5u, t, cv) - m(r, 9u, t, cv) - m(r, 13u, t, cv);
    let s12 = m(r, 6u, t, cv) - m(r, 10u, t, cv) - m(r, 14u, t, cv);
    let s13 = m(r, 7u, t, cv) - m(r, 11u, t, cv) - m(r, 15u, t, cv);
    // ...then along the rows. Tile t covers pixels 2t + dx: group t / 2, slots 2(t % 2) + dx.
    let g = t / 2u;
    let i = 2u * (t % 2u);
    let top = 4u * r + g;
    outv[(top * CV + cv) * 4u + i] = s00 + s01 + s02;
    outv[(top * CV + cv) * 4u + i + 1u] = s01 - s02 - s03;
    outv[((top + 2u) * CV + cv) * 4u + i] = s10 + s11 + s12;
    outv[((top + 2u) * CV + cv) * 4u + i + 1u] = s11 - s12 - s13;
}

fn untransform_tiles(cv: u32) {
    untransform(0u, 0u, cv);
    untransform(0u, 1u, cv);
    untransform(0u, 2u, cv);
    untransform(0u, 3u, cv);
    if TR > 1u {
        untransform(1u, 0u, cv);
        untransform(1u, 1u, cv);
        untransform(1u, 2u, cv);
        untransform(1u, 3u, cv);
    }
}

// Writes output channel co for pixels 4g..4g+3 of output row at_oy + dy.
fn store4(dy: u32, co: u32, g: u32, v: vec4<f32>, scale: f32, shift: f32) {
    let oy = at_oy + dy;
    let ox = at_ox + 4u * g;
    if live && co < p.cout && oy < p.oh && ox < p.ow {
        let o = (((at_n * p.cout + co) * p.oh + oy) * p.ow + ox) / 4u;
        write_out(o, v, scale, shift);
    }
}

// The output transform, then the epilogue: for each output row dy, pixel group g and channel
// vec4 cv, transposes the 4×4 block (pixels × channels) into one vec4 of pixels per channel.
fn finish(cb: u32) {
    untransform_tiles(0u);
    untransform_tiles(1u);
    untransform_tiles(2u);
    untransform_tiles(3u);
    for (var j = 0u; j < 4u * CV * TR; j++) {
        let cv = j % CV;
        let g = (j / CV) % 2u;
        let dy = j / (2u * CV);
        let a = outv[j * 4u];
        let b = outv[j * 4u + 1u];
        let c = outv[j * 4u + 2u];
        let d = outv[j * 4u + 3u];
        let scale = epi[cb * CV + cv];
        let shift = epi[p.shift_at + cb * CV + cv];
        let co = cb * COB + cv * 4u;
        store4(dy, co, g, vec4<f32>(a.x, b.x, c.x, d.x), scale.x, shift.x);
        store4(dy, co + 1u, g, vec4<f32>(a.y, b.y, c.y, d.y), scale.y, shift.y);
        store4(dy, co + 2u, g, vec4<f32>(a.z, b.z, c.z, d.z), scale.z, shift.z);
        store4(dy, co + 3u, g, vec4<f32>(a.w, b.w, c.w, d.w), scale.w, shift.w);
    }
}

// Position of the invocation: output-channel block and pixel group. p.groups is padded to a
// multiple of 8; the pixel groups beyond the real ones take the last real one's position.
fn start(id: u32, l: u32) -> u32 {
    lane = l;
    let per_image = p.blocks * p.cols;
    let real = p.n * per_image;
    live = id % p.groups < real;
    let g = min(id % p.groups, real - 1u);
    let rem = g % per_image;
    at_n = g / per_image;
    at_oy = (rem / p.cols) * 2u * TR;
    at_ox = (rem % p.cols) * 8u;
    at_col = i32(at_ox / 4u) - 1;
    return id / p.groups;
}

// The input channels are those of x0, then x1, then x2 (a concatenation; c1 or c2 may be 0).
// p.invocations is a multiple of 8, so whole subgroups return here, or none of their lanes.
@compute @workgroup_size(WG)
fn conv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(subgroup_invocation_id) l: u32) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    let cb = start(id, l);
    let per_channel = 16u * CV;
    let wi = cb * p.cin * per_channel;
    if CAT == 0u {
        for (var ci = 0u; ci < p.cin; ci++) {
            channel(0u, p.c0, ci, wi + ci * per_channel);
        }
    } else {
        // One loop per tensor, each with its tensor fixed (seg a literal): choosing the tensor
        // per channel at run time cost 20–40% (measured).
        for (var ci = 0u; ci < p.c0; ci++) {
            channel(0u, p.c0, ci, wi + ci * per_channel);
        }
        let w1 = wi + p.c0 * per_channel;
        for (var ci = 0u; ci < p.c1; ci++) {
            channel(1u, p.c1, ci, w1 + ci * per_channel);
        }
        let w2 = w1 + p.c1 * per_channel;
        for (var ci = 0u; ci < p.c2; ci++) {
            channel(2u, p.c2, ci, w2 + ci * per_channel);
        }
    }
    finish(cb);
}
