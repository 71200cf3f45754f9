// Synthetic data: the meshes of the scene pass of src/synth/render.rs.
//
// Every sample is one tile of an atlas; the viewport maps NDC onto it. Vertices arrive in the
// camera frame (hand, forearm, sleeve; `object.model` = identity) or in an occluder's unit
// frame. Projection: crop pixel (centre convention) u = fx·X/Z + cx, NDC x = 2(u + 0.5)/S − 1,
// NDC y = 1 − 2(v + 0.5)/S, depth (Z − near)·far / ((far − near)·Z).
//
// Two targets: the linear colour (rgba8unorm-srgb) and the labels (rg32float). The hand
// (fs_hand) writes (Z, 1); the forearm (fs_arm), sleeves and occluders (fs_object) and the skin
// behind the hand (fs_skin_object) are drawn
// after it with a label write mask of green only, so where they are in front of the hand they
// mark it hidden and leave its depth: the first channel is the hand's amodal depth, the second
// its visibility. Skin: albedo blended toward the palm colour on the volar side, toward the
// nail colour on the nail plates, darkened in creases, mottled; wrap lighting (more in red, a
// stand-in for subsurface scattering) and a Blinn-Phong highlight with Schlick's Fresnel.

struct Scene {
    cam: vec4<f32>,          // fx, fy, cx, cy (pixels of the S × S crop)
    frame: vec4<f32>,        // S, filter spread, near, far
    tile: vec4<f32>,         // tile origin in the atlas (x, y)
    ambient_up: vec4<f32>,
    ambient_down: vec4<f32>,
    light_dir: array<vec4<f32>, 3>,
    light_col: array<vec4<f32>, 3>,
    bg: vec4<f32>,
    bg_params: vec4<f32>,
    palette: array<vec4<f32>, 4>,
    grade: array<vec4<f32>, 3>,
    tone: vec4<f32>,
    post: vec4<f32>,
    seeds: vec4<u32>,        // background, noise, light count, item count
    items: array<vec4<f32>, 48>,
}

struct Object {
    model: mat4x4<f32>,
    normal_matrix: mat4x4<f32>,
    albedo: vec4<f32>,       // rgb
    albedo2: vec4<f32>,      // skin: palm colour; objects: pattern colour; w: pattern scale
    extra: vec4<f32>,        // skin: nail colour; objects: w = pattern kind
    material: vec4<f32>,     // specular, shininess, wrap, unused
}

@group(0) @binding(0) var<uniform> scene: Scene;
@group(1) @binding(0) var<uniform> object: Object;

struct VertexIn {
    @location(0) pos: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) local: vec3<f32>,
    // Skin: palm side, nail, crease depth, mottling. Objects: zero.
    @location(3) attr: vec4<f32>,
}

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) cam: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) local: vec3<f32>,
    @location(3) attr: vec4<f32>,
}

struct Out {
    @location(0) colour: vec4<f32>,
    @location(1) label: vec4<f32>,
}

@vertex
fn vs_mesh(v: VertexIn) -> VertexOut {
    let p = (object.model * vec4<f32>(v.pos, 1.0)).xyz;
    let n = (object.normal_matrix * vec4<f32>(v.normal, 0.0)).xyz;
    let s = scene.frame.x;
    let near = scene.frame.z;
    let far = scene.frame.w;
    let z = p.z;
    let u = scene.cam.x * p.x + (scene.cam.z + 0.5) * z;
    let w = scene.cam.y * p.y + (scene.cam.w + 0.5) * z;
    var out: VertexOut;
    out.clip = vec4<f32>(2.0 * u / s - z, z - 2.0 * w / s, (z - near) * far / (far - near), z);
    out.cam = p;
    out.normal = n;
    out.local = v.local;
    out.attr = v.attr;
    return out;
}

fn ambient(n: vec3<f32>) -> vec3<f32> {
    // Image up is −y in the camera frame.
    let up = 0.5 - 0.5 * n.y;
    return mix(scene.ambient_down.rgb, scene.ambient_up.rgb, up);
}

fn shade(albedo: vec3<f32>, n: vec3<f32>, view: vec3<f32>, wrap: vec3<f32>, spec: f32, shininess: f32) -> vec3<f32> {
    var col = ambient(n) * albedo;
    for (var i = 0u; i < scene.seeds.z; i++) {
        let l = scene.light_dir[i].xyz;
        let ndl = dot(n, l);
        let diffuse = clamp((vec3<f32>(ndl) + wrap) / (1.0 + wrap), vec3<f32>(0.0), vec3<f32>(1.0));
        let h = normalize(l + view);
        let fresnel = 0.04 + 0.96 * pow(1.0 - clamp(dot(h, view), 0.0, 1.0), 5.0);
        let highlight = pow(max(dot(n, h), 0.0), shininess) * spec * (0.6 + 4.0 * fresnel)
            * smoothstep(0.0, 0.15, ndl);
        col += scene.light_col[i].rgb * (albedo * diffuse + vec3<f32>(highlight));
    }
    return col;
}

fn skin(in: VertexOut) -> vec4<f32> {
    let n = normalize(in.normal);
    let view = normalize(-in.cam);
    let palm = in.attr.x;
    let nail = in.attr.y;
    let crease = in.attr.z;
    var albedo = mix(object.albedo.rgb, object.albedo2.rgb, palm);
    // Mottling (in −0.5 … 0.5): a few per cent, redder in the blotches.
    let m = in.attr.w;
    albedo *= vec3<f32>(1.0 + 0.10 * m, 1.0 + 0.06 * m, 1.0 + 0.05 * m);
    albedo = mix(albedo, object.extra.rgb, nail);
    albedo *= 1.0 - 0.4 * crease;
    // Red light travels farther under the skin: more wrap in red.
    let w = object.material.z;
    let wrap = vec3<f32>(1.5 * w, 0.9 * w, 0.7 * w);
    let spec = object.material.x * (1.0 + 2.5 * nail);
    let shininess = object.material.y * (1.0 + 2.0 * nail);
    return vec4<f32>(shade(albedo, n, view, wrap, spec, shininess), 1.0);
}

fn pattern(kind: f32, p: vec3<f32>, scale: f32) -> f32 {
    let q = p * scale;
    // Stripes, checks and soft blotches, selected without branching.
    let stripes = step(0.5, fract(q.x + 0.3 * q.y));
    let c = floor(q.x) + floor(q.y) + floor(q.z);
    let checks = c - 2.0 * floor(c * 0.5);
    let w = sin(q * 2.1) * cos(q.yzx * 1.7);
    let blotches = smoothstep(-0.25, 0.25, w.x + w.y + w.z);
    let k = vec3<f32>(f32(kind == 1.0), f32(kind == 2.0), f32(kind == 3.0));
    return dot(k, vec3<f32>(stripes, checks, blotches));
}

@fragment
fn fs_hand(in: VertexOut) -> Out {
    return Out(skin(in), vec4<f32>(in.cam.z, 1.0, 0.0, 0.0));
}

@fragment
fn fs_arm(in: VertexOut) -> Out {
    return Out(skin(in), vec4<f32>(0.0));
}

// Skin on an occluder mesh (a face, an arm behind the hand): only marks the hand hidden.
@fragment
fn fs_skin_object(in: VertexOut, @builtin(front_facing) front: bool) -> Out {
    var v = in;
    if (!front) {
        v.normal = -v.normal;
    }
    return Out(skin(v), vec4<f32>(0.0));
}

@fragment
fn fs_object(in: VertexOut, @builtin(front_facing) front: bool) -> Out {
    var n = normalize(in.normal);
    if (!front) {
        n = -n;
    }
    let view = normalize(-in.cam);
    let t = pattern(object.extra.w, in.local, object.albedo2.w);
    let albedo = mix(object.albedo.rgb, object.albedo2.rgb, t);
    let wrap = vec3<f32>(object.material.z);
    return Out(vec4<f32>(shade(albedo, n, view, wrap, object.material.x, object.material.y), 1.0), vec4<f32>(0.0));
}
