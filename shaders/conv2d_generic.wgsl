// Direct 2D convolution with a fused epilogue (ops/conv2d.rs) for any shape: the fallback of
// conv2d.wgsl for inputs or outputs whose width is not a multiple of 4. Same weight packing
// ([cout/COB][cin][KS][KS][COB], COB = 4*CV) and epilogue; one invocation computes the COB output
// channels of one output pixel, with scalar loads and per-element zero padding.

const KS: u32 = 3u;
const STRIDE: u32 = 1u;
const PAD: u32 = 1u;
const CV: u32 = 4u;
const ACT: u32 = 0u;
const RES: u32 = 0u;
const WG: u32 = 64u;

const COB: u32 = CV * 4u;

struct Params {
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    cin: u32,
    cout: u32,
    n: u32,
    c0: u32,
    c1: u32,
    c2: u32,
    pixels: u32,
    invocations: u32,
    row: u32,
    shift_at: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wt: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> epi: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> x0: array<f32>;
@group(0) @binding(4) var<storage, read> x1: array<f32>;
@group(0) @binding(5) var<storage, read> x2: array<f32>;
@group(0) @binding(6) var<storage, read> res: array<f32>;
@group(0) @binding(7) var<storage, read_write> out: array<f32>;

var<private> a0: vec4<f32>;
var<private> a1: vec4<f32>;
var<private> a2: vec4<f32>;
var<private> a3: vec4<f32>;

fn mac(x: f32, wi: u32) {
    let xv = vec4<f32>(x);
    a0 = fma(xv, wt[wi], a0);
    if CV > 1u { a1 = fma(xv, wt[wi + 1u], a1); }
    if CV > 2u { a2 = fma(xv, wt[wi + 2u], a2); }
    if CV > 3u { a3 = fma(xv, wt[wi + 3u], a3); }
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

fn store4(n: u32, co: u32, pix: u32, a: vec4<f32>, cv: u32, cb: u32) {
    let scale = epi[cb * CV + cv];
    let shift = epi[p.shift_at + cb * CV + cv];
    let y = fma(a, scale, shift);
    let plane = p.oh * p.ow;
    for (var c = 0u; c < 4u; c++) {
        let o = co + c;
        if o < p.cout {
            let i = (n * p.cout + o) * plane + pix;
            var v = y[c];
            if RES == 1u {
                v += res[i];
            }
            out[i] = activate(v);
        }
    }
}

@compute @workgroup_size(WG)
fn conv(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x + gid.y * p.row;
    if id >= p.invocations {
        return;
    }
    let pixel = id % p.pixels;
    let cb = id / p.pixels;
    let plane = p.oh * p.ow;
    let n = pixel / plane;
    let pix = pixel % plane;
    let oy = pix / p.ow;
    let ox = pix % p.ow;
    let iy0 = i32(oy * STRIDE) - i32(PAD);
    let ix0 = i32(ox * STRIDE) - i32(PAD);
    let hw = p.h * p.w;

    var wi = cb * p.cin * KS * KS * CV;
    for (var ci = 0u; ci < p.c0; ci++) {
        let base = (n * p.c0 + ci) * hw;
        for (var ky = 0u; ky < KS; ky++) {
            let iy = iy0 + i32(ky);
            let row_ok = iy >= 0 && iy < i32(p.h);
            let rb = base + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w;
            for (var kx = 0u; kx < KS; kx++) {
                let ix = ix0 + i32(kx);
                let v = x0[rb + u32(clamp(ix, 0, i32(p.w) - 1))];
                mac(select(0.0, v, row_ok && ix >= 0 && ix < i32(p.w)), wi);
                wi += CV;
            }
        }
    }
    for (var ci = 0u; ci < p.c1; ci++) {
        let base = (n * p.c1 + ci) * hw;
        for (var ky = 0u; ky < KS; ky++) {
            let iy = iy0 + i32(ky);
            let row_ok = iy >= 0 && iy < i32(p.h);
            let rb = base + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w;
            for (var kx = 0u; kx < KS; kx++) {
                let ix = ix0 + i32(kx);
                let v = x1[rb + u32(clamp(ix, 0, i32(p.w) - 1))];
                mac(select(0.0, v, row_ok && ix >= 0 && ix < i32(p.w)), wi);
                wi += CV;
            }
        }
    }
    for (var ci = 0u; ci < p.c2; ci++) {
        let base = (n * p.c2 + ci) * hw;
        for (var ky = 0u; ky < KS; ky++) {
            let iy = iy0 + i32(ky);
            let row_ok = iy >= 0 && iy < i32(p.h);
            let rb = base + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w;
            for (var kx = 0u; kx < KS; kx++) {
                let ix = ix0 + i32(kx);
                let v = x2[rb + u32(clamp(ix, 0, i32(p.w) - 1))];
                mac(select(0.0, v, row_ok && ix >= 0 && ix < i32(p.w)), wi);
                wi += CV;
            }
        }
    }

    let co = cb * COB;
    store4(n, co, pix, a0, 0u, cb);
    if CV > 1u { store4(n, co + 4u, pix, a1, 1u, cb); }
    if CV > 2u { store4(n, co + 8u, pix, a2, 2u, cb); }
    if CV > 3u { store4(n, co + 12u, pix, a3, 3u, cb); }
}
