// Backward of bilinear grid sampling at UV positions (ops/grid_sample_grad.rs): PyTorch's
// grid_sample(bilinear, zeros, align_corners=True) with grid = 2·uv − 1, i.e. sample position
// (ix, iy) = (uv0·(Wf − 1), uv1·(Hf − 1)); corners outside the map read as zero.
//
// Two entry points sharing one binding layout (features, uv, grad_out, grad):
// - grid_sample_uv_backward_features: invocation i = n · C + c owns the feature-gradient plane
//   (n, c) and scatters into it while looping over the grid pixels in order: no other invocation
//   writes that plane, so there are no atomics and the result is the same run to run.
// - grid_sample_uv_backward_uv: invocation i = n · grid_plane + p gathers over the channels the
//   corner values weighted by the output gradient, then applies ∂weight/∂(ix, iy).
// Invocation i = gid.x + gid.y * row (gpu::grid_1d).

struct Params {
    len: u32,
    row: u32,
    channels: u32,
    feat_h: u32,
    feat_w: u32,
    uv_c: u32,
    grid_h: u32,
    grid_w: u32,
    accumulate: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> features: array<f32>;
@group(0) @binding(2) var<storage, read> uv: array<f32>;
@group(0) @binding(3) var<storage, read> grad_out: array<f32>;
@group(0) @binding(4) var<storage, read_write> grad: array<f32>;

// Corners (x0,y0), (x1,y0), (x0,y1), (x1,y1): offsets inside one feature plane (clamped, so
// always safe to read), 1/0 inside-the-map masks, masked weights, and the axis weights.
struct Corners {
    o: vec4<u32>,
    mask: vec4<f32>,
    w: vec4<f32>,
    // (wx0, wx1, wy0, wy1)
    axis: vec4<f32>,
}

// The bilinear corners for grid pixel p of batch item n, as in grid_sample.wgsl.
fn corners(n: u32, p: u32) -> Corners {
    let grid_plane = params.grid_h * params.grid_w;
    let at = n * params.uv_c * grid_plane + p;
    let ix = uv[at] * f32(params.feat_w - 1u);
    let iy = uv[at + grid_plane] * f32(params.feat_h - 1u);
    let fx = floor(ix);
    let fy = floor(iy);
    let x0 = i32(fx);
    let y0 = i32(fy);
    let x1 = x0 + 1;
    let y1 = y0 + 1;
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
    c.mask = vec4<f32>(vx0 * vy0, vx1 * vy0, vx0 * vy1, vx1 * vy1);
    c.w = vec4<f32>(wx0 * wy0, wx1 * wy0, wx0 * wy1, wx1 * wy1) * c.mask;
    c.axis = vec4<f32>(wx0, wx1, wy0, wy1);
    return c;
}

@compute @workgroup_size(16)
fn grid_sample_uv_backward_features(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let n = i / params.channels;
    let feat_plane = params.feat_h * params.feat_w;
    let grid_plane = params.grid_h * params.grid_w;
    let fb = i * feat_plane;
    let gb = i * grid_plane;
    if params.accumulate == 0u {
        for (var q = 0u; q < feat_plane; q++) {
            grad[fb + q] = 0.0;
        }
    }
    for (var p = 0u; p < grid_plane; p++) {
        let c = corners(n, p);
        let g = grad_out[gb + p];
        let v = c.w * g;
        // Out-of-map corners add nothing (not even 0 · g).
        if c.mask.x != 0.0 {
            grad[fb + c.o.x] += v.x;
        }
        if c.mask.y != 0.0 {
            grad[fb + c.o.y] += v.y;
        }
        if c.mask.z != 0.0 {
            grad[fb + c.o.z] += v.z;
        }
        if c.mask.w != 0.0 {
            grad[fb + c.o.w] += v.w;
        }
    }
}

@compute @workgroup_size(64)
fn grid_sample_uv_backward_uv(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let grid_plane = params.grid_h * params.grid_w;
    let feat_plane = params.feat_h * params.feat_w;
    let p = i % grid_plane;
    let n = i / grid_plane;
    let c = corners(n, p);
    // s[k] = Σ_c g[n, c, p] · F[n, c, corner k]
    var s = vec4<f32>(0.0);
    for (var ch = 0u; ch < params.channels; ch++) {
        let plane = n * params.channels + ch;
        let g = grad_out[plane * grid_plane + p];
        let fb = plane * feat_plane;
        let f = vec4<f32>(
            features[fb + c.o.x],
            features[fb + c.o.y],
            features[fb + c.o.z],
            features[fb + c.o.w],
        );
        s += g * f;
    }
    // Zero padding: out-of-map corners read as 0 (the clamped loads are discarded here).
    s *= c.mask;
    let wx0 = c.axis.x;
    let wx1 = c.axis.y;
    let wy0 = c.axis.z;
    let wy1 = c.axis.w;
    let gix = dot(vec4<f32>(-wy0, wy0, -wy1, wy1), s);
    let giy = dot(vec4<f32>(-wx0, -wx1, wx0, wx1), s);
    let gu = gix * f32(params.feat_w - 1u);
    let gv = giy * f32(params.feat_h - 1u);
    let at = n * params.uv_c * grid_plane + p;
    if params.accumulate != 0u {
        grad[at] = grad[at] + gu;
        grad[at + grid_plane] = grad[at + grid_plane] + gv;
    } else {
        grad[at] = gu;
        grad[at + grid_plane] = gv;
        for (var ch = 2u; ch < params.uv_c; ch++) {
            grad[at + ch * grid_plane] = 0.0;
        }
    }
}
