// requires: sensor.wgsl
// Full-frame passes. Each fragment handles PACK = 4 horizontally adjacent
// pixels (the output is RGBA-integer of a quarter of the width, whose
// memory layout is that of the grey image), because on lavapipe what costs
// is each texture read of the whole frame: packing shares the blur's reads
// between neighbours (horizontal: 4 + 2R reads for 4 pixels instead of
// 4 (2R + 1); vertical: 2R + 1 for 4).
//   plate:  the plate with its sensor noise (the pattern's fast path then
//           draws the dot quads over it);
//   blur_h: horizontal half of the Gaussian, irradiance -> RGBA float;
//   finish: vertical half (or none) and the sensor -> RGBA integer.

// Half-width of the blur kernel, pixels; 0: no blur (a loop bound: a
// pipeline constant).
override RADIUS: u32 = 0u;

struct Weights {
    // w[k] = weights[k / 4][k % 4], k = 0..2 RADIUS (a uniform array: its
    // loads are scalar, unlike a storage buffer's).
    w: array<vec4<f32>, 64>,
};

@group(0) @binding(0) var src: texture_2d<f32>;
@group(0) @binding(1) var<uniform> kernel: Weights;

fn weight(k: u32) -> f32 {
    return kernel.w[k >> 2u][k & 3u];
}

@vertex
fn vs_main(@builtin(vertex_index) vi: u32) -> @builtin(position) vec4<f32> {
    let x = f32((vi << 1u) & 2u) * 2.0 - 1.0;
    let y = f32(vi & 2u) * 2.0 - 1.0;
    return vec4<f32>(x, y, 0.0, 1.0);
}

// Fragment position of pixel k of this packed fragment.
fn pixel_frag(pos: vec2<f32>, k: u32) -> vec2<f32> {
    return vec2<f32>(floor(pos.x) * 4.0 + f32(k) + 0.5, pos.y);
}

@fragment
fn plate(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<u32> {
    let v = sensor_params.plate;
    return vec4<u32>(sensor(v, pixel_frag(pos.xy, 0u)), sensor(v, pixel_frag(pos.xy, 1u)),
                     sensor(v, pixel_frag(pos.xy, 2u)), sensor(v, pixel_frag(pos.xy, 3u)));
}

@fragment
fn blur_h(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    let x0 = i32(floor(pos.x)) * 4 - i32(RADIUS);
    let y = i32(pos.y);
    let w = i32(sensor_params.width) - 1;
    let taps = 2u * RADIUS;
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < taps + 4u; i = i + 1u) {
        let v = textureLoad(src, vec2<i32>(clamp(x0 + i32(i), 0, w), y), 0).x;
        // Input i feeds output j through tap i - j.
        if (i <= taps) { acc.x = acc.x + weight(i) * v; }
        if (i >= 1u && i - 1u <= taps) { acc.y = acc.y + weight(i - 1u) * v; }
        if (i >= 2u && i - 2u <= taps) { acc.z = acc.z + weight(i - 2u) * v; }
        if (i >= 3u) { acc.w = acc.w + weight(i - 3u) * v; }
    }
    return acc;
}

@fragment
fn finish(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<u32> {
    var v = vec4<f32>(0.0);
    if (RADIUS == 0u) {
        let x0 = i32(floor(pos.x)) * 4;
        let y = i32(pos.y);
        let w = i32(sensor_params.width) - 1;
        v = vec4<f32>(textureLoad(src, vec2<i32>(min(x0, w), y), 0).x, textureLoad(src, vec2<i32>(min(x0 + 1, w), y), 0).x,
                      textureLoad(src, vec2<i32>(min(x0 + 2, w), y), 0).x, textureLoad(src, vec2<i32>(min(x0 + 3, w), y), 0).x);
    } else {
        // The vertical half, on the packed output of blur_h.
        let p = vec2<i32>(pos.xy);
        let h = i32(sensor_params.height) - 1;
        for (var i = 0u; i <= 2u * RADIUS; i = i + 1u) {
            v = v + weight(i) * textureLoad(src, vec2<i32>(p.x, clamp(p.y + i32(i) - i32(RADIUS), 0, h)), 0);
        }
    }
    return vec4<u32>(sensor(v.x, pixel_frag(pos.xy, 0u)), sensor(v.y, pixel_frag(pos.xy, 1u)),
                     sensor(v.z, pixel_frag(pos.xy, 2u)), sensor(v.w, pixel_frag(pos.xy, 3u)));
}
