// The rest of the robot (base, legs, platform, pattern plate) as triangles.
// Vertices arrive already projected on the CPU in f64, lens distortion
// included, as clip coordinates (x, y, z, w = depth Z), so that
// interpolation stays perspective-correct; each carries its shaded grey level.

struct VIn {
    @location(0) clip: vec4<f32>,
    @location(1) level: f32,
};

struct VOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) level: f32,
};

@vertex
fn vs_main(v: VIn) -> VOut {
    var out: VOut;
    out.pos = v.clip;
    out.level = v.level;
    return out;
}

@fragment
fn fs_main(in: VOut) -> @location(0) vec4<f32> {
    return vec4<f32>(in.level, 0.0, 0.0, 1.0);
}
