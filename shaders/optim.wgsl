// Adam / AdamW on one parameter tensor per dispatch (train/optim.rs), as PyTorch's torch.optim.AdamW
// (decoupled weight decay; weight_decay = 0 is Adam):
//   w ← w·(1 − lr·wd)
//   m ← β1·m + (1 − β1)·g,  v ← β2·v + (1 − β2)·g²
//   w ← w − (lr / bc1) · m / (√v / √bc2 + ε),  bc1 = 1 − β1^t, bc2 = 1 − β2^t
//   ema ← d·ema + (1 − d)·w   (adam_step_ema only, after the update)
// and the same average of a tensor the step changes without a gradient (ema_track*: batch norm's
// running statistics, so that averaged weights are evaluated with averaged statistics).
// The step is recorded once and replayed, so what changes per step (lr, bc1, bc2, d) is read from
// the small `hyper` storage buffer the host rewrites before each submission; the uniform holds
// what is fixed. One invocation per element (adam_step*) or per 4 elements with vec4 loads
// (adam_step*_vec4, for tensors whose length is a multiple of 4: lavapipe pays per load, not per
// lane); each element is read and written by one thread.

struct Params {
    len: u32,
    row: u32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    weight_decay: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// hyper = (lr, bc1, bc2, ema decay)
@group(0) @binding(1) var<storage, read> hyper: array<f32>;
@group(0) @binding(2) var<storage, read> grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> param: array<f32>;
@group(0) @binding(4) var<storage, read_write> m1: array<f32>;
@group(0) @binding(5) var<storage, read_write> m2: array<f32>;
@group(0) @binding(6) var<storage, read_write> ema: array<f32>;

fn update(i: u32) -> f32 {
    let lr = hyper[0];
    let bc1 = hyper[1];
    let bc2 = hyper[2];
    let g = grad[i];
    let m = params.beta1 * m1[i] + (1.0 - params.beta1) * g;
    let v = params.beta2 * m2[i] + (1.0 - params.beta2) * g * g;
    m1[i] = m;
    m2[i] = v;
    let denom = sqrt(v) / sqrt(bc2) + params.eps;
    let w = param[i] * (1.0 - lr * params.weight_decay) - (lr / bc1) * (m / denom);
    param[i] = w;
    return w;
}

@compute @workgroup_size(256)
fn adam_step(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    update(i);
}

@compute @workgroup_size(256)
fn adam_step_ema(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let w = update(i);
    let d = hyper[3];
    ema[i] = d * ema[i] + (1.0 - d) * w;
}

// ---- The same on vec4s (len counts vec4s). The bindings alias the scalar ones above; no entry
// point uses both.

@group(0) @binding(2) var<storage, read> grad4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> param4: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> m14: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> m24: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> ema4: array<vec4<f32>>;

fn update4(i: u32) -> vec4<f32> {
    let lr = hyper[0];
    let bc1 = hyper[1];
    let bc2 = hyper[2];
    let g = grad4[i];
    let m = params.beta1 * m14[i] + (1.0 - params.beta1) * g;
    let v = params.beta2 * m24[i] + (1.0 - params.beta2) * g * g;
    m14[i] = m;
    m24[i] = v;
    let denom = sqrt(v) / sqrt(bc2) + params.eps;
    let w = param4[i] * (1.0 - lr * params.weight_decay) - (lr / bc1) * (m / denom);
    param4[i] = w;
    return w;
}

@compute @workgroup_size(256)
fn adam_step_vec4(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    update4(i);
}

@compute @workgroup_size(256)
fn adam_step_ema_vec4(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let w = update4(i);
    let d = hyper[3];
    ema4[i] = d * ema4[i] + (1.0 - d) * w;
}

// ---- The EMA of a tracked tensor (no gradient, no moments): ema ← d·ema + (1 − d)·value. The
// bindings alias those above; the buffers bound are (hyper, value, ema).

@group(0) @binding(2) var<storage, read> tracked: array<f32>;
@group(0) @binding(3) var<storage, read_write> tracked_ema: array<f32>;
@group(0) @binding(2) var<storage, read> tracked4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> tracked_ema4: array<vec4<f32>>;

@compute @workgroup_size(256)
fn ema_track(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let d = hyper[3];
    tracked_ema[i] = d * tracked_ema[i] + (1.0 - d) * tracked[i];
}

@compute @workgroup_size(256)
fn ema_track_vec4(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row;
    if i >= params.len {
        return;
    }
    let d = hyper[3];
    tracked_ema4[i] = d * tracked_ema4[i] + (1.0 - d) * tracked4[i];
}
