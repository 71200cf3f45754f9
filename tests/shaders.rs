//! Every file in shaders/ parses and validates with naga (with its `// #include`s expanded and
//! each `// #if` block on and off), and every file, shaders/include/ too, is embedded in the
//! binary.

use i2uv::gpu::pipeline::{prepare_source, validate_wgsl};
use i2uv::gpu::shaders::SHADER_FILES;

#[test]
fn every_shader_validates_with_naga() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let mut on_disk: Vec<String> = std::fs::read_dir(dir)
        .expect("shaders/ exists")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    assert!(!on_disk.is_empty());
    let kernels = on_disk.clone();
    on_disk.extend(
        std::fs::read_dir(format!("{dir}/include"))
            .expect("shaders/include/ exists")
            .map(|e| format!("include/{}", e.unwrap().file_name().to_string_lossy()))
            .filter(|n| n.ends_with(".wgsl")),
    );
    on_disk.sort();
    let mut failures = Vec::new();
    for name in &kernels {
        let text = std::fs::read_to_string(format!("{dir}/{name}")).unwrap();
        // The defaults, and each `// #if NAME` block switched on.
        let mut variants = vec![vec![]];
        for line in text.lines() {
            if let Some(flag) = line.trim().strip_prefix("// #if ") {
                variants.push(vec![(flag.trim(), 1)]);
            }
        }
        for constants in &variants {
            let checked =
                prepare_source(name, &text, constants).and_then(|s| validate_wgsl(name, &s));
            if let Err(e) = checked {
                failures.push(format!("{constants:?}: {e}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    let mut embedded: Vec<String> = SHADER_FILES.iter().map(|(n, _)| n.to_string()).collect();
    embedded.sort();
    assert_eq!(
        embedded, on_disk,
        "src/gpu/shaders.rs must embed exactly the files in shaders/"
    );
}

#[test]
fn naga_errors_are_readable() {
    let err = validate_wgsl("broken.wgsl", "fn f() -> u32 { return 1.5; }").unwrap_err();
    let text = err.to_string();
    assert!(text.contains("broken.wgsl"), "{text}");
}
