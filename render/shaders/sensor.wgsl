// The sensor: vignetting, exposure, shot noise, saturation, read noise and
// quantisation of each pixel's irradiance (fraction of full scale). Shared
// by pattern.wgsl and effects.wgsl (the renderer prepends this file to
// theirs), so the plate pass, the dot quads and the full-frame pass give a
// pixel the same value. Noise is a counter-based hash of (seed, frame,
// pixel): every frame is reproducible and independent of the others.
// The switches are pipeline constants, so a disabled effect costs nothing.

override SHOT: bool = false;
override READ: bool = false;
override VIGNETTE: bool = false;
// One Box-Muller for two pixels (see sensor4).
override PAIRED: bool = false;

struct Sensor {
    width: u32,
    height: u32,
    key0: u32,
    key1: u32,
    // Principal point (pixels) and 1 / (distance to the farthest corner)^2.
    center: vec2<f32>,
    inv_corner2: f32,
    vignetting: f32,
    exposure: f32,
    // 1 / full-well capacity (electrons at full scale).
    inv_full_well: f32,
    // Read noise, fraction of full scale.
    read_sigma: f32,
    // Largest output value (255 or 65535).
    max_value: f32,
    plate: f32,
    pad0: f32,
    pad1: f32,
    pad2: f32,
};

@group(1) @binding(0) var<uniform> sensor_params: Sensor;

fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// ln(u) for u in (0, 1]: exponent plus the atanh series of the mantissa
// (|error| < 2e-7); lavapipe's own log and sin/cos cost several times more.
fn fast_ln(u: f32) -> f32 {
    let bits = bitcast<u32>(u);
    let e = f32(i32((bits >> 23u) & 0xffu) - 127);
    let m = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series = t * (2.0 + t2 * (0.6666666667 + t2 * (0.4 + t2 * (0.2857142857 + t2 * (0.2222222222 + t2 * 0.1818181818)))));
    return e * 0.6931471805599453 + series;
}

// (cos, sin) of 2 pi v for v in [0, 1): Taylor series on [-pi, pi]
// (|error| < 1e-6).
fn fast_cis(v: f32) -> vec2<f32> {
    let x = 6.283185307179586 * (v - 0.5);
    let x2 = x * x;
    let s = x * (1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362880.0 + x2 * (-1.0 / 39916800.0 + x2 * (1.0 / 6227020800.0 + x2 * (-1.0 / 1307674368000.0))))))));
    let c = 1.0 + x2 * (-0.5 + x2 * (1.0 / 24.0 + x2 * (-1.0 / 720.0 + x2 * (1.0 / 40320.0 + x2 * (-1.0 / 3628800.0 + x2 * (1.0 / 479001600.0 + x2 * (-1.0 / 87178291200.0 + x2 * (1.0 / 20922789888000.0))))))));
    // Shifted by half a turn.
    return -vec2<f32>(c, s);
}

// Exposure and vignetting of one pixel's irradiance. `frag` is the fragment
// position (pixel centre + 0.5, wgpu convention).
fn exposed(s: Sensor, irradiance: f32, frag: vec2<f32>) -> f32 {
    var v = irradiance * s.exposure;
    if (VIGNETTE) {
        let d = frag - vec2<f32>(0.5, 0.5) - s.center;
        v = v * (1.0 - s.vignetting * dot(d, d) * s.inv_corner2);
    }
    return v;
}

// Two independent unit normals from one hash of pixel p (one round: 32-bit
// multiplies are what costs on lavapipe) and one Box-Muller transform:
// rad * (cos, sin). Two 16-bit uniforms, so the normals reach 4.854 sigma
// (gpu.rs's MAX_NORMAL).
fn normals(s: Sensor, p: vec2<u32>) -> vec2<f32> {
    let a = pcg((p.y * s.width + p.x) ^ s.key0) ^ s.key1;
    let u1 = (f32(a >> 16u) + 0.5) * (1.0 / 65536.0);
    let u2 = f32(a & 0xffffu) * (1.0 / 65536.0);
    let rad = sqrt(max(-2.0 * fast_ln(u1), 0.0));
    return fast_cis(u2) * rad;
}

fn quantise(s: Sensor, v: f32) -> u32 {
    return u32(clamp(round(v * s.max_value), 0.0, s.max_value));
}

// Shot noise (Poisson electrons, Gaussian at these counts), the well's
// saturation, then the read noise, with the pixel's own two normals.
fn noisy(s: Sensor, v0: f32, z: vec2<f32>) -> f32 {
    var v = v0;
    if (SHOT) {
        let e = max(v, 0.0);
        v = e + sqrt(e * s.inv_full_well) * z.x;
    }
    // The well saturates before the read-out adds its noise.
    v = min(v, 1.0);
    if (READ) {
        v = v + s.read_sigma * z.y;
    }
    return v;
}

// The sensor over the 4 pixels from fragment position `frag` (x a multiple
// of 4, + 0.5): what the plate pass, the dot quads and the full-frame pass
// each make, so that they agree pixel for pixel.
//
// PAIRED: one hash and one Box-Muller serve pixels 2j and 2j + 1, each
// taking one normal for its shot and read noise together (their variances
// add). The sum has the model's distribution exactly when the well cannot
// fill before the read-out, which the renderer proves for the frame's
// brightest level before it sets PAIRED; with only one of the two noises it
// always holds. Otherwise every pixel draws its own two normals.
fn sensor4(s: Sensor, irradiance: vec4<f32>, frag: vec2<f32>) -> vec4<u32> {
    var v = vec4<f32>(exposed(s, irradiance.x, frag), exposed(s, irradiance.y, frag + vec2<f32>(1.0, 0.0)),
                      exposed(s, irradiance.z, frag + vec2<f32>(2.0, 0.0)), exposed(s, irradiance.w, frag + vec2<f32>(3.0, 0.0)));
    if (SHOT || READ) {
        let p = vec2<u32>(frag);
        if (PAIRED) {
            let z = vec4<f32>(normals(s, p), normals(s, p + vec2<u32>(2u, 0u)));
            var var2 = vec4<f32>(0.0);
            if (SHOT) {
                v = max(v, vec4<f32>(0.0));
                var2 = v * s.inv_full_well;
            }
            if (READ) {
                // The well clips before the read-out: a no-op with shot
                // noise (PAIRED proved it), but the exposure alone may
                // exceed full scale.
                v = min(v, vec4<f32>(1.0));
                var2 = var2 + s.read_sigma * s.read_sigma;
            }
            v = v + sqrt(var2) * z;
        } else {
            v = vec4<f32>(noisy(s, v.x, normals(s, p)), noisy(s, v.y, normals(s, p + vec2<u32>(1u, 0u))),
                          noisy(s, v.z, normals(s, p + vec2<u32>(2u, 0u))), noisy(s, v.w, normals(s, p + vec2<u32>(3u, 0u))));
        }
    }
    return vec4<u32>(quantise(s, v.x), quantise(s, v.y), quantise(s, v.z), quantise(s, v.w));
}
