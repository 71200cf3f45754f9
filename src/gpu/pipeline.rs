//! Compute pipelines, built once and cached by (shader file, entry point, constants).
//!
//! Shapes never go into shader text: they travel in uniforms. What *may* vary per pipeline are
//! compile-time tuning constants such as register-tile sizes, which WGSL needs as `const`s to
//! size arrays. A shader declares them with defaults as `const NAME: u32 = 8u;` and a
//! [`ShaderSpec`] overrides them; an override that names no such declaration is an error, so a
//! typo cannot silently fall back to the default.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::gpu::context::GpuContext;
use crate::gpu::shaders;

/// How one binding of a kernel is used. Binding 0 is always the uniform parameter block; the
/// storage buffers follow in order from binding 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Access {
    Read,
    ReadWrite,
}

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct ShaderSpec {
    pub file: &'static str,
    pub entry: &'static str,
    /// Tuning constants replacing the shader's `const` defaults, in a fixed order.
    pub constants: Vec<(&'static str, u32)>,
    /// The storage bindings, from binding 1 on.
    pub storage: Vec<Access>,
}

impl ShaderSpec {
    pub fn new(file: &'static str, entry: &'static str, storage: &[Access]) -> Self {
        Self {
            file,
            entry,
            constants: Vec::new(),
            storage: storage.to_vec(),
        }
    }

    pub fn with_constant(mut self, name: &'static str, value: u32) -> Self {
        self.constants.push((name, value));
        self
    }
}

pub struct Pipeline {
    pub spec: ShaderSpec,
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
}

#[derive(Default)]
pub struct PipelineCache {
    pipelines: Mutex<HashMap<ShaderSpec, Arc<Pipeline>>>,
}

/// Replaces the value of `const NAME: u32 = ...;` declarations in `source`.
pub fn apply_constants(file: &str, source: &str, constants: &[(&str, u32)]) -> Result<String> {
    let mut text = source.to_string();
    for (name, value) in constants {
        let pattern = format!("const {name}: u32 = ");
        let start = text.find(&pattern).ok_or_else(|| Error::Shader {
            file: file.to_string(),
            message: format!("no `const {name}: u32` declaration to override"),
        })? + pattern.len();
        let end = start
            + text[start..].find(';').ok_or_else(|| Error::Shader {
                file: file.to_string(),
                message: format!("unterminated declaration of {name}"),
            })?;
        text.replace_range(start..end, &format!("{value}u"));
    }
    Ok(text)
}

/// Parses and validates WGSL with naga, returning naga's own readable message on failure.
pub fn validate_wgsl(file: &str, source: &str) -> Result<naga::Module> {
    let module = naga::front::wgsl::parse_str(source).map_err(|e| Error::Shader {
        file: file.to_string(),
        message: e.emit_to_string_with_path(source, file),
    })?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| Error::Shader {
        file: file.to_string(),
        message: e.emit_to_string_with_path(source, file),
    })?;
    Ok(module)
}

impl GpuContext {
    /// The pipeline for `spec`, built on first use.
    pub fn pipeline(&self, spec: &ShaderSpec) -> Result<Arc<Pipeline>> {
        let mut cache = self.pipelines.pipelines.lock().map_err(|_| Error::Gpu {
            context: "pipeline cache".into(),
            message: "lock poisoned".into(),
        })?;
        if let Some(p) = cache.get(spec) {
            return Ok(p.clone());
        }
        let pipeline = Arc::new(self.build_pipeline(spec)?);
        cache.insert(spec.clone(), pipeline.clone());
        Ok(pipeline)
    }

    fn build_pipeline(&self, spec: &ShaderSpec) -> Result<Pipeline> {
        let base = shaders::source(spec.file).ok_or_else(|| Error::Shader {
            file: spec.file.to_string(),
            message: "not in the embedded shader list (src/gpu/shaders.rs)".into(),
        })?;
        let edited = shaders::override_source(spec.file)?;
        let base = edited.as_deref().unwrap_or(base);
        let source = apply_constants(spec.file, base, &spec.constants)?;
        // Validate with naga first: its messages point at the WGSL line.
        validate_wgsl(spec.file, &source)?;
        let context = format!("building {}::{}", spec.file, spec.entry);
        self.scoped(&context, || {
            let module = self
                .device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(spec.file),
                    source: wgpu::ShaderSource::Wgsl(source.as_str().into()),
                });
            let mut entries = vec![wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }];
            for (i, access) in spec.storage.iter().enumerate() {
                entries.push(wgpu::BindGroupLayoutEntry {
                    binding: i as u32 + 1,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: *access == Access::Read,
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                });
            }
            let layout = self
                .device
                .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some(spec.entry),
                    entries: &entries,
                });
            let pipeline_layout =
                self.device
                    .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                        label: Some(spec.entry),
                        bind_group_layouts: &[Some(&layout)],
                        immediate_size: 0,
                    });
            let pipeline = self
                .device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(spec.entry),
                    layout: Some(&pipeline_layout),
                    module: &module,
                    entry_point: Some(spec.entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &[],
                        // Our kernels write every workgroup variable before reading it.
                        zero_initialize_workgroup_memory: false,
                    },
                    cache: None,
                });
            Ok(Pipeline {
                spec: spec.clone(),
                pipeline,
                layout,
            })
        })
    }
}
