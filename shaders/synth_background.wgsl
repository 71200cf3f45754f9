// Synthetic data: backgrounds, the first draws of each tile in the scene pass of
// src/synth/render.rs (no depth test or write; the label target is left as it is).
//
// `vs_fill` / `fs_fill` cover the tile. KIND is a pipeline constant (a CPU driver such as
// lavapipe runs every side of a branch, so each pipeline holds only its own code):
// 0 gradient with a soft spot, 1 warped fractal noise, 2 stripes or plaid, 3 the base of
// "shapes", 4 the base of "clutter", 5 the sample's photo (a tile of the photo atlas).
// `vs_item` / `fs_item` then draw the shapes (KIND 3: discs, boxes and rings with hard,
// antialiased edges and optional outlines) or the blurred blobs of an out-of-focus scene
// (KIND 4) as instanced quads blended over the fill. Item i is `items[3i..3i+3]`: (centre, size)
// in tile units, (cos, sin of its rotation, corner rounding 0..1, ring), colour.
// Coordinates are the tile's, normalised to [0, 1]; colours are linear RGB.

struct Scene {
    cam: vec4<f32>,
    frame: vec4<f32>,        // S, filter spread, near, far
    tile: vec4<f32>,         // tile origin in the atlas (x, y)
    ambient_up: vec4<f32>,
    ambient_down: vec4<f32>,
    light_dir: array<vec4<f32>, 3>,
    light_col: array<vec4<f32>, 3>,
    bg: vec4<f32>,           // kind, photo: tint toward palette[0], photo: brightness, outline
    bg_params: vec4<f32>,
    palette: array<vec4<f32>, 4>,
    grade: array<vec4<f32>, 3>,
    tone: vec4<f32>,
    post: vec4<f32>,
    seeds: vec4<u32>,        // background, noise, light count, item count
    items: array<vec4<f32>, 48>,
}

override KIND: u32 = 0u;

@group(0) @binding(0) var<uniform> scene: Scene;
@group(1) @binding(0) var photo: texture_2d<f32>;

struct Out {
    @location(0) colour: vec4<f32>,
    @location(1) label: vec4<f32>,
}

fn mixbits(x: u32) -> u32 {
    var h = x;
    h = (h ^ (h >> 16u)) * 0x7feb352du;
    h = (h ^ (h >> 15u)) * 0x846ca68bu;
    return h ^ (h >> 16u);
}

fn lattice(i: vec2<i32>, salt: u32) -> f32 {
    let h = mixbits((u32(i.x) * 0x8da6b343u) ^ (u32(i.y) * 0xd8163841u) ^ salt);
    return f32(h >> 8u) / 16777216.0;
}

fn vnoise(x: vec2<f32>, salt: u32) -> f32 {
    let i = vec2<i32>(floor(x));
    let f = fract(x);
    let t = f * f * (3.0 - 2.0 * f);
    let a = lattice(i, salt);
    let b = lattice(i + vec2<i32>(1, 0), salt);
    let c = lattice(i + vec2<i32>(0, 1), salt);
    let d = lattice(i + vec2<i32>(1, 1), salt);
    return mix(mix(a, b, t.x), mix(c, d, t.x), t.y);
}

fn fbm(x: vec2<f32>, octaves: i32, salt: u32) -> f32 {
    var sum = 0.0;
    var amp = 0.5;
    var norm = 0.0;
    var p = x;
    for (var k = 0; k < octaves; k++) {
        sum += amp * vnoise(p, salt + u32(k) * 101u);
        norm += amp;
        amp *= 0.5;
        p = p * 2.03 + vec2<f32>(17.1, 9.7);
    }
    return sum / norm;
}

fn ramp(t: f32) -> vec3<f32> {
    let x = clamp(t, 0.0, 1.0) * 2.0;
    if (x < 1.0) {
        return mix(scene.palette[0].rgb, scene.palette[1].rgb, x);
    }
    return mix(scene.palette[1].rgb, scene.palette[2].rgb, x - 1.0);
}

fn rotate(v: vec2<f32>, a: f32) -> vec2<f32> {
    let c = cos(a);
    let s = sin(a);
    return vec2<f32>(c * v.x - s * v.y, s * v.x + c * v.y);
}

@vertex
fn vs_fill(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let x = f32((i << 1u) & 2u) * 2.0 - 1.0;
    let y = f32(i & 2u) * 2.0 - 1.0;
    return vec4<f32>(x, y, 0.0, 1.0);
}

fn fill(q: vec2<f32>, px: vec2<i32>) -> vec3<f32> {
    let p = scene.bg_params;
    let salt = scene.seeds.x;
    let aa = 1.0 / scene.frame.x;
    if (KIND == 0u) {
        let t = dot(q - 0.5, vec2<f32>(cos(p.x), sin(p.x))) + 0.5;
        var col = mix(scene.palette[0].rgb, scene.palette[1].rgb, smoothstep(0.0, 1.0, t));
        let d = q - p.zw;
        col = mix(col, scene.palette[2].rgb, p.y * exp(-dot(d, d) / 0.08));
        return col * (0.97 + 0.06 * vnoise(q * 24.0, salt));
    }
    if (KIND == 1u) {
        var x = q * p.x;
        x += p.y * 2.0 * vec2<f32>(fbm(x + vec2<f32>(5.2, 1.3), 2, salt + 7u), fbm(x + vec2<f32>(1.7, 9.2), 2, salt + 11u));
        let v = (fbm(x, i32(p.z), salt) - 0.5) * p.w * 2.0 + 0.5;
        return ramp(v);
    }
    if (KIND == 2u) {
        let r = rotate(q - 0.5, p.x);
        let wobble = 0.6 * (fbm(q * 3.0, 2, salt) - 0.5);
        let f = fract(r.x * p.y + wobble);
        let sw = max(p.z * 0.25, aa * p.y);
        let t = smoothstep(0.25 - sw, 0.25 + sw, f) - smoothstep(0.75 - sw, 0.75 + sw, f);
        let g = fract(r.y * p.y * 0.7);
        let u = smoothstep(0.3 - sw, 0.3 + sw, g) - smoothstep(0.7 - sw, 0.7 + sw, g);
        var col = mix(scene.palette[0].rgb, scene.palette[1].rgb, t);
        col = mix(col, scene.palette[2].rgb, 0.5 * u * p.w);
        return col * (0.96 + 0.08 * vnoise(q * 30.0, salt + 3u));
    }
    if (KIND == 3u) {
        return mix(scene.palette[0].rgb, scene.palette[3].rgb, 0.4 * q.y + 0.2 * vnoise(q * 4.0, salt));
    }
    if (KIND == 4u) {
        let col = ramp(fbm(q * 3.0, 2, salt)) * 0.8;
        return col * (1.0 + p.w * 0.1 * (vnoise(q * 160.0, salt + 5u) - 0.5));
    }
    let img = textureLoad(photo, vec2<i32>(scene.tile.xy) + px, 0).rgb;
    return mix(img, scene.palette[0].rgb, scene.bg.y) * scene.bg.z;
}

@fragment
fn fs_fill(@builtin(position) frag: vec4<f32>) -> Out {
    let px = vec2<i32>(floor(frag.xy)) - vec2<i32>(scene.tile.xy);
    let q = (vec2<f32>(px) + 0.5) / scene.frame.x;
    return Out(vec4<f32>(fill(q, px), 1.0), vec4<f32>(0.0));
}

struct ItemOut {
    @builtin(position) clip: vec4<f32>,
    // Position in the item's frame (tile units, unrotated).
    @location(0) local: vec2<f32>,
    @location(1) @interpolate(flat) index: u32,
}

@vertex
fn vs_item(@builtin(vertex_index) v: u32, @builtin(instance_index) i: u32) -> ItemOut {
    let corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let a = scene.items[3u * i];
    let r = scene.items[3u * i + 1u];
    // Room for the antialiased edge, a ring's thickness and the outline, or the blob's blur.
    var margin = 0.3 * max(a.z, a.w) + 2.0 / scene.frame.x + 0.01;
    if (KIND == 4u) {
        margin = (0.05 + scene.bg_params.y) * max(a.z, a.w);
    }
    let local = corners[v] * (a.zw + vec2<f32>(margin));
    let q = a.xy + vec2<f32>(r.x * local.x - r.y * local.y, r.y * local.x + r.x * local.y);
    var out: ItemOut;
    out.clip = vec4<f32>(2.0 * q.x - 1.0, 1.0 - 2.0 * q.y, 0.0, 1.0);
    out.local = local;
    out.index = i;
    return out;
}

@fragment
fn fs_item(in: ItemOut) -> Out {
    let a = scene.items[3u * in.index];
    let r = scene.items[3u * in.index + 1u];
    let colour = scene.items[3u * in.index + 2u].rgb;
    if (KIND == 4u) {
        // A blurred ellipse.
        let d = length(in.local / a.zw) - 1.0;
        let blur = 0.05 + scene.bg_params.y;
        let alpha = 0.85 * (1.0 - smoothstep(-blur, blur, d));
        return Out(vec4<f32>(colour, alpha), vec4<f32>(0.0));
    }
    // A rounded box (rounding 1: an ellipse-like disc), optionally hollow (a ring).
    let round = r.z * min(a.z, a.w);
    let e = abs(in.local) - (a.zw - vec2<f32>(round));
    var sdf = length(max(e, vec2<f32>(0.0))) + min(max(e.x, e.y), 0.0) - round;
    sdf = mix(sdf, abs(sdf) - 0.25 * min(a.z, a.w), r.w);
    let aa = 1.0 / scene.frame.x;
    let soft = scene.bg_params.z + aa;
    let inside = 1.0 - smoothstep(-soft, soft, sdf);
    let line = scene.bg.w * (1.0 - smoothstep(0.0, soft + 0.003, abs(sdf)));
    let c = mix(colour, scene.palette[0].rgb * 0.3, line);
    return Out(vec4<f32>(c, max(inside, line)), vec4<f32>(0.0));
}
