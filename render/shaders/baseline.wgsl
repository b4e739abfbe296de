// The naive renderer the benchmark compares against: a full-screen pass
// that supersamples every pixel SS x SS, intersects each sample's ray with
// the pattern plane and tests it against every dot. Undistorted camera only.

override SS: u32 = 8u;
override NDOTS: u32 = 9u;

struct Base {
    // Rows of the homography pixel -> pattern plane (x, y in metres).
    g0: vec4<f32>,
    g1: vec4<f32>,
    g2: vec4<f32>,
    // plate level, dot level, 2 / width, 2 / height
    levels: vec4<f32>,
};

@group(0) @binding(0) var<uniform> base: Base;
@group(0) @binding(1) var<storage, read> discs: array<vec4<f32>>; // x, y, r^2, 0

@vertex
fn vs_main(@builtin(vertex_index) vi: u32) -> @builtin(position) vec4<f32> {
    let x = f32((vi << 1u) & 2u) * 2.0 - 1.0;
    let y = f32(vi & 2u) * 2.0 - 1.0;
    return vec4<f32>(x, y, 0.0, 1.0);
}

@fragment
fn fs_main(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    var inside = 0u;
    for (var j = 0u; j < SS; j = j + 1u) {
        for (var i = 0u; i < SS; i = i + 1u) {
            let px = pos.xy - vec2<f32>(0.5, 0.5) + (vec2<f32>(f32(i), f32(j)) + vec2<f32>(0.5, 0.5)) / f32(SS) - vec2<f32>(0.5, 0.5);
            let m = vec3<f32>(px, 1.0);
            let hz = dot(base.g2.xyz, m);
            let p = vec2<f32>(dot(base.g0.xyz, m), dot(base.g1.xyz, m)) / hz;
            for (var k = 0u; k < NDOTS; k = k + 1u) {
                let d = p - discs[k].xy;
                if (dot(d, d) < discs[k].z) {
                    inside = inside + 1u;
                }
            }
        }
    }
    let c = f32(inside) / f32(SS * SS);
    return vec4<f32>(mix(base.levels.x, base.levels.y, c), 0.0, 0.0, 1.0);
}
