//! Every WGSL file under `shaders/`, embedded at compile time so the binary needs no files.
//!
//! A test checks that this list and the directory agree, and that each file validates with naga.
//! Files under `include/` are fragments that kernels pull in with `// #include`
//! (`gpu::pipeline::expand_includes`); they are validated as part of the kernels that include
//! them.

macro_rules! shader_files {
    ($($name:literal),* $(,)?) => {
        pub const SHADER_FILES: &[(&str, &str)] = &[
            $(($name, include_str!(concat!("../../shaders/", $name)))),*
        ];
    };
}

shader_files![
    "elementwise_unary.wgsl",
    "elementwise_binary.wgsl",
    "conv2d.wgsl",
    "conv2d_generic.wgsl",
    "conv2d_winograd.wgsl",
    "conv2d_pointwise.wgsl",
    "batch_norm.wgsl",
    "pool.wgsl",
    "upsample.wgsl",
    "grid_sample.wgsl",
    "synth_scene.wgsl",
    "synth_background.wgsl",
    "synth_composite.wgsl",
    "synth_normalize.wgsl",
    "uv_mesh_to_uv.wgsl",
    "uv_to_mesh.wgsl",
    "infer_preprocess.wgsl",
    "conv2d_grad.wgsl",
    "conv2d_grad_util.wgsl",
    "batch_norm_train.wgsl",
    "activation_grad.wgsl",
    "pool_grad.wgsl",
    "upsample_grad.wgsl",
    "grid_sample_grad.wgsl",
    "loss.wgsl",
    "optim.wgsl",
    "augment.wgsl",
    "include/conv2d_io.wgsl",
    "include/conv2d_epilogue.wgsl",
    "include/conv2d_rows.wgsl",
    "include/from_lane.wgsl",
];

/// The source of `shaders/<file>`.
pub fn source(file: &str) -> Option<&'static str> {
    SHADER_FILES
        .iter()
        .find(|(name, _)| *name == file)
        .map(|(_, text)| *text)
}

/// Kernel development without rebuilding: with `I2UV_SHADER_DIR` set, shaders are read from
/// that directory instead of the embedded copies (a file missing there is an error, so a typo
/// in the path cannot silently fall back).
pub fn override_source(file: &str) -> crate::error::Result<Option<String>> {
    let Some(dir) = std::env::var_os("I2UV_SHADER_DIR") else {
        return Ok(None);
    };
    let path = std::path::Path::new(&dir).join(file);
    std::fs::read_to_string(&path)
        .map(Some)
        .map_err(|e| crate::error::Error::Shader {
            file: file.to_string(),
            message: format!("I2UV_SHADER_DIR: cannot read {}: {e}", path.display()),
        })
}
