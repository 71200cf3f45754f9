// 3×3, stride 1, padding 1 convolution by Winograd's minimal filtering F(4×4, 3×3), with the
// fused epilogue of the other conv kernels (ops/conv2d.rs picks it on lavapipe, for maps whose
// pixel groups fill subgroups of 8):
//
//   out[n, co, oy, ox] = act(acc * scale[co] + shift[co] (+ residual[n, co, oy, ox]))
//
// Each 4×4 block of outputs is Aᵀ [ Σ_ci (G g Gᵀ) ⊙ (Bᵀ d B) ] A, where d is the 6×6 input
// patch and g the 3×3 kernel of (co, ci): 36 multiply-adds per input channel instead of 144.
// Why it pays on lavapipe: the accumulator updates (in the spill area) are most of a Winograd
// kernel's time, so this kernel trades them for register arithmetic in the transforms; it beats
// F(2×2, 3×3), 16 multiply-adds per 2×2 outputs, on the same pixel groups.
//
// Weights. The kernel reads the direct packing ([cout/16][cin][3][3][16], as conv2d.wgsl) and
// transforms each channel's weights itself: U = G g Gᵀ is 36 positions × 16 channels, 144 vec4s,
// too many to load, while g is 36 vec4s. The 8 lanes of a subgroup share an output-channel
// block, so lane l transforms channel vec4 l % 4, rows 3(l / 4) .. 3(l / 4) + 2 of U: 9 loads and
// about 80 vec4 multiply-adds in registers per input channel, and subgroupBroadcast hands each
// transformed vec4 to the lanes. So the kernel needs subgroups of 8 and no packing of its own
// (training's per-step re-packing serves it as is). The host pads the pixel groups to a
// multiple of 8 so that a subgroup never straddles two channel blocks; padding lanes compute but
// do not store.
//
// Register block. An invocation owns TW (2 or 4) horizontally adjacent 4×4 tiles (4·TW output
// columns by 4 rows) times 16 output channels (CV = 4 vec4s): acc[(k * TW + t) * CV + cv] holds
// transformed position k (0..35, row-major 6×6) of tile t for channel vec4 cv, 576·TW floats in
// lavapipe's spill area. Per input channel it reads 6 input rows of 4·TW + 2 columns,
// at_ox - 1 .. at_ox + 4·TW, as TW vec4s and two single values. The host takes TW = 2 (the
// pixel groups of 8 columns × 4 rows): TW = 4 is a little faster on large maps but takes
// lavapipe minutes to compile.
//
// Small maps. Where the pixel groups cannot fill subgroups (the 8×8 maps at batch 1 have two
// per channel block), the host sets OWN = 1: no lane shares anything, each computes G g for all
// 16 channels (36 loads and 216 multiply-adds in registers per input channel) and each U value
// from it where it is used, and the groups are not padded. That is more work per lane than the
// shared transform, but on `lateral.5` and `encoder.layer4.1.conv2` it still beats the direct
// kernel.
//
// lavapipe's compile time is why the activation and the residual are run-time parameters
// (uniform branches, cheap) rather than constants, so that two pipelines serve every layer.
// Only the concatenation is a constant (CAT): with it the kernel has three copies of the
// channel loop, one per input tensor, because choosing the tensor per channel at run time is
// markedly slower.

const WG: u32 = 32u;
// Tiles per invocation, side by side (2 or 4; see above).
const TW: u32 = 2u;
// 1: the input channels are those of x0, x1 and x2 (p.c1 or p.c2 may be 0); 0: only x0.
const CAT: u32 = 0u;

// 1: each lane transforms all of its weights itself (see "Small maps" above).
const OWN: u32 = 0u;
// Output-channel vec4s per invocation, and channels.
const CV: u32 = 4u;
const COB: u32 = CV * 4u;

// #include include/conv2d_io.wgsl
// #include include/conv2d_epilogue.wgsl

// One input row: input columns at_ox - 4 .. at_ox + 19 in 6 vec4s, of which the tiles read
// at_ox - 1 .. at_ox + 4·TW: q0 holds only its .w and q(TW + 1) only its .x (single-value
// loads); with TW = 2, q4 and q5 are unused.
struct Win {
    q0: vec4<f32>,
    q1: vec4<f32>,
    q2: vec4<f32>,
    q3: vec4<f32>,
    q4: vec4<f32>,
    q5: vec4<f32>,
}

// Six transformed values, for the tiles at once (component t is tile t; with TW = 2 only .x
// and .y count), or one row of six.
struct Six {
    e0: vec4<f32>,
    e1: vec4<f32>,
    e2: vec4<f32>,
    e3: vec4<f32>,
    e4: vec4<f32>,
    e5: vec4<f32>,
}

var<private> at_n: u32;
// Whether the invocation's pixel group exists (padding lanes only help with the weights).
var<private> live: bool;
var<private> lane: u32;
var<private> at_oy: u32;
var<private> at_ox: u32;
var<private> at_col: i32;
var<private> acc: array<vec4<f32>, 144 * TW>;
// This lane's transformed weights of the channel: U[3h + r][j] at [r * 6 + j] for channel
// vec4 lane % 4, h = lane / 4 (only literal indices, so they stay in registers).
var<private> own: array<vec4<f32>, 18>;
// The block's outputs, [((y * TW + t) * CV + cv) * 4 + x] holding the channels of vec4 cv at
// pixel x of tile t in output row at_oy + y.
var<private> outv: array<vec4<f32>, 64 * TW>;

// #include include/conv2d_rows.wgsl

// The window of input row iy of channel ci of input tensor seg (c channels; seg a literal).
fn fetch(seg: u32, c: u32, ci: u32, iy: i32) -> Win {
    let r = row_at(c, ci, iy);
    let k = at_col;
    let first = vec4<f32>(0.0, 0.0, 0.0, ls(seg, r, k, 3u));
    if TW == 2u {
        let end = vec4<f32>(ls(seg, r, k + 3, 0u), 0.0, 0.0, 0.0);
        return Win(first, ld(seg, r, k + 1), ld(seg, r, k + 2), end, vec4<f32>(0.0), vec4<f32>(0.0));
    }
    let last = vec4<f32>(ls(seg, r, k + 5, 0u), 0.0, 0.0, 0.0);
    return Win(first, ld(seg, r, k + 1), ld(seg, r, k + 2), ld(seg, r, k + 3), ld(seg, r, k + 4), last);
}

// Bᵀ applied to six values d0..d5 (the interpolation points 0, ±1, ±2 and ∞).
fn bt(d0: vec4<f32>, d1: vec4<f32>, d2: vec4<f32>, d3: vec4<f32>, d4: vec4<f32>, d5: vec4<f32>) -> Six {
    return Six(
        4.0 * d0 - 5.0 * d2 + d4,
        d3 + d4 - 4.0 * (d1 + d2),
        d4 - d3 + 4.0 * (d1 - d2),
        d4 - d2 + 2.0 * (d3 - d1),
        d4 - d2 + 2.0 * (d1 - d3),
        4.0 * d1 - 5.0 * d3 + d5,
    );
}

// d B along an input row, for the tiles: d_k of tile t is window position 3 + 4t + k.
fn hrow(q: Win) -> Six {
    let d0 = vec4<f32>(q.q0.w, q.q1.w, q.q2.w, q.q3.w);
    let d1 = vec4<f32>(q.q1.x, q.q2.x, q.q3.x, q.q4.x);
    let d2 = vec4<f32>(q.q1.y, q.q2.y, q.q3.y, q.q4.y);
    let d3 = vec4<f32>(q.q1.z, q.q2.z, q.q3.z, q.q4.z);
    let d4 = vec4<f32>(q.q1.w, q.q2.w, q.q3.w, q.q4.w);
    let d5 = vec4<f32>(q.q2.x, q.q3.x, q.q4.x, q.q5.x);
    return bt(d0, d1, d2, d3, d4, d5);
}

// Row a (a literal) of Bᵀ applied down a column of the six row transforms.
fn down(a: u32, c: Six) -> vec4<f32> {
    switch a {
        case 0u: { return 4.0 * c.e0 - 5.0 * c.e2 + c.e4; }
        case 1u: { return c.e3 + c.e4 - 4.0 * (c.e1 + c.e2); }
        case 2u: { return c.e4 - c.e3 + 4.0 * (c.e1 - c.e2); }
        case 3u: { return c.e4 - c.e2 + 2.0 * (c.e3 - c.e1); }
        case 4u: { return c.e4 - c.e2 + 2.0 * (c.e1 - c.e3); }
        default: { return 4.0 * c.e1 - 5.0 * c.e3 + c.e5; }
    }
}

// Row j (a literal) of G: the weights of the three taps in transformed position j.
fn g_row(j: u32) -> vec3<f32> {
    switch j {
        case 0u: { return vec3<f32>(0.25, 0.0, 0.0); }
        case 1u: { return vec3<f32>(-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0); }
        case 2u: { return vec3<f32>(-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0); }
        case 3u: { return vec3<f32>(1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0); }
        case 4u: { return vec3<f32>(1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0); }
        default: { return vec3<f32>(0.0, 0.0, 1.0); }
    }
}

// Row r (a literal) of this lane's three rows of U = G g Gᵀ: row 3h + r of G g, given the
// kernel's columns g0..g2 (each three taps down a column), then times Gᵀ.
fn own_row(r: u32, h: bool, g0: array<vec4<f32>, 3>, g1: array<vec4<f32>, 3>, g2: array<vec4<f32>, 3>) {
    let gr = select(g_row(r), g_row(3u + r), h);
    // (G g)[i][kx] for the three kernel columns.
    let a0 = gr.x * g0[0] + gr.y * g0[1] + gr.z * g0[2];
    let a1 = gr.x * g1[0] + gr.y * g1[1] + gr.z * g1[2];
    let a2 = gr.x * g2[0] + gr.y * g2[1] + gr.z * g2[2];
    own[r * 6u] = 0.25 * a0;
    own[r * 6u + 1u] = (-1.0 / 6.0) * (a0 + a1 + a2);
    own[r * 6u + 2u] = (-1.0 / 6.0) * (a0 - a1 + a2);
    own[r * 6u + 3u] = (1.0 / 24.0) * a0 + (1.0 / 12.0) * a1 + (1.0 / 6.0) * a2;
    own[r * 6u + 4u] = (1.0 / 24.0) * a0 - (1.0 / 12.0) * a1 + (1.0 / 6.0) * a2;
    own[r * 6u + 5u] = a2;
}

// This lane's share of the channel's transformed weights, from the direct packing at wi.
fn transform_weights(wi: u32) {
    let cv = lane % 4u;
    let h = lane >= 4u;
    // g[ky][kx] of channel vec4 cv is vec4 (ky * 3 + kx) * CV + cv; columns kx.
    let g0 = array<vec4<f32>, 3>(wt[wi + cv], wt[wi + 3u * CV + cv], wt[wi + 6u * CV + cv]);
    let g1 = array<vec4<f32>, 3>(wt[wi + CV + cv], wt[wi + 4u * CV + cv], wt[wi + 7u * CV + cv]);
    let g2 = array<vec4<f32>, 3>(wt[wi + 2u * CV + cv], wt[wi + 5u * CV + cv], wt[wi + 8u * CV + cv]);
    own_row(0u, h, g0, g1, g2);
    own_row(1u, h, g0, g1, g2);
    own_row(2u, h, g0, g1, g2);
}

// #include include/from_lane.wgsl

// With OWN = 1: G g of the channel for every channel vec4, [(a * 3 + kx) * 4 + cv] holding row a
// of G times kernel column kx (literal indices only).
var<private> gg: array<vec4<f32>, 72>;

fn dot3(r: vec3<f32>, a: vec4<f32>, b: vec4<f32>, c: vec4<f32>) -> vec4<f32> {
    return r.x * a + r.y * b + r.z * c;
}

// Kernel column kx of channel vec4 cv (literals) through G, from the direct packing at wi.
fn gg_column(cv: u32, kx: u32, wi: u32) {
    let g0 = wt[wi + kx * CV + cv];
    let g1 = wt[wi + (3u + kx) * CV + cv];
    let g2 = wt[wi + (6u + kx) * CV + cv];
    gg[kx * 4u + cv] = dot3(g_row(0u), g0, g1, g2);
    gg[(3u + kx) * 4u + cv] = dot3(g_row(1u), g0, g1, g2);
    gg[(6u + kx) * 4u + cv] = dot3(g_row(2u), g0, g1, g2);
    gg[(9u + kx) * 4u + cv] = dot3(g_row(3u), g0, g1, g2);
    gg[(12u + kx) * 4u + cv] = dot3(g_row(4u), g0, g1, g2);
    gg[(15u + kx) * 4u + cv] = dot3(g_row(5u), g0, g1, g2);
}

// The three kernel columns of channel vec4 cv (a literal).
fn gg_vec(cv: u32, wi: u32) {
    gg_column(cv, 0u, wi);
    gg_column(cv, 1u, wi);
    gg_column(cv, 2u, wi);
}

fn gg_all(wi: u32) {
    gg_vec(0u, wi);
    gg_vec(1u, wi);
    gg_vec(2u, wi);
    gg_vec(3u, wi);
}

// U[a][b] of channel vec4 cv (literals) from G g: row a of G g times row b of G.
fn own_u(a: u32, b: u32, cv: u32) -> vec4<f32> {
    return dot3(g_row(b), gg[(a * 3u) * 4u + cv], gg[(a * 3u + 1u) * 4u + cv], gg[(a * 3u + 2u) * 4u + cv]);
}

// acc[(k * TW + t) * CV + cv] += v[t] * w for the TW tiles (k, cv literals).
fn mac4(k: u32, cv: u32, v: vec4<f32>, w: vec4<f32>) {
    let i = k * TW * CV + cv;
    acc[i] = fma(vec4<f32>(v.x), w, acc[i]);
    acc[i + CV] = fma(vec4<f32>(v.y), w, acc[i + CV]);
    if TW > 2u {
        acc[i + 2u * CV] = fma(vec4<f32>(v.z), w, acc[i + 2u * CV]);
        acc[i + 3u * CV] = fma(vec4<f32>(v.w), w, acc[i + 3u * CV]);
    }
}

// Transformed position (a, b) (literals) for the tiles, from column b of the row transforms.
// U[a][b] of channel vec4 cv is in lane cv + 4 (a / 3), slot (a % 3) * 6 + b.
fn position(a: u32, b: u32, col: Six) {
    let k = 6u * a + b;
    let v = down(a, col);
    mac4(k, 0u, v, u_at(a, b, 0u));
    mac4(k, 1u, v, u_at(a, b, 1u));
    mac4(k, 2u, v, u_at(a, b, 2u));
    mac4(k, 3u, v, u_at(a, b, 3u));
}

// U[a][b] of channel vec4 cv (literals): computed here with OWN = 1, else from the lane that
// transformed it (cv + 4 (a / 3), slot (a % 3) * 6 + b).
fn u_at(a: u32, b: u32, cv: u32) -> vec4<f32> {
    if OWN == 1u {
        return own_u(a, b, cv);
    }
    return from_lane(own[(a % 3u) * 6u + b], 4u * (a / 3u) + cv);
}

fn column(b: u32, col: Six) {
    position(0u, b, col);
    position(1u, b, col);
    position(2u, b, col);
    position(3u, b, col);
    position(4u, b, col);
    position(5u, b, col);
}

// Input channel ci of tensor seg (c channels): the 6 input rows of the block, their transforms
// and the 36 products of each tile. Called from as few places as possible (once without CAT,
// three times with it), since every call is inlined. The channel's direct weights start at wi.
fn channel(seg: u32, c: u32, ci: u32, wi: u32) {
    if OWN == 1u {
        gg_all(wi);
    } else {
        transform_weights(wi);
    }
    let iy = i32(at_oy) - 1;
    let h0 = hrow(fetch(seg, c, ci, iy));
    let h1 = hrow(fetch(seg, c, ci, iy + 1));
    let h2 = hrow(fetch(seg, c, ci, iy + 2));
    let h3 = hrow(fetch(seg, c, ci, iy + 3));
    let h4 = hrow(fetch(seg, c, ci, iy + 4));
    let h5 = hrow(fetch(seg, c, ci, iy + 5));
    column(0u, Six(h0.e0, h1.e0, h2.e0, h3.e0, h4.e0, h5.e0));
    column(1u, Six(h0.e1, h1.e1, h2.e1, h3.e1, h4.e1, h5.e1));
    column(2u, Six(h0.e2, h1.e2, h2.e2, h3.e2, h4.e2, h5.e2));
    column(3u, Six(h0.e3, h1.e3, h2.e3, h3.e3, h4.e3, h5.e3));
    column(4u, Six(h0.e4, h1.e4, h2.e4, h3.e4, h4.e4, h5.e4));
    column(5u, Six(h0.e5, h1.e5, h2.e5, h3.e5, h4.e5, h5.e5));
}

fn m(k: u32, t: u32, cv: u32) -> vec4<f32> {
    return acc[(k * TW + t) * CV + cv];
}

// Row i (a literal) of Aᵀ applied to six values.
fn at_row(i: u32, s: Six) -> vec4<f32> {
    switch i {
        case 0u: { return s.e0 + s.e1 + s.e2 + s.e3 + s.e4; }
        case 1u: { return s.e1 - s.e2 + 2.0 * (s.e3 - s.e4); }
        case 2u: { return s.e1 + s.e2 + 4.0 * (s.e3 + s.e4); }
        default: { return s.e1 - s.e2 + 8.0 * (s.e3 - s.e4) + s.e5; }
    }
}

// Column b of M for tile t and channel vec4 cv (literals).
fn m_col(b: u32, t: u32, cv: u32) -> Six {
    return Six(m(b, t, cv), m(6u + b, t, cv), m(12u + b, t, cv), m(18u + b, t, cv), m(24u + b, t, cv), m(30u + b, t, cv));
}

// Output row y of Aᵀ M A (a literal), from the columns c0..c5 of M, into `outv` at o.
fn untransform_row(y: u32, o: u32, c0: Six, c1: Six, c2: Six, c3: Six, c4: Six, c5: Six) {
    let s = Six(at_row(y, c0), at_row(y, c1), at_row(y, c2), at_row(y, c3), at_row(y, c4), at_row(y, c5));
    outv[o] = at_row(0u, s);
    outv[o + 1u] = at_row(1u, s);
    outv[o + 2u] = at_row(2u, s);
    outv[o + 3u] = at_row(3u, s);
}

// Aᵀ M A for tile t and channel vec4 cv (literals), reading each accumulator once.
fn untransform(t: u32, cv: u32) {
    let c0 = m_col(0u, t, cv);
    let c1 = m_col(1u, t, cv);
    let c2 = m_col(2u, t, cv);
    let c3 = m_col(3u, t, cv);
    let c4 = m_col(4u, t, cv);
    let c5 = m_col(5u, t, cv);
    untransform_row(0u, ((0u * TW + t) * CV + cv) * 4u, c0, c1, c2, c3, c4, c5);
    untransform_row(1u, ((1u * TW + t) * CV + cv) * 4u, c0, c1, c2, c3, c4, c5);
    untransform_row(2u, ((2u * TW + t) * CV + cv) * 4u, c0, c1, c2, c3, c4, c5);
    untransform_row(3u, ((3u * TW + t) * CV + cv) * 4u, c0, c1, c2, c3, c4, c5);
}

fn untransform_tiles(cv: u32) {
    untransform(0u, cv);
    untransform(1u, cv);
    if TW > 2u {
        untransform(2u, cv);
        untransform(3u, cv);
    }
}

// Writes output channel co for pixels 4t..4t+3 of output row at_oy + y.
fn store4(y: u32, co: u32, t: u32, v: vec4<f32>, scale: f32, shift: f32) {
    let oy = at_oy + y;
    let ox = at_ox + 4u * t;
    if live && co < p.cout && oy < p.oh && ox < p.ow {
        let o = (((at_n * p.cout + co) * p.oh + oy) * p.ow + ox) / 4u;
        write_out(o, v, scale, shift);
    }
}

// The output transform, then the epilogue: for each output row y, tile t and channel vec4 cv,
// transposes the 4×4 block (pixels × channels) into one vec4 of pixels per channel.
fn finish(cb: u32) {
    untransform_tiles(0u);
    untransform_tiles(1u);
    untransform_tiles(2u);
    untransform_tiles(3u);
    for (var j = 0u; j < 4u * TW * CV; j++) {
        let cv = j % CV;
        let t = (j / CV) % TW;
        let y = j / (TW * CV);
        let a = outv[j * 4u];
        let b = outv[j * 4u + 1u];
        let c = outv[j * 4u + 2u];
        let d = outv[j * 4u + 3u];
        let scale = epi[cb * CV + cv];
        let shift = epi[p.shift_at + cb * CV + cv];
        let co = cb * COB + cv * 4u;
        store4(y, co, t, vec4<f32>(a.x, b.x, c.x, d.x), scale.x, shift.x);
        store4(y, co + 1u, t, vec4<f32>(a.y, b.y, c.y, d.y), scale.y, shift.y);
        store4(y, co + 2u, t, vec4<f32>(a.z, b.z, c.z, d.z), scale.z, shift.z);
        store4(y, co + 3u, t, vec4<f32>(a.w, b.w, c.w, d.w), scale.w, shift.w);
    }
}

// Position of the invocation: output-channel block and pixel group (4·TW columns × 4 rows).
// p.groups is padded to a multiple of 8; the groups beyond the real ones take the last real
// one's position.
fn start(id: u32, l: u32) -> u32 {
    lane = l;
    let per_image = p.blocks * p.cols;
    let real = p.n * per_image;
    live = id % p.groups < real;
    let g = min(id % p.groups, real - 1u);
    let rem = g % per_image;
    at_n = g / per_image;
    at_oy = (rem / p.cols) * 4u;
    at_ox = (rem % p.cols) * 4u * TW;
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
    let per_channel = 9u * CV;
    let wi = cb * p.cin * per_channel;
    if CAT == 0u {
        for (var ci = 0u; ci < p.cin; ci++) {
            channel(0u, p.c0, ci, wi + ci * per_channel);
        }
    } else {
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
