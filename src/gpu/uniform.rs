//! The layout of uniform parameter blocks, checked against the WGSL that reads them.
//!
//! Every kernel reads its parameters from binding 0, a WGSL struct that a `#[repr(C)]` Rust
//! struct mirrors byte for byte. Nothing in the compiler ties the two together, so a member
//! added on one side only, or two members swapped, would silently shift every later value. The
//! Rust structs are therefore declared with [`uniform_struct!`](crate::uniform_struct), which
//! records their members ([`UniformLayout`]), and the first dispatch of a pipeline with a given
//! Rust type compares those members with the struct naga reflects from the prepared WGSL
//! ([`check`]).
//!
//! Members whose names start with `_` are padding: they count towards the size but are not
//! compared by name, since the two languages pad differently (`_pad: [u32; 2]` against
//! `_pad0: u32, _pad1: u32`, or no trailing padding at all in WGSL).

/// One member of a Rust uniform struct.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    /// Byte offset in the struct.
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
}

/// A uniform parameter block whose members are known at run time. Implemented by
/// [`uniform_struct!`](crate::uniform_struct), which defines the struct from the same list, so
/// the list cannot drift from the definition.
pub trait UniformLayout: bytemuck::Pod {
    /// The members in declaration order.
    const FIELDS: &'static [Field];
}

/// Defines a `#[repr(C)]`, `bytemuck::Pod` uniform struct and its [`UniformLayout`] from one
/// list of members. Attributes before `struct` (doc comments, further derives) are kept.
///
/// ```
/// i2uv::uniform_struct! {
///     /// What `shaders/my_kernel.wgsl` reads at binding 0.
///     #[derive(Debug)]
///     pub struct MyParams {
///         len: u32,
///         scale: f32,
///         _pad: [u32; 2],
///     }
/// }
/// use i2uv::gpu::UniformLayout;
/// assert_eq!(MyParams::FIELDS[1].name, "scale");
/// assert_eq!(MyParams::FIELDS[1].offset, 4);
/// ```
#[macro_export]
macro_rules! uniform_struct {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $( $(#[$fmeta:meta])* $fvis:vis $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
        $vis struct $name {
            $( $(#[$fmeta])* $fvis $field : $ty ),*
        }

        impl $crate::gpu::UniformLayout for $name {
            const FIELDS: &'static [$crate::gpu::uniform::Field] = &[
                $( $crate::gpu::uniform::Field {
                    name: stringify!($field),
                    offset: ::core::mem::offset_of!($name, $field),
                    size: ::core::mem::size_of::<$ty>(),
                } ),*
            ];
        }
    };
}

/// One member of a reflected WGSL struct.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WgslMember {
    pub name: String,
    pub offset: u32,
    pub size: u32,
}

/// The struct an entry point reads at group 0, binding 0, as naga reflects it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WgslUniform {
    /// The WGSL type name (`Params`).
    pub type_name: String,
    pub size: u32,
    pub members: Vec<WgslMember>,
}

fn is_padding(name: &str) -> bool {
    name.starts_with('_')
}

/// The uniform at `(group, binding)` that `entry` reads (any entry point's when `entry` is
/// `None`). `Ok(None)` when there is none: a kernel that reads no parameters. An error when the
/// binding is not a struct, since then no Rust struct can mirror it.
pub fn reflect(
    module: &naga::Module,
    info: &naga::valid::ModuleInfo,
    entry: Option<&str>,
    group: u32,
    binding: u32,
) -> std::result::Result<Option<WgslUniform>, String> {
    let candidates: Vec<_> = module
        .global_variables
        .iter()
        .filter(|(_, g)| {
            g.space == naga::AddressSpace::Uniform
                && g.binding == Some(naga::ResourceBinding { group, binding })
        })
        .collect();
    let used: Vec<_> = match entry {
        Some(name) => {
            let Some(index) = module.entry_points.iter().position(|e| e.name == name) else {
                return Err(format!("no entry point `{name}`"));
            };
            let uses = info.get_entry_point(index);
            candidates
                .into_iter()
                .filter(|(h, _)| !uses[*h].is_empty())
                .collect()
        }
        None => candidates,
    };
    let Some((_, global)) = used.first() else {
        return Ok(None);
    };
    let ty = &module.types[global.ty];
    let type_name = ty.name.clone().unwrap_or_else(|| "(unnamed)".into());
    let naga::TypeInner::Struct { members, span } = &ty.inner else {
        return Err(format!(
            "the uniform at group {group}, binding {binding} is `{type_name}`, not a struct"
        ));
    };
    let ctx = module.to_ctx();
    Ok(Some(WgslUniform {
        type_name,
        size: *span,
        members: members
            .iter()
            .map(|m| WgslMember {
                name: m.name.clone().unwrap_or_default(),
                offset: m.offset,
                size: module.types[m.ty].inner.try_size(ctx).unwrap_or(0),
            })
            .collect(),
    }))
}

/// The differences between a Rust uniform struct (`fields`, `size` bytes) and the WGSL struct
/// it mirrors; empty when they agree. The Rust struct may carry trailing padding up to the next
/// 16 bytes, the size a uniform binding is rounded to.
pub fn differences(fields: &[Field], size: usize, wgsl: &WgslUniform) -> Vec<String> {
    let mut out = Vec::new();
    let w_size = wgsl.size as usize;
    if size < w_size || size.div_ceil(16) != w_size.div_ceil(16) {
        out.push(format!(
            "size: the Rust struct is {size} bytes, the WGSL struct {w_size} bytes"
        ));
    }
    let rust: Vec<&Field> = fields.iter().filter(|f| !is_padding(f.name)).collect();
    let shader: Vec<&WgslMember> = wgsl
        .members
        .iter()
        .filter(|m| !is_padding(&m.name))
        .collect();
    for (i, (r, w)) in rust.iter().zip(&shader).enumerate() {
        if r.name != w.name {
            out.push(format!(
                "member {i}: `{}` in Rust, `{}` in WGSL",
                r.name, w.name
            ));
            // Every later member is shifted: one message says it.
            return out;
        }
        if r.offset != w.offset as usize {
            out.push(format!(
                "`{}` at byte {} in Rust, {} in WGSL",
                r.name, r.offset, w.offset
            ));
        }
        if r.size != w.size as usize {
            out.push(format!(
                "`{}` is {} bytes in Rust, {} in WGSL",
                r.name, r.size, w.size
            ));
        }
    }
    let names = |v: &mut dyn Iterator<Item = &str>| {
        v.map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ")
    };
    if shader.len() > rust.len() {
        out.push(format!(
            "WGSL members missing in Rust: {}",
            names(&mut shader[rust.len()..].iter().map(|m| m.name.as_str()))
        ));
    }
    if rust.len() > shader.len() {
        out.push(format!(
            "Rust members not in WGSL: {}",
            names(&mut rust[shader.len()..].iter().map(|f| f.name))
        ));
    }
    out
}

/// Checks the Rust type `P` against the reflected `wgsl`: an [`Error::Shader`] naming the file,
/// the entry point, both types and every difference.
///
/// [`Error::Shader`]: crate::Error::Shader
pub fn check<P: UniformLayout>(
    file: &str,
    entry: &str,
    wgsl: &WgslUniform,
) -> crate::error::Result<()> {
    let diffs = differences(P::FIELDS, std::mem::size_of::<P>(), wgsl);
    if diffs.is_empty() {
        return Ok(());
    }
    Err(crate::error::Error::Shader {
        file: file.to_string(),
        message: format!(
            "entry point `{entry}`: the Rust uniform `{}` does not match the WGSL struct `{}` \
             at binding 0: {}",
            std::any::type_name::<P>(),
            wgsl.type_name,
            diffs.join("; ")
        ),
    })
}

/// Checks `P` against the uniform that any entry point of `module` reads at `(group, binding)`
/// (for render pipelines, whose shaders are not built through [`crate::gpu::ShaderSpec`]).
pub fn check_module<P: UniformLayout>(
    file: &str,
    module: &naga::Module,
    info: &naga::valid::ModuleInfo,
    group: u32,
    binding: u32,
) -> crate::error::Result<()> {
    let bad = |message: String| crate::error::Error::Shader {
        file: file.to_string(),
        message,
    };
    let wgsl = reflect(module, info, None, group, binding)
        .map_err(bad)?
        .ok_or_else(|| {
            bad(format!(
                "no uniform at group {group}, binding {binding} for `{}`",
                std::any::type_name::<P>()
            ))
        })?;
    check::<P>(file, &format!("(group {group}, binding {binding})"), &wgsl)
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::uniform_struct! {
        struct Sample {
            len: u32,
            row: u32,
            scale: f32,
            _pad: u32,
            fill: [f32; 4],
        }
    }

    fn wgsl(members: &[(&str, u32, u32)], size: u32) -> WgslUniform {
        WgslUniform {
            type_name: "Params".into(),
            size,
            members: members
                .iter()
                .map(|&(name, offset, size)| WgslMember {
                    name: name.into(),
                    offset,
                    size,
                })
                .collect(),
        }
    }

    #[test]
    fn the_macro_records_every_member() {
        let names: Vec<_> = Sample::FIELDS.iter().map(|f| f.name).collect();
        assert_eq!(names, ["len", "row", "scale", "_pad", "fill"]);
        let offsets: Vec<_> = Sample::FIELDS.iter().map(|f| f.offset).collect();
        assert_eq!(offsets, [0, 4, 8, 12, 16]);
        assert_eq!(Sample::FIELDS[4].size, 16);
    }

    #[test]
    fn padding_is_not_compared_by_name() {
        let same = wgsl(
            &[
                ("len", 0, 4),
                ("row", 4, 4),
                ("scale", 8, 4),
                ("_pad0", 12, 4),
                ("fill", 16, 16),
            ],
            32,
        );
        assert!(differences(Sample::FIELDS, 32, &same).is_empty());
        let moved = wgsl(
            &[
                ("len", 0, 4),
                ("row", 4, 4),
                ("scale", 8, 4),
                ("fill", 12, 16),
            ],
            28,
        );
        let d = differences(Sample::FIELDS, 32, &moved).join("; ");
        assert!(d.contains("`fill` at byte 16 in Rust, 12 in WGSL"), "{d}");
    }
}
