// requires: sensor.wgsl
// Full-frame passes, 4 horizontally adjacent pixels at a time (one packed
// word of the grey image, whose memory layout the outputs have):
//   plate: fragment pass, the plate with its sensor noise (the pattern's
//          fast path then draws the dot quads over it);
//   post:  compute pass, the separable Gaussian (or none) and the sensor
//          over the float irradiance, into a storage buffer of packed
//          integers that is copied straight to the read-back buffer.
// On lavapipe what costs is each texture read of the whole frame, and a
// fragment pass's render target and the texture copy after it: one compute
// pass reads each input texel (4 + 2 RADIUS) / 4 times and nothing else.

// Half-width of the blur kernel, pixels; 0: no blur (a loop bound: a
// pipeline constant).
override RADIUS: u32 = 0u;

struct Weights {
    // w[k] = weights[k / 4][k % 4], k = 0..2 RADIUS (a uniform array: its
    // loads are scalar, unlike a storage buffer's).
    w: array<vec4<f32>, 64>,
};

// The float irradiance, read as a storage image (its loads cost far less
// than a sampled texture's texel fetches on lavapipe).
@group(0) @binding(0) var src: texture_storage_2d<r32float, read>;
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

// Each invocation walks down a strip of STRIP rows of one packed column,
// keeping the last 2 RADIUS + 1 horizontally blurred rows in registers (the
// ring's indices are constant once the loops over RADIUS are unrolled).
override STRIP: u32 = 64u;
// 16-bit output (two words per 4 pixels) instead of 8-bit (one word).
override SIXTEEN: bool = false;

@group(0) @binding(2) var<storage, read_write> packed_out: array<u32>;

fn texel(p: vec2<i32>) -> f32 {
    return textureLoad(src, p).x;
}

// The horizontal half for the 4 pixels from x0 + RADIUS of row y (input i
// feeds output j through tap i - j); RADIUS = 0: the raw irradiance. wk:
// the kernel's weights.
fn blur_row(wk: ptr<function, array<f32, 121>>, x0: i32, y: i32, w: i32) -> vec4<f32> {
    if (RADIUS == 0u) {
        return vec4<f32>(texel(vec2<i32>(min(x0, w), y)), texel(vec2<i32>(min(x0 + 1, w), y)),
                         texel(vec2<i32>(min(x0 + 2, w), y)), texel(vec2<i32>(min(x0 + 3, w), y)));
    }
    let taps = 2u * RADIUS;
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < taps + 4u; i = i + 1u) {
        let v = texel(vec2<i32>(clamp(x0 + i32(i), 0, w), y));
        if (i <= taps) { acc.x = acc.x + (*wk)[i] * v; }
        if (i >= 1u && i - 1u <= taps) { acc.y = acc.y + (*wk)[i - 1u] * v; }
        if (i >= 2u && i - 2u <= taps) { acc.z = acc.z + (*wk)[i - 2u] * v; }
        if (i >= 3u) { acc.w = acc.w + (*wk)[i - 3u] * v; }
    }
    return acc;
}

@compute @workgroup_size(64)
fn post(@builtin(global_invocation_id) gid: vec3<u32>) {
    let pw = (sensor_params.width + 3u) / 4u;
    let h = i32(sensor_params.height);
    let y0 = i32(gid.y * STRIP);
    if (gid.x >= pw || y0 >= h) {
        return;
    }
    let w = i32(sensor_params.width) - 1;
    let r = i32(RADIUS);
    let x0 = i32(gid.x) * 4 - r;
    // The sensor's parameters and the weights, loaded once: lavapipe would
    // reload a uniform after every storage write (which might alias it).
    let sp = sensor_params;
    var wk: array<f32, 121>;
    for (var k = 0u; k <= 2u * RADIUS; k = k + 1u) {
        wk[k] = weight(k);
    }
    // ring[k]: the horizontal half of row y - RADIUS + k (clamped); 121:
    // the largest kernel (blur_sigma <= 20 px, RADIUS <= 60).
    var ring: array<vec4<f32>, 121>;
    for (var k = 0u; k < 2u * RADIUS; k = k + 1u) {
        ring[k] = blur_row(&wk, x0, clamp(y0 - r + i32(k), 0, h - 1), w);
    }
    let y1 = min(y0 + i32(STRIP), h);
    for (var y = y0; y < y1; y = y + 1) {
        ring[2u * RADIUS] = blur_row(&wk, x0, min(y + r, h - 1), w);
        var v = ring[0];
        if (RADIUS > 0u) {
            v = vec4<f32>(0.0);
            for (var k = 0u; k <= 2u * RADIUS; k = k + 1u) {
                v = v + wk[k] * ring[k];
            }
            for (var k = 0u; k < 2u * RADIUS; k = k + 1u) {
                ring[k] = ring[k + 1u];
            }
        }
        let fx = f32(gid.x * 4u) + 0.5;
        let fy = f32(y) + 0.5;
        let q = vec4<u32>(sensor_with(sp, v.x, vec2<f32>(fx, fy)), sensor_with(sp, v.y, vec2<f32>(fx + 1.0, fy)),
                          sensor_with(sp, v.z, vec2<f32>(fx + 2.0, fy)), sensor_with(sp, v.w, vec2<f32>(fx + 3.0, fy)));
        let i = u32(y) * pw + gid.x;
        if (SIXTEEN) {
            packed_out[2u * i] = q.x | (q.y << 16u);
            packed_out[2u * i + 1u] = q.z | (q.w << 16u);
        } else {
            packed_out[i] = q.x | (q.y << 8u) | (q.z << 16u) | (q.w << 24u);
        }
    }
}
