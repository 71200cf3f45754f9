// Bilinear grid sampling of a feature map at UV positions (ops/grid_sample.rs): PyTorch's
// grid_sample(mode='bilinear', padding_mode='zeros', align_corners=True) with grid = 2·uv − 1,
// i.e. sample position (uv0·(Wf − 1), uv1·(Hf − 1)); corners outside the map contribute zero.
//
// Invocation i = gid.x + gid.y * row (gpu::grid_1d) handles one grid pixel p (the UV map's
// resolution) of one batch item n for a run of `chunk` channels k·chunk .. :
// i = (n · chunks + k) · grid_plane + p, so neighbouring invocations touch neighbouring pixels.
// The corner offsets and weights are computed once per pixel for all those channels; out-of-map
// corners get weight 0 and a clamped (safe) offset, so the channel loop is branch-free.

struct Params {
    len: u32,
    row: u32,
    channels: u32,
    chunk: u32,
    chunks: u32,
    feat_h: u32,
    feat_w: u32,
    uv_c: u32,
    grid_h: u32,
    grid_w: u32,
    out_h: u32,
    out_w: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> features: array<f32>;
@group(0) @binding(2) var<storage, read> uv: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

// Offsets inside one feature plane and weights of the corners (x0,y0), (x1,y0), (x0,y1), (x1,y1).
struct Corners {
    o: vec4<u32>,
    w: vec4<f32>,
}

// The bilinear corners for grid pixel (gy, gx) of batch item n.
fn corners(n: u32, gy: u32, gx: u32) -> Corners {
    let grid_plane = params.grid_h * params.grid_w;
    let at = n * params.uv_c * grid_plane + gy * params.grid_w + gx;
    let ix = uv[at] * f32(params.feat_w - 1u);
    let iy = uv[at + grid_plane] * f32(params.feat_h - 1u);
    let fx = floor(ix);
    let fy = floor(iy);
    let x0 = i32(fx);
    let y0 = i32(fy);
    let x1 = x0 + 1;
    let y1 = y0 + 1;
    // (x1 − ix) and (ix − x0), as PyTorch forms them.
    let wx1 = ix - fx;
    let wx0 = (fx + 1.0) - ix;
    let wy1 = iy - fy;
    let wy0 = (fy + 1.0) - iy;
    // A negative coordinate wraps to a huge u32, so one comparison tests both bounds.
    let vx0 = select(0.0, 1.0, u32(x0) < params.feat_w);
    let vx1 = select(0.0, 1.0, u32(x1) < params.feat_w);
    let vy0 = select(0.0, 1.0, u32(y0) < params.feat_h);
    let vy1 = select(0.0, 1.0, u32(y1) < params.feat_h);
    let wmax = i32(params.feat_w) - 1;
    let hmax = i32(params.feat_h) - 1;
    let cx0 = u32(clamp(x0, 0, wmax));
    let cx1 = u32(clamp(x1, 0, wmax));
    let r0 = u32(clamp(y0, 0, hmax)) * params.feat_w;
    let r1 = u32(clamp(y1, 0, hmax)) * params.feat_w;
    var c: Corners;
    c.o = vec4<u32>(r0 + cx0, r0 + cx1, r1 + cx0, r1 + cx1);
    c.w = vec4<f32>(
        wx0 * wy0 * vx0 * vy0,
        wx1 * wy0 * vx1 * vy0,
        wx0 * wy1 * vx0 * vy1,
        wx1 * wy1 * vx1 * vy1,
    );
    return c;
}

fn gather(base: u32, c: Corners) -> f32 {
    let v = vec4<f32>(
        features[base + c.o.x],
        features[base + c.o.y],
        features[base + c.o.z],
        features[base + c.o.w],
    );
    return dot(c.w, v);
}

struct Work {
    n: u32,
    // Pixel of the grid (the UV map's resolution).
    p: u32,
    c0: u32,
    c1: u32,
    valid: bool,
}

// Invocation i = (n · chunks + k) · grid_plane + p.
fn work(gid: vec3<u32>) -> Work {
    var w: Work;
    let i = gid.x + gid.y * params.row;
    w.valid = i < params.len;
    let grid_plane = params.grid_h * params.grid_w;
    w.p = i % grid_plane;
    let t = i / grid_plane;
    let k = t % params.chunks;
    w.n = t / params.chunks;
    w.c0 = k * params.chunk;
    w.c1 = min(w.c0 + params.chunk, params.channels);
    return w;
}

@compute @workgroup_size(256)
fn grid_sample_uv(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w = work(gid);
    if !w.valid {
        return;
    }
    let cr = corners(w.n, w.p / params.grid_w, w.p % params.grid_w);
    let feat_plane = params.feat_h * params.feat_w;
    let out_plane = params.out_h * params.out_w;
    for (var c = w.c0; c < w.c1; c++) {
        let plane = w.n * params.channels + c;
        out[plane * out_plane + w.p] = gather(plane * feat_plane, cr);
    }
}
