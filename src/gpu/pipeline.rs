//! Compute pipelines, built once and cached by (shader file, entry point, constants).
//!
//! Shapes never go into shader text: they travel in uniforms. What *may* vary per pipeline are
//! compile-time tuning constants such as register-tile sizes, which WGSL needs as `const`s to
//! size arrays. A shader declares them with defaults as `const NAME: u32 = 8u;` and a
//! [`ShaderSpec`] overrides them; an override that names no such declaration is an error, so a
//! typo cannot silently fall back to the default.
//!
//! A constant may also switch whole lines in or out, for code that some adapters cannot compile
//! at all (subgroup operations on an adapter without them): lines between `// #if NAME` and
//! `// #endif` (with an optional `// #else`) are kept only when the constant NAME is non-zero.
//! Blocks do not nest. WGSL has no includes, so helpers that several kernels share live in
//! `shaders/include/` and a line `// #include include/FILE.wgsl` stands for the file's text.
//! [`prepare_source`] does all three steps.

use std::any::TypeId;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::gpu::context::GpuContext;
use crate::gpu::shaders;
use crate::gpu::uniform::{self, UniformLayout, WgslUniform};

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
    /// The struct the entry point reads at binding 0, reflected from the prepared source.
    pub uniform: Option<WgslUniform>,
    /// The Rust parameter types already checked against `uniform`.
    checked: Mutex<Vec<TypeId>>,
}

impl Pipeline {
    /// Checks the Rust parameter type `P` against the kernel's binding-0 struct, the first time
    /// this pipeline is used with `P`; later calls only look the type up.
    pub fn check_uniform<P: UniformLayout>(&self) -> Result<()> {
        let mut checked = self.checked.lock().map_err(|_| Error::Gpu {
            context: "uniform layout check".into(),
            message: "lock poisoned".into(),
        })?;
        let id = TypeId::of::<P>();
        if checked.contains(&id) {
            return Ok(());
        }
        let Some(wgsl) = &self.uniform else {
            return Err(Error::Shader {
                file: self.spec.file.to_string(),
                message: format!(
                    "entry point `{}` reads no uniform at binding 0, but is given `{}`",
                    self.spec.entry,
                    std::any::type_name::<P>()
                ),
            });
        };
        uniform::check::<P>(self.spec.file, self.spec.entry, wgsl)?;
        checked.push(id);
        Ok(())
    }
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

/// The value of `const NAME: u32 = Vu;` in `source`.
fn constant_value(file: &str, source: &str, name: &str) -> Result<u32> {
    let pattern = format!("const {name}: u32 = ");
    let bad = |message: String| Error::Shader {
        file: file.to_string(),
        message,
    };
    let start = source.find(&pattern).ok_or_else(|| {
        bad(format!(
            "`// #if {name}` names no `const {name}: u32` declaration"
        ))
    })? + pattern.len();
    let text = source[start..].split(';').next().unwrap_or("").trim();
    text.trim_end_matches('u')
        .parse()
        .map_err(|_| bad(format!("`const {name}` is `{text}`, not a u32 literal")))
}

/// Keeps or drops the lines of `// #if NAME` ... `// #else` ... `// #endif` blocks by the value
/// of the constant NAME. The directive lines become empty lines, so naga's line numbers still
/// point into the file.
pub fn select_blocks(file: &str, source: &str) -> Result<String> {
    let bad = |line: usize, message: &str| Error::Shader {
        file: file.to_string(),
        message: format!("line {}: {message}", line + 1),
    };
    // (line of the `#if`, whether the current branch is kept)
    let mut open: Option<(usize, bool)> = None;
    let mut out = String::with_capacity(source.len());
    for (i, line) in source.lines().enumerate() {
        let directive = line.trim().strip_prefix("// #").map(str::trim);
        match directive.map(|d| d.split_once(' ').unwrap_or((d, ""))) {
            Some(("if", name)) => {
                if open.is_some() {
                    return Err(bad(i, "`// #if` blocks do not nest"));
                }
                open = Some((i, constant_value(file, source, name.trim())? != 0));
                out.push('\n');
            }
            Some(("else", _)) => {
                let (at, keep) = open.ok_or_else(|| bad(i, "`// #else` without `// #if`"))?;
                open = Some((at, !keep));
                out.push('\n');
            }
            Some(("endif", _)) => {
                open.take()
                    .ok_or_else(|| bad(i, "`// #endif` without `// #if`"))?;
                out.push('\n');
            }
            _ => {
                if open.is_none_or(|(_, keep)| keep) {
                    out.push_str(line);
                }
                out.push('\n');
            }
        }
    }
    if let Some((at, _)) = open {
        return Err(bad(at, "`// #if` without `// #endif`"));
    }
    Ok(out)
}

/// Replaces each `// #include NAME` line with the text of shader NAME (embedded, or from
/// `I2UV_SHADER_DIR`). Included files may not include others.
pub fn expand_includes(file: &str, source: &str) -> Result<String> {
    let mut out = String::with_capacity(source.len());
    for line in source.lines() {
        let Some(name) = line.trim().strip_prefix("// #include ").map(str::trim) else {
            out.push_str(line);
            out.push('\n');
            continue;
        };
        let missing = || Error::Shader {
            file: file.to_string(),
            message: format!(
                "`// #include {name}`: not in the embedded shader list (src/gpu/shaders.rs)"
            ),
        };
        let embedded = shaders::source(name).ok_or_else(missing)?;
        let edited = shaders::override_source(name)?;
        let text = edited.as_deref().unwrap_or(embedded);
        if text.lines().any(|l| l.trim().starts_with("// #include ")) {
            return Err(Error::Shader {
                file: file.to_string(),
                message: format!("`// #include {name}`: included files may not include others"),
            });
        }
        out.push_str(text);
        if !text.ends_with('\n') {
            out.push('\n');
        }
    }
    Ok(out)
}

/// The WGSL of a pipeline: `constants` applied, the `// #include` lines expanded, then the
/// `// #if` blocks selected.
pub fn prepare_source(file: &str, source: &str, constants: &[(&str, u32)]) -> Result<String> {
    let source = expand_includes(file, &apply_constants(file, source, constants)?)?;
    select_blocks(file, &source)
}

/// Parses and validates WGSL with naga, returning naga's own readable message on failure.
pub fn validate_wgsl(file: &str, source: &str) -> Result<naga::Module> {
    Ok(validate_wgsl_info(file, source)?.0)
}

/// [`validate_wgsl`], also returning naga's analysis (which globals each entry point uses).
pub fn validate_wgsl_info(
    file: &str,
    source: &str,
) -> Result<(naga::Module, naga::valid::ModuleInfo)> {
    let module = naga::front::wgsl::parse_str(source).map_err(|e| Error::Shader {
        file: file.to_string(),
        message: e.emit_to_string_with_path(source, file),
    })?;
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| Error::Shader {
        file: file.to_string(),
        message: e.emit_to_string_with_path(source, file),
    })?;
    Ok((module, info))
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
        let source = prepare_source(spec.file, base, &spec.constants)?;
        // Validate with naga first: its messages point at the WGSL line.
        let (naga_module, info) = validate_wgsl_info(spec.file, &source)?;
        let uniform =
            uniform::reflect(&naga_module, &info, Some(spec.entry), 0, 0).map_err(|message| {
                Error::Shader {
                    file: spec.file.to_string(),
                    message: format!("entry point `{}`: {message}", spec.entry),
                }
            })?;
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
                uniform,
                checked: Mutex::new(Vec::new()),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str =
        "const SHARE: u32 = 0u;\n// #if SHARE\nshared\n// #else\nplain\n// #endif\nboth\n";

    #[test]
    fn blocks_follow_the_constant() {
        let off = prepare_source("t.wgsl", TEXT, &[]).unwrap();
        assert!(off.contains("plain") && !off.contains("shared") && off.contains("both"));
        let on = prepare_source("t.wgsl", TEXT, &[("SHARE", 1)]).unwrap();
        assert!(on.contains("shared") && !on.contains("plain") && on.contains("both"));
        // Line numbers are kept for naga's messages.
        assert_eq!(on.lines().count(), TEXT.lines().count());
    }

    #[test]
    fn includes_are_expanded_inside_blocks() {
        let text = "const S: u32 = 0u;\n// #if S\n// #include include/from_lane.wgsl\n// #endif\n";
        let off = prepare_source("t.wgsl", text, &[]).unwrap();
        assert!(!off.contains("subgroupBroadcast"));
        let on = prepare_source("t.wgsl", text, &[("S", 1)]).unwrap();
        assert!(on.contains("fn from_lane"));
        assert!(!on.lines().any(|l| l.trim().starts_with("// #include")));
        let err = prepare_source("t.wgsl", "// #include include/nope.wgsl\n", &[]).unwrap_err();
        assert!(err.to_string().contains("include/nope.wgsl"), "{err}");
    }

    #[test]
    fn malformed_blocks_are_errors() {
        for (text, needle) in [
            ("// #if X\n", "names no"),
            ("const X: u32 = 1u;\n// #if X\n", "without `// #endif`"),
            ("// #endif\n", "without `// #if`"),
            ("const X: u32 = 1u;\n// #if X\n// #if X\n", "do not nest"),
        ] {
            let err = select_blocks("t.wgsl", text).unwrap_err().to_string();
            assert!(err.contains(needle), "{text:?}: {err}");
        }
    }
}
