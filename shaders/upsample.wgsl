// Bilinear ×2 upsampling, align_corners=True (ops/upsample.rs).
//
// Along an axis n_in → n_out, output d samples source coordinate d·(n_in − 1)/(n_out − 1): it
// blends input pixels g = ⌊d·(n_in − 1)/(n_out − 1)⌋ and g + 1 (clamped) with weight r/(n_out − 1)
// on g + 1, r being the remainder of that division. Everything but that last quotient is exact
// integer arithmetic.
//
// One invocation writes a run of 8 outputs of one output row. Along the row, consecutive outputs
// advance the numerator by n_in − 1 < n_out − 1, so g grows by 0 or 1 per output: one division
// for the run's first output, then additions. The 8 outputs read at most 6 consecutive input
// columns of two rows: 12 loads, blended vertically first (as PyTorch does), then picked per
// output by selects. On lavapipe every storage access is a loop over the SIMD lanes and integer
// division is scalarised, so this beats one invocation per input cell with 1–3 × 1–3 scalar
// stores and its divisions (`cargo bench --bench sampling`, docs/performance.md).
//
// VEC = 1 (the output width a multiple of 8): the run is stored as two vec4s; VEC = 0: as
// scalars, the run clipped at the row's end.
//
// Invocation i = gid.x + gid.y * row (gpu::grid_1d) is run i % runs of output row i / runs of
// [N·C, out_h] (runs = ⌈out_w / 8⌉).

const VEC: u32 = 1u;

struct Params {
    len: u32,
    row: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    runs: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
// #if VEC
@group(0) @binding(2) var<storage, read_write> y: array<vec4<f32>>;
// #else
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
// #endif

// The value of column g − first (0..5) among the run's blended columns.
fn pick(c: array<f32, 6>, k: u32) -> f32 {
    var v = c[0];
    v = select(v, c[1], k == 1u);
    v = select(v, c[2], k == 2u);
    v = select(v, c[3], k == 3u);
    v = select(v, c[4], k == 4u);
    v = select(v, c[5], k == 5u);
    return v;
}

// Input column cx of rows r0 and r1, blended.
fn column(r0: u32, r1: u32, cx: u32, wy: f32) -> f32 {
    return mix(x[r0 + cx], x[r1 + cx], wy);
}

struct WeightStep {
    // n_in − 1: the numerator's growth per output.
    step: u32,
    // n_out − 1.
    den: u32,
}

// The output at run column (*g, *rem), then advances both by one output. Loops over a run are
// written out (no dynamic indices into the arrays: on lavapipe those go through memory).
// The columns are clamped, so past the last input column g + 1 reads it again (with weight 0).
fn next(cols: array<f32, 6>, w: WeightStep, g: ptr<function, u32>, rem: ptr<function, u32>) -> f32 {
    let v = mix(pick(cols, *g), pick(cols, *g + 1u), f32(*rem) / f32(w.den));
    let r = *rem + w.step;
    let carry = r >= w.den;
    *rem = select(r, r - w.den, carry);
    *g += u32(carry);
    return v;
}

@compute @workgroup_size(64)
fn upsample_bilinear2x(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let line = i / params.runs;
    let ox0 = (i - line * params.runs) * 8u;
    let oy = line % params.out_h;
    let plane = line / params.out_h;

    // Rows: out_h = 2·in_h ≥ 2, so the denominator is never 0.
    let den_y = params.out_h - 1u;
    let num_y = oy * (params.in_h - 1u);
    let gy = num_y / den_y;
    let wy = f32(num_y - gy * den_y) / f32(den_y);
    let r0 = (plane * params.in_h + gy) * params.in_w;
    let r1 = (plane * params.in_h + min(gy + 1u, params.in_h - 1u)) * params.in_w;

    // The run's columns first .. first + 5, clamped, blended vertically.
    let den_x = params.out_w - 1u;
    let step = params.in_w - 1u;
    let num_x = ox0 * step;
    let first = num_x / den_x;
    let last = params.in_w - 1u;
    let wx = WeightStep(step, den_x);
    var cols: array<f32, 6>;
    cols[0] = column(r0, r1, min(first, last), wy);
    cols[1] = column(r0, r1, min(first + 1u, last), wy);
    cols[2] = column(r0, r1, min(first + 2u, last), wy);
    cols[3] = column(r0, r1, min(first + 3u, last), wy);
    cols[4] = column(r0, r1, min(first + 4u, last), wy);
    cols[5] = column(r0, r1, min(first + 5u, last), wy);

    // Output k of the run blends columns g and g + 1 (g relative to first).
    var g = 0u;
    var rem = num_x - first * den_x;
    var out: array<f32, 8>;
    out[0] = next(cols, wx, &g, &rem);
    out[1] = next(cols, wx, &g, &rem);
    out[2] = next(cols, wx, &g, &rem);
    out[3] = next(cols, wx, &g, &rem);
    out[4] = next(cols, wx, &g, &rem);
    out[5] = next(cols, wx, &g, &rem);
    out[6] = next(cols, wx, &g, &rem);
    out[7] = next(cols, wx, &g, &rem);

    let o = (plane * params.out_h + oy) * params.out_w + ox0;
// #if VEC
    y[o / 4u] = vec4<f32>(out[0], out[1], out[2], out[3]);
    y[o / 4u + 1u] = vec4<f32>(out[4], out[5], out[6], out[7]);
// #else
    let n = params.out_w - ox0;
    y[o] = out[0];
    if n > 1u { y[o + 1u] = out[1]; }
    if n > 2u { y[o + 2u] = out[2]; }
    if n > 3u { y[o + 3u] = out[3]; }
    if n > 4u { y[o + 4u] = out[4]; }
    if n > 5u { y[o + 5u] = out[5]; }
    if n > 6u { y[o + 6u] = out[6]; }
    if n > 7u { y[o + 7u] = out[7]; }
// #endif
}
