// requires: sensor.wgsl
// Full-frame passes, 4 horizontally adjacent pixels at a time (one packed
// word of the grey image, whose memory layout the outputs have):
//   plate: fragment pass, the plate with its sensor noise (the pattern's
//          fast path then draws the dot quads over it);
//   post:  fragment pass, the separable Gaussian (or none) and the sensor
//          over the float irradiance; each fragment makes 4 pixels of
//          ROWS consecutive rows, one row per colour attachment, which the
//          read-back copies interleaved.
// On lavapipe what costs is each texture read of the whole frame and each
// store: a fragment reads each input texel (ROWS + 2 RADIUS) (4 + 2 RADIUS)
// / (4 ROWS) times, and its outputs are written as vectors (a compute
// shader's storage writes are a scalar loop over the SIMD lanes).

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

@fragment
fn plate(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<u32> {
    let sp = sensor_params;
    return sensor4(sp, vec4<f32>(sp.plate), vec2<f32>(floor(pos.x) * 4.0 + 0.5, pos.y));
}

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

// What a fragment carries down its strip, besides the ring and weights: the
// sensor's parameters (loaded once), its first row, its packed column and
// that column's first input pixel, the last column and row.
struct Strip {
    sp: Sensor,
    y0: i32,
    gx: u32,
    x0: i32,
    w: i32,
    h: i32,
};

// Output row y of the strip: its vertical half and the sensor. ring[k]: the
// horizontal half of row y - RADIUS + k (clamped); 121: the largest kernel
// (blur_sigma <= 20 px, RADIUS <= 60).
fn strip_row(ring: ptr<function, array<vec4<f32>, 121>>, wk: ptr<function, array<f32, 121>>, st: Strip, y: i32) -> vec4<u32> {
    let r = i32(RADIUS);
    (*ring)[2u * RADIUS] = blur_row(wk, st.x0, min(y + r, st.h), st.w);
    var v = (*ring)[0];
    if (RADIUS > 0u) {
        v = vec4<f32>(0.0);
        for (var k = 0u; k <= 2u * RADIUS; k = k + 1u) {
            v = v + (*wk)[k] * (*ring)[k];
        }
        for (var k = 0u; k < 2u * RADIUS; k = k + 1u) {
            (*ring)[k] = (*ring)[k + 1u];
        }
    }
    return sensor4(st.sp, v, vec2<f32>(f32(st.gx * 4u) + 0.5, f32(y) + 0.5));
}

// The strip of packed column pos.x from row rows * pos.y: the weights and
// the first 2 RADIUS horizontal halves.
fn strip_start(pos: vec4<f32>, rows: u32, wk: ptr<function, array<f32, 121>>, ring: ptr<function, array<vec4<f32>, 121>>) -> Strip {
    let sp = sensor_params;
    let gx = u32(pos.x);
    let st = Strip(sp, i32(u32(pos.y) * rows), gx, i32(gx) * 4 - i32(RADIUS), i32(sp.width) - 1, i32(sp.height) - 1);
    for (var k = 0u; k <= 2u * RADIUS; k = k + 1u) {
        (*wk)[k] = weight(k);
    }
    for (var k = 0u; k < 2u * RADIUS; k = k + 1u) {
        (*ring)[k] = blur_row(wk, st.x0, clamp(st.y0 - i32(RADIUS) + i32(k), 0, st.h), st.w);
    }
    return st;
}

// The rows are calls, not a loop: WGSL cannot ask for unrolling, and in a
// loop lavapipe masks every value the loop carries (a blend per register
// per row). Rows past the image's last are made from clamped rows and
// dropped by the read-back. 8 rows of 8-bit or 4 of 16-bit output: the
// 32 bytes a fragment may write on any adapter.
struct Rows8 {
    @location(0) r0: vec4<u32>,
    @location(1) r1: vec4<u32>,
    @location(2) r2: vec4<u32>,
    @location(3) r3: vec4<u32>,
    @location(4) r4: vec4<u32>,
    @location(5) r5: vec4<u32>,
    @location(6) r6: vec4<u32>,
    @location(7) r7: vec4<u32>,
};

@fragment
fn post8(@builtin(position) pos: vec4<f32>) -> Rows8 {
    var wk: array<f32, 121>;
    var ring: array<vec4<f32>, 121>;
    let st = strip_start(pos, 8u, &wk, &ring);
    let y0 = st.y0;
    var out: Rows8;
    out.r0 = strip_row(&ring, &wk, st, y0);
    out.r1 = strip_row(&ring, &wk, st, y0 + 1);
    out.r2 = strip_row(&ring, &wk, st, y0 + 2);
    out.r3 = strip_row(&ring, &wk, st, y0 + 3);
    out.r4 = strip_row(&ring, &wk, st, y0 + 4);
    out.r5 = strip_row(&ring, &wk, st, y0 + 5);
    out.r6 = strip_row(&ring, &wk, st, y0 + 6);
    out.r7 = strip_row(&ring, &wk, st, y0 + 7);
    return out;
}

struct Rows4 {
    @location(0) r0: vec4<u32>,
    @location(1) r1: vec4<u32>,
    @location(2) r2: vec4<u32>,
    @location(3) r3: vec4<u32>,
};

@fragment
fn post4(@builtin(position) pos: vec4<f32>) -> Rows4 {
    var wk: array<f32, 121>;
    var ring: array<vec4<f32>, 121>;
    let st = strip_start(pos, 4u, &wk, &ring);
    let y0 = st.y0;
    var out: Rows4;
    out.r0 = strip_row(&ring, &wk, st, y0);
    out.r1 = strip_row(&ring, &wk, st, y0 + 1);
    out.r2 = strip_row(&ring, &wk, st, y0 + 2);
    out.r3 = strip_row(&ring, &wk, st, y0 + 3);
    return out;
}
