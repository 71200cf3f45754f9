// Synthetic data: the composite pass of src/synth/render.rs, one full-tile triangle per sample.
//
// The scene pass left a linear-light picture (background, hand, forearm, objects). Per output
// pixel: a 3 × 3 blur [t/2, 1 − t, t/2]² (t = `frame.y` in 0 … 0.5: a lens's softness, which also
// smooths the edges of the unantialiased raster) from four bilinear taps at (±t, ±t); colour
// grading (white balance, hue and saturation as one 3 × 3 matrix in linear light, exposure;
// contrast and gamma on display values); vignetting; sensor noise (roughly Gaussian, partly
// shared by the channels). Output: display-encoded (≈ sRGB, γ 2.2) RGBA8.

struct Scene {
    cam: vec4<f32>,
    frame: vec4<f32>,        // S, filter spread t, near, far
    tile: vec4<f32>,         // tile origin in the atlas (x, y)
    ambient_up: vec4<f32>,
    ambient_down: vec4<f32>,
    light_dir: array<vec4<f32>, 3>,
    light_col: array<vec4<f32>, 3>,
    bg: vec4<f32>,
    bg_params: vec4<f32>,
    palette: array<vec4<f32>, 4>,
    grade: array<vec4<f32>, 3>,   // colour matrix rows
    tone: vec4<f32>,         // exposure gain, contrast, gamma, noise sigma
    post: vec4<f32>,         // vignette
    seeds: vec4<u32>,        // background, noise, light count, item count
    items: array<vec4<f32>, 48>,
}

@group(0) @binding(0) var<uniform> scene: Scene;
@group(0) @binding(1) var picture: texture_2d<f32>;
@group(0) @binding(2) var bilinear: sampler;

@vertex
fn vs_fullscreen(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let x = f32((i << 1u) & 2u) * 2.0 - 1.0;
    let y = f32(i & 2u) * 2.0 - 1.0;
    return vec4<f32>(x, y, 0.0, 1.0);
}

fn mixbits(x: u32) -> u32 {
    var h = x;
    h = (h ^ (h >> 16u)) * 0x7feb352du;
    h = (h ^ (h >> 15u)) * 0x846ca68bu;
    return h ^ (h >> 16u);
}

// Four roughly Gaussian values (unit variance) per pixel, from two hashes.
fn noise4(pixel: vec2<u32>) -> vec4<f32> {
    let a = mixbits((pixel.x * 0x9e3779b1u) ^ (pixel.y * 0x85ebca77u) ^ scene.seeds.y);
    let b = mixbits(a ^ 0x68e31da4u);
    let lo = vec4<f32>(vec4<u32>(a, a >> 8u, a >> 16u, a >> 24u) & vec4<u32>(255u));
    let hi = vec4<f32>(vec4<u32>(b, b >> 8u, b >> 16u, b >> 24u) & vec4<u32>(255u));
    // The sum of two uniform bytes is triangular with standard deviation 104.5.
    return (lo + hi - 255.0) / 104.5;
}

@fragment
fn fs_composite(@builtin(position) frag: vec4<f32>) -> @location(0) vec4<f32> {
    let s = scene.frame.x;
    let size = vec2<f32>(textureDimensions(picture));
    let origin = scene.tile.xy;
    // Keep the taps inside the tile: clamp the centre half a texel (plus the spread) from its edges.
    let lo = origin + vec2<f32>(0.5 + scene.frame.y);
    let hi = origin + vec2<f32>(s - 0.5 - scene.frame.y);
    let centre = clamp(frag.xy, lo, hi);
    let t = scene.frame.y;
    var c = 0.25 * (textureSampleLevel(picture, bilinear, (centre + vec2<f32>(-t, -t)) / size, 0.0).rgb
        + textureSampleLevel(picture, bilinear, (centre + vec2<f32>(t, -t)) / size, 0.0).rgb
        + textureSampleLevel(picture, bilinear, (centre + vec2<f32>(-t, t)) / size, 0.0).rgb
        + textureSampleLevel(picture, bilinear, (centre + vec2<f32>(t, t)) / size, 0.0).rgb);
    c = vec3<f32>(dot(scene.grade[0].xyz, c), dot(scene.grade[1].xyz, c), dot(scene.grade[2].xyz, c));
    c = max(c * scene.tone.x, vec3<f32>(0.0));
    var d = pow(c, vec3<f32>(1.0 / 2.2));
    d = (d - 0.5) * scene.tone.y + 0.5;
    d = pow(max(d, vec3<f32>(0.0)), vec3<f32>(scene.tone.z));
    let px = floor(frag.xy) - origin;
    let q = (px + 0.5) / s;
    let r = length(q - 0.5) * 1.4142;
    d *= 1.0 - scene.post.x * r * r;
    let g = noise4(vec2<u32>(px));
    d += scene.tone.w * (0.6 * vec3<f32>(g.w) + 0.8 * g.xyz);
    return vec4<f32>(clamp(d, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
}
