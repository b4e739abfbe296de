// The sensor: vignetting, exposure, shot noise, saturation, read noise and
// quantisation of one pixel's irradiance (fraction of full scale). Shared
// by pattern.wgsl and effects.wgsl (the renderer prepends this file to
// theirs), so the plate pass, the dot quads and the full-frame pass give a
// pixel the same value. Noise is a counter-based hash of (seed, frame,
// pixel): every frame is reproducible and independent of the others.
// The switches are pipeline constants, so a disabled effect costs nothing.

override SHOT: bool = false;
override READ: bool = false;
override VIGNETTE: bool = false;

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
    // Full-well capacity, electrons at full scale.
    full_well: f32,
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

// `frag` is the fragment position (pixel centre + 0.5, wgpu convention).
fn sensor(irradiance: f32, frag: vec2<f32>) -> u32 {
    return sensor_with(sensor_params, irradiance, frag);
}

// sensor() with the parameters already loaded: a caller that loops over
// pixels loads them once (on lavapipe a uniform is reloaded after every
// storage write, which might alias it).
fn sensor_with(s: Sensor, irradiance: f32, frag: vec2<f32>) -> u32 {
    var v = irradiance * s.exposure;
    if (VIGNETTE) {
        let d = frag - vec2<f32>(0.5, 0.5) - s.center;
        v = v * (1.0 - s.vignetting * dot(d, d) * s.inv_corner2);
    }
    if (SHOT || READ) {
        let p = vec2<u32>(frag);
        // One hash round (32-bit multiplies are what costs on lavapipe):
        // two 16-bit uniforms, so the normals reach 4.7 sigma.
        let a = pcg((p.y * s.width + p.x) ^ s.key0) ^ s.key1;
        let u1 = (f32(a >> 16u) + 0.5) * (1.0 / 65536.0);
        let u2 = f32(a & 0xffffu) * (1.0 / 65536.0);
        // Box-Muller: two independent unit normals, rad * (cos, sin).
        let rad = sqrt(max(-2.0 * fast_ln(u1), 0.0));
        let cs = fast_cis(u2) * rad;
        if (SHOT) {
            // Poisson electrons, Gaussian at these counts.
            let e = max(v, 0.0) * s.full_well;
            v = (e + sqrt(e) * cs.x) / s.full_well;
        }
        // The well saturates before the read-out adds its noise.
        v = min(v, 1.0);
        if (READ) {
            v = v + s.read_sigma * cs.y;
        }
    }
    return u32(clamp(round(v * s.max_value), 0.0, s.max_value));
}
