// Direct 2D convolution with a fused epilogue (ops/conv2d.rs).
//
//   out[n, co, oy, ox] = act(acc * scale[co] + shift[co] (+ residual[n, co, oy, ox]))
//   acc = sum over ci, ky, kx of x[n, ci, oy*S - pad + ky, ox*S - pad + kx] * w[co, ci, ky, kx]
//
// Each invocation keeps a register block of COB output channels (COB/4 vec4s) by PW output pixels
// of one output row. Weights are packed by the host as [cout / COB][cin][KS][KS][COB], so the COB
// weights of one tap are COB/4 consecutive vec4 loads. For each input channel and kernel row the
// invocation loads the (PW-1)*S+KS input values its pixels need once, into registers, and slides
// the KS taps over them. Zero padding is done with clamped indices and selects, so neighbouring
// invocations (which lavapipe runs as the lanes of one SIMD vector) never diverge.
//
// The input may be split along C over up to three tensors x0, x1, x2 (a concatenation that is
// never materialised): the channel loop runs over each in turn; unused ones have 0 channels.
//
// Invocation id (gid.x + gid.y * row) -> (tx fastest, oy, cout block, n).

const KS: u32 = 3u;
const STRIDE: u32 = 1u;
// Output channels per invocation: a multiple of 4.
const COB: u32 = 16u;
// Output pixels per invocation along x.
const PW: u32 = 16u;
// 0: none, 1: ReLU, 2: sigmoid.
const ACT: u32 = 0u;
// 1: add the residual tensor before the activation.
const RES: u32 = 0u;
const WG: u32 = 64u;

const CV: u32 = COB / 4u;
const IW: u32 = (PW - 1u) * STRIDE + KS;
const NACC: u32 = PW * CV;

struct Params {
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    cin: u32,
    cout: u32,
    pad: u32,
    n: u32,
    c0: u32,
    c1: u32,
    c2: u32,
    tiles_x: u32,
    cblocks: u32,
    total: u32,
    row: u32,
    // Offset of the shift vectors in `epi` (in vec4s); the scales start at 0.
    shift_at: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wt: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> epi: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> x0: array<f32>;
@group(0) @binding(4) var<storage, read> x1: array<f32>;
@group(0) @binding(5) var<storage, read> x2: array<f32>;
@group(0) @binding(6) var<storage, read> res: array<f32>;
@group(0) @binding(7) var<storage, read_write> out: array<f32>;

// One input row segment: IW values starting at column ix0 of row iy, zero outside the image.
fn row_x0(base: u32, iy: i32, ix0: i32) -> array<f32, IW> {
    var r: array<f32, IW>;
    let row_ok = iy >= 0 && iy < i32(p.h);
    let rb = base + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w;
    for (var j = 0u; j < IW; j++) {
        let ix = ix0 + i32(j);
        let v = x0[rb + u32(clamp(ix, 0, i32(p.w) - 1))];
        r[j] = select(0.0, v, row_ok && ix >= 0 && ix < i32(p.w));
    }
    return r;
}

fn row_x1(base: u32, iy: i32, ix0: i32) -> array<f32, IW> {
    var r: array<f32, IW>;
    let row_ok = iy >= 0 && iy < i32(p.h);
    let rb = base + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w;
    for (var j = 0u; j < IW; j++) {
        let ix = ix0 + i32(j);
        let v = x1[rb + u32(clamp(ix, 0, i32(p.w) - 1))];
        r[j] = select(0.0, v, row_ok && ix >= 0 && ix < i32(p.w));
    }
    return r;
}

fn row_x2(base: u32, iy: i32, ix0: i32) -> array<f32, IW> {
    var r: array<f32, IW>;
    let row_ok = iy >= 0 && iy < i32(p.h);
    let rb = base + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w;
    for (var j = 0u; j < IW; j++) {
        let ix = ix0 + i32(j);
        let v = x2[rb + u32(clamp(ix, 0, i32(p.w) - 1))];
        r[j] = select(0.0, v, row_ok && ix >= 0 && ix < i32(p.w));
    }
    return r;
}

// The KS taps of one kernel row, whose weights start at vec4 index wi.
fn mac_row(acc: ptr<function, array<vec4<f32>, NACC>>, xr: array<f32, IW>, wi: u32) {
    for (var kx = 0u; kx < KS; kx++) {
        var wv: array<vec4<f32>, CV>;
        for (var v = 0u; v < CV; v++) {
            wv[v] = wt[wi + kx * CV + v];
        }
        for (var ox = 0u; ox < PW; ox++) {
            let xv = vec4<f32>(xr[ox * STRIDE + kx]);
            for (var v = 0u; v < CV; v++) {
                (*acc)[ox * CV + v] = fma(xv, wv[v], (*acc)[ox * CV + v]);
            }
        }
    }
}

fn activate(v: f32) -> f32 {
    if ACT == 1u {
        return max(v, 0.0);
    }
    if ACT == 2u {
        let s = 1.0 / (1.0 + exp(-abs(v)));
        return select(1.0 - s, s, v >= 0.0);
    }
    return v;
}

@compute @workgroup_size(WG)
fn conv(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x + gid.y * p.row;
    if id >= p.total {
        return;
    }
    let tx = id % p.tiles_x;
    var t = id / p.tiles_x;
    let oy = t % p.oh;
    t = t / p.oh;
    let cb = t % p.cblocks;
    let nb = t / p.cblocks;

    let ox0 = tx * PW;
    let ix0 = i32(ox0 * STRIDE) - i32(p.pad);
    let iy0 = i32(oy * STRIDE) - i32(p.pad);
    let plane = p.h * p.w;

    var acc: array<vec4<f32>, NACC>;
    var wi = cb * p.cin * KS * KS * CV;
    for (var ci = 0u; ci < p.c0; ci++) {
        let base = (nb * p.c0 + ci) * plane;
        for (var ky = 0u; ky < KS; ky++) {
            mac_row(&acc, row_x0(base, iy0 + i32(ky), ix0), wi);
            wi += KS * CV;
        }
    }
    for (var ci = 0u; ci < p.c1; ci++) {
        let base = (nb * p.c1 + ci) * plane;
        for (var ky = 0u; ky < KS; ky++) {
            mac_row(&acc, row_x1(base, iy0 + i32(ky), ix0), wi);
            wi += KS * CV;
        }
    }
    for (var ci = 0u; ci < p.c2; ci++) {
        let base = (nb * p.c2 + ci) * plane;
        for (var ky = 0u; ky < KS; ky++) {
            mac_row(&acc, row_x2(base, iy0 + i32(ky), ix0), wi);
            wi += KS * CV;
        }
    }

    let out_plane = p.oh * p.ow;
    for (var v = 0u; v < CV; v++) {
        let scale = epi[cb * CV + v];
        let shift = epi[p.shift_at + cb * CV + v];
        for (var ox = 0u; ox < PW; ox++) {
            let y = fma(acc[ox * CV + v], scale, shift);
            for (var c = 0u; c < 4u; c++) {
                let co = cb * COB + v * 4u + c;
                if co < p.cout && ox0 + ox < p.ow {
                    let o = (nb * p.cout + co) * out_plane + oy * p.ow + ox0 + ox;
                    var val = y[c];
                    if RES == 1u {
                        val += res[o];
                    }
                    out[o] = activate(val);
                }
            }
        }
    }
}
