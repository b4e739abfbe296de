//! CPU test: every WGSL file in render/shaders/ parses and validates with naga
//! (as the renderer compiles it: files that start with
//! `// requires: sensor.wgsl` get the sensor prepended), so a shader error
//! fails fast without any GPU.

use std::path::Path;

#[test]
fn every_wgsl_file_parses_and_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let sensor = std::fs::read_to_string(dir.join("sensor.wgsl")).expect("shaders/sensor.wgsl");
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("shaders/ exists") {
        let path = entry.expect("entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        let text = std::fs::read_to_string(&path).expect("readable");
        let source = if text.starts_with("// requires: sensor.wgsl") { format!("{sensor}\n{text}") } else { text };
        let module = naga::front::wgsl::parse_str(&source).unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&source)));
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
            .validate(&module)
            .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&source)));
        checked.push(path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
    }
    checked.sort();
    assert_eq!(checked, ["baseline.wgsl", "effects.wgsl", "mesh.wgsl", "pattern.wgsl", "sensor.wgsl"]);
}

#[test]
fn the_renderer_can_move_to_the_loop_thread() {
    fn send<T: Send>() {}
    send::<jointfree_render::Renderer>();
    send::<jointfree_render::RenderedFrame>();
}
