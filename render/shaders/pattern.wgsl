// requires: sensor.wgsl
// Dots of the planar pattern, one instanced quad per dot covering its
// projected footprint. Each fragment gets the exact area coverage of the
// projected disc over its pixel: pixels far from the edge are classified
// whole (coverage 0 or 1); pixels the edge crosses are split into SUB x SUB
// cells, each traced exactly (ray -> lens undistortion -> pattern plane) and
// covered by the half-plane of the edge there (exact for a straight edge;
// the error left is the edge's curvature inside one cell).
//
// Pixel convention: OpenCV, (0,0) is the centre of the top-left pixel; the
// fragment position is at +0.5, so pixel = position.xy - 0.5.

// Cells per pixel side in edge pixels (a loop bound: a pipeline constant).
override SUB: u32 = 4u;
// Newton iterations of the lens undistortion; 0: the camera has no distortion.
override NEWTON: u32 = 0u;
// true: the quads are drawn into the packed output (4 pixels a fragment).
override PACKED: bool = false;
// true: additive blending onto the plate (clear colour); false: the
// fragment writes plate + delta * coverage itself (adapters without
// blendable 32-bit float targets).
override BLEND: bool = true;

struct Frame {
    // 2 / width, 2 / height: pixel -> NDC.
    ndc_scale: vec2<f32>,
    // 1 / fx, 1 / fy: pixel offset -> normalised distorted offset.
    inv_f: vec2<f32>,
    // k1, k2, p1, p2
    dist: vec4<f32>,
    // k3, depth A, depth B (z_ndc = A - B / Z), depth bias
    dist2: vec4<f32>,
    // plate level, 2 / packed width, unused x2
    misc: vec4<f32>,
};

struct DotGpu {
    // Rows of H: (w, 1) -> homogeneous dot-local coordinates (unit disc);
    // its third row gives 1 / Z of the pattern plane along the ray.
    h0: vec4<f32>,
    h1: vec4<f32>,
    h2: vec4<f32>,
    // Footprint: x0, y0, x1, y1 (pixel edges, OpenCV pixels).
    bbox: vec4<f32>,
    // Integer reference pixel (exact in f32) and the normalised distorted
    // coordinates of that pixel.
    refs: vec4<f32>,
    // Normalised ideal coordinates of the reference pixel, dot_level -
    // plate_level, unused.
    nref: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<storage, read> dots: array<DotGpu>;

// The dot's data rides along as flat varyings: on lavapipe a fragment's
// storage-buffer load is a per-lane gather (it cannot know that every
// fragment of the quad reads the same dot), a flat input is a broadcast.
struct VOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) @interpolate(flat) h0: vec4<f32>,
    @location(1) @interpolate(flat) h1: vec4<f32>,
    @location(2) @interpolate(flat) h2: vec4<f32>,
    @location(3) @interpolate(flat) refs: vec4<f32>,
    @location(4) @interpolate(flat) nref: vec4<f32>,
};

fn dot_of(in: VOut) -> DotGpu {
    var d: DotGpu;
    d.h0 = in.h0;
    d.h1 = in.h1;
    d.h2 = in.h2;
    d.refs = in.refs;
    d.nref = in.nref;
    return d;
}

@vertex
fn vs_main(@builtin(vertex_index) vi: u32, @builtin(instance_index) ii: u32) -> VOut {
    let d = dots[ii];
    let corner = vec2<f32>(f32(vi & 1u), f32((vi >> 1u) & 1u));
    let px = mix(d.bbox.xy, d.bbox.zw, corner);
    // OpenCV pixel -> framebuffer (+0.5) -> NDC (y up).
    var fb = px + vec2<f32>(0.5, 0.5);
    var sx = frame.ndc_scale.x;
    if (PACKED) {
        // Whole packed fragments around the footprint.
        fb.x = select(floor(fb.x / 4.0), ceil(fb.x / 4.0), corner.x > 0.5);
        sx = frame.misc.y;
    }
    var out: VOut;
    out.pos = vec4<f32>(fb.x * sx - 1.0, 1.0 - fb.y * frame.ndc_scale.y, 0.0, 1.0);
    out.h0 = d.h0;
    out.h1 = d.h1;
    out.h2 = d.h2;
    out.refs = d.refs;
    out.nref = d.nref;
    return out;
}

// Brown-Conrady distortion of normalised ideal coordinates and its Jacobian
// (columns d/dx, d/dy).
fn distort(n: vec2<f32>) -> vec2<f32> {
    let k1 = frame.dist.x; let k2 = frame.dist.y; let p1 = frame.dist.z; let p2 = frame.dist.w; let k3 = frame.dist2.x;
    let x = n.x; let y = n.y;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    return vec2<f32>(x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                     y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y);
}

fn distort_jacobian(n: vec2<f32>) -> mat2x2<f32> {
    let k1 = frame.dist.x; let k2 = frame.dist.y; let p1 = frame.dist.z; let p2 = frame.dist.w; let k3 = frame.dist2.x;
    let x = n.x; let y = n.y;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
    let j00 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
    let j01 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
    let j11 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
    // mat2x2 is column-major: first column is d/dx.
    return mat2x2<f32>(vec2<f32>(j00, j01), vec2<f32>(j01, j11));
}

fn undistort(d: vec2<f32>) -> vec2<f32> {
    var n = d;
    for (var i = 0u; i < NEWTON; i = i + 1u) {
        let e = distort(n) - d;
        let j = distort_jacobian(n);
        let det = j[0].x * j[1].y - j[1].x * j[0].y;
        n = n - vec2<f32>(j[1].y * e.x - j[1].x * e.y, -j[0].y * e.x + j[0].x * e.y) / det;
    }
    return n;
}

// w: the homography's input for a pixel offset q from the reference pixel.
fn w_of(q: vec2<f32>, d: DotGpu) -> vec2<f32> {
    if (NEWTON == 0u) {
        return q;
    }
    return undistort(d.refs.zw + q * frame.inv_f) - d.nref.xy;
}

fn homog(w: vec2<f32>, d: DotGpu) -> vec3<f32> {
    let m = vec3<f32>(w, 1.0);
    return vec3<f32>(dot(d.h0.xyz, m), dot(d.h1.xyz, m), dot(d.h2.xyz, m));
}

// Area of the unit square (centred) on the side n.p < t of a line with unit
// normal (a, b) = (|nx|, |ny|): the CDF of a*U1 + b*U2, U uniform on
// [-1/2, 1/2] (a trapezoidal distribution).
fn half_plane_cover(t: f32, na: f32, nb: f32) -> f32 {
    let a = max(na, nb);
    let b = min(na, nb);
    let u = t + 0.5 * (a + b);
    if (u <= 0.0) { return 0.0; }
    if (u >= a + b) { return 1.0; }
    if (b < 1e-6) { return clamp(u / a, 0.0, 1.0); }
    if (u <= b) { return u * u / (2.0 * a * b); }
    if (u <= a) { return (u - 0.5 * b) / a; }
    let v = a + b - u;
    return 1.0 - v * v / (2.0 * a * b);
}

struct Cover {
    value: f32,
    inv_z: f32,
};

// Where a pixel sits against dot `d`'s edge: z of the homography (<= 0:
// behind the camera), the pixel offset q0, the Jacobian jp of the disc
// coordinates by the pixel, and s, the first-order signed distance to the
// edge in pixels (negative inside). Shared by coverage() and edge_pixel(),
// so that their classifications are the same by construction.
struct EdgeFrame {
    z: f32,
    q0: vec2<f32>,
    jp: mat2x2<f32>,
    s: f32,
};

fn edge_frame(pos: vec2<f32>, d: DotGpu) -> EdgeFrame {
    var e: EdgeFrame;
    e.q0 = pos - vec2<f32>(0.5, 0.5) - d.refs.xy;
    let w0 = w_of(e.q0, d);
    let h = homog(w0, d);
    e.z = h.z;
    if (h.z <= 0.0) {
        return e;
    }
    let p = h.xy / h.z;
    // dp/dw of the homography, then dw/dq through the lens.
    let a0 = (d.h0.xy - p.x * d.h2.xy) / h.z;
    let a1 = (d.h1.xy - p.y * d.h2.xy) / h.z;
    var jp = transpose(mat2x2<f32>(a0, a1)); // columns: dp/dw.x, dp/dw.y
    if (NEWTON > 0u) {
        let jd = distort_jacobian(d.nref.xy + w0);
        let det = jd[0].x * jd[1].y - jd[1].x * jd[0].y;
        let inv = mat2x2<f32>(vec2<f32>(jd[1].y, -jd[0].y), vec2<f32>(-jd[1].x, jd[0].x)) * (1.0 / det);
        jp = jp * inv * mat2x2<f32>(vec2<f32>(frame.inv_f.x, 0.0), vec2<f32>(0.0, frame.inv_f.y));
    }
    e.jp = jp;
    let r = length(p);
    let dir = select(vec2<f32>(1.0, 0.0), p / r, r > 1e-12);
    // Gradient of g = |p| - 1 with respect to the pixel: J^T dir.
    let grad = transpose(jp) * dir;
    e.s = (r - 1.0) / length(grad);
    return e;
}

// Coverage of this fragment's pixel by dot `id`; value < 0: nothing here.
fn coverage(pos: vec2<f32>, d: DotGpu) -> Cover {
    var res: Cover;
    res.value = -1.0;
    let e = edge_frame(pos, d);
    res.inv_z = e.z;
    if (e.z <= 0.0) {
        return res;
    }
    if (e.s > 0.75) {
        return res;
    }
    if (e.s < -0.75) {
        res.value = 1.0;
        return res;
    }
    let q0 = e.q0;
    let jp = e.jp;
    let inv_sub = 1.0 / f32(SUB);
    var acc = 0.0;
    for (var j = 0u; j < SUB; j = j + 1u) {
        for (var i = 0u; i < SUB; i = i + 1u) {
            let o = (vec2<f32>(f32(i), f32(j)) + vec2<f32>(0.5, 0.5)) * inv_sub - vec2<f32>(0.5, 0.5);
            let hs = homog(w_of(q0 + o, d), d);
            let ps = hs.xy / hs.z;
            let rs = length(ps);
            let g = transpose(jp) * select(vec2<f32>(1.0, 0.0), ps / rs, rs > 1e-12);
            let gl = length(g);
            // Signed distance in cell units, negative inside the disc.
            let t = (rs - 1.0) / gl * f32(SUB);
            acc = acc + half_plane_cover(-t, abs(g.x) / gl, abs(g.y) / gl);
        }
    }
    res.value = acc * inv_sub * inv_sub;
    return res;
}

// coverage() without the cells: 0 or 1 for a pixel wholly out or in, -1
// for one the edge crosses (exactly coverage()'s classification).
fn edge_pixel(pos: vec2<f32>, d: DotGpu) -> f32 {
    let e = edge_frame(pos, d);
    if (e.z <= 0.0 || e.s > 0.75) {
        return 0.0;
    }
    if (e.s < -0.75) {
        return 1.0;
    }
    return -1.0;
}

fn level(c: f32, d: DotGpu) -> f32 {
    let delta = d.nref.z;
    if (BLEND) {
        return delta * c;
    }
    return frame.misc.x + delta * c;
}


// Fast path: straight into the packed integer output over the plate pass,
// through the sensor, 4 pixels a fragment (dot footprints must not share a
// packed fragment: the renderer checks).
@fragment
fn fs_direct(in: VOut) -> @location(0) vec4<u32> {
    let d = dot_of(in);
    var c = vec4<f32>(0.0);
    // Pixels whole in or out first; then only the edge pixels, one after
    // another: a SIMD lane runs as many cell loops as it has edge pixels
    // (not one per pixel index that any lane needs).
    var edges = 0u;
    for (var k = 0u; k < 4u; k = k + 1u) {
        let e = edge_pixel(vec2<f32>(floor(in.pos.x) * 4.0 + f32(k) + 0.5, in.pos.y), d);
        if (e < 0.0) {
            edges = edges | (1u << k);
        } else {
            c[k] = e;
        }
    }
    while (edges != 0u) {
        let k = countTrailingZeros(edges);
        edges = edges & (edges - 1u);
        let v = max(coverage(vec2<f32>(floor(in.pos.x) * 4.0 + f32(k) + 0.5, in.pos.y), d).value, 0.0);
        c = select(c, vec4<f32>(v), vec4<u32>(0u, 1u, 2u, 3u) == vec4<u32>(k));
    }
    if (all(c <= vec4<f32>(0.0))) {
        discard;
    }
    let v = frame.misc.x + d.nref.z * c;
    let x0 = floor(in.pos.x) * 4.0 + 0.5;
    return sensor4(sensor_params, v, vec2<f32>(x0, in.pos.y));
}

@fragment
fn fs_main(in: VOut) -> @location(0) vec4<f32> {
    let d = dot_of(in);
    let c = coverage(in.pos.xy, d);
    if (c.value <= 0.0) {
        discard;
    }
    return vec4<f32>(level(c.value, d), 0.0, 0.0, 1.0);
}

struct DepthOut {
    @location(0) color: vec4<f32>,
    @builtin(frag_depth) depth: f32,
};

// With the rest of the scene: the dot lies on the plate, so its depth is the
// plate's along this pixel's ray, pulled forward by a small bias to win the
// depth test against the plate itself but not against a leg.
@fragment
fn fs_depth(in: VOut) -> DepthOut {
    let d = dot_of(in);
    let c = coverage(in.pos.xy, d);
    if (c.value <= 0.0) {
        discard;
    }
    var out: DepthOut;
    out.color = vec4<f32>(level(c.value, d), 0.0, 0.0, 1.0);
    out.depth = clamp(frame.dist2.y - frame.dist2.z * c.inv_z - frame.dist2.w, 0.0, 1.0);
    return out;
}
