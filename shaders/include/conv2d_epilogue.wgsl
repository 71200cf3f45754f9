// The run-time epilogue of the Winograd and pointwise conv kernels, included by `// #include`
// after include/conv2d_io.wgsl (whose p.act, p.res, `res` and `out` it uses). conv2d.wgsl
// compiles the same epilogue in (ACT, RES) instead.

fn activate(v: vec4<f32>) -> vec4<f32> {
    if p.act == 1u {
        return max(v, vec4<f32>(0.0));
    }
    if p.act == 2u {
        let s = 1.0 / (1.0 + exp(-abs(v)));
        return select(1.0 - s, s, v >= vec4<f32>(0.0));
    }
    return v;
}

// out[o] = act(v * scale + shift (+ res[o])), o a vec4 index of the output.
fn write_out(o: u32, v: vec4<f32>, scale: f32, shift: f32) {
    var y = fma(v, vec4<f32>(scale), vec4<f32>(shift));
    if p.res == 1u {
        y += res[o];
    }
    out[o] = activate(y);
}
