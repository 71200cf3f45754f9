// Input rows of the vectorised conv kernels (conv2d.wgsl, conv2d_winograd.wgsl), included by
// `// #include`. The including shader declares the parameter block `p` (with h, w), the input
// tensors x0, x1, x2 as array<vec4<f32>> and the invocation's batch index `at_n`.

// Where input row iy of channel ci (of a tensor of c channels) starts, in vec4s, and whether
// it lies inside the image (if not, it reads as zeros).
struct Row {
    base: i32,
    ok: bool,
}

fn row_at(c: u32, ci: u32, iy: i32) -> Row {
    let plane = (at_n * c + ci) * p.h;
    let y = u32(clamp(iy, 0, i32(p.h) - 1));
    return Row(i32((plane + y) * (p.w / 4u)), iy >= 0 && iy < i32(p.h));
}

// Vec4 j of row r of x0 (x1, x2): zeros outside the row, read at a clamped index so that no
// load leaves the buffer.
fn ld0(r: Row, j: i32) -> vec4<f32> {
    let w4 = i32(p.w / 4u);
    let v = x0[u32(r.base + clamp(j, 0, w4 - 1))];
    return select(vec4<f32>(0.0), v, r.ok && j >= 0 && j < w4);
}

fn ld1(r: Row, j: i32) -> vec4<f32> {
    let w4 = i32(p.w / 4u);
    let v = x1[u32(r.base + clamp(j, 0, w4 - 1))];
    return select(vec4<f32>(0.0), v, r.ok && j >= 0 && j < w4);
}

fn ld2(r: Row, j: i32) -> vec4<f32> {
    let w4 = i32(p.w / 4u);
    let v = x2[u32(r.base + clamp(j, 0, w4 - 1))];
    return select(vec4<f32>(0.0), v, r.ok && j >= 0 && j < w4);
}

// Component c (a literal) of vec4 j of row r of x0 (x1, x2), as one single-value load: for the
// ends of a window, which use only part of their vec4.
fn ls0(r: Row, j: i32, c: u32) -> f32 {
    let w4 = i32(p.w / 4u);
    let v = x0[u32(r.base + clamp(j, 0, w4 - 1))][c];
    return select(0.0, v, r.ok && j >= 0 && j < w4);
}

fn ls1(r: Row, j: i32, c: u32) -> f32 {
    let w4 = i32(p.w / 4u);
    let v = x1[u32(r.base + clamp(j, 0, w4 - 1))][c];
    return select(0.0, v, r.ok && j >= 0 && j < w4);
}

fn ls2(r: Row, j: i32, c: u32) -> f32 {
    let w4 = i32(p.w / 4u);
    let v = x2[u32(r.base + clamp(j, 0, w4 - 1))][c];
    return select(0.0, v, r.ok && j >= 0 && j < w4);
}

// Vec4 j of row r of input tensor seg (a literal at every call, so the branches fold): ld0, ld1
// or ld2.
fn ld(seg: u32, r: Row, j: i32) -> vec4<f32> {
    if seg == 0u {
        return ld0(r, j);
    }
    if seg == 1u {
        return ld1(r, j);
    }
    return ld2(r, j);
}

// Component c of vec4 j of row r of input tensor seg (both literals): ls0, ls1 or ls2.
fn ls(seg: u32, r: Row, j: i32, c: u32) -> f32 {
    if seg == 0u {
        return ls0(r, j, c);
    }
    if seg == 1u {
        return ls1(r, j, c);
    }
    return ls2(r, j, c);
}
