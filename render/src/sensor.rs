//! The sensor's CPU side: which specialised pipelines a frame needs
//! ([`SensorKey`]), sensor.wgsl's uniform, the blur's weights, and the
//! plate's exact output value.

use jointfree_scene::scenario::{blur_radius, ImageSpec};
use jointfree_scene::Camera;

/// The sensor switches and output depth a pipeline is specialised for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) struct SensorKey {
    pub(crate) sixteen: bool,
    pub(crate) shot: bool,
    pub(crate) read: bool,
    pub(crate) vignette: bool,
    /// One Box-Muller for two pixels (sensor.wgsl's PAIRED).
    pub(crate) paired: bool,
    pub(crate) radius: u32,
}

/// The largest unit normal sensor.wgsl draws: sqrt(−2 ln u) for its
/// smallest 16-bit uniform, u = 2^−17 (4.8535), rounded up.
const MAX_NORMAL: f64 = 4.86;

impl SensorKey {
    /// `peak`: the frame's brightest irradiance before the sensor (fraction
    /// of full scale; the blur averages and vignetting darkens, so no pixel
    /// exceeds it after exposure times `peak`).
    pub(crate) fn of(image: &ImageSpec, peak: f64) -> Self {
        let shot = image.full_well > 0.0;
        let read = image.read_noise > 0.0;
        // With both noises, the read noise may join the shot noise in one
        // normal only where the well never fills before the read-out: the
        // brightest pixel stays below full scale by more than its largest
        // shot-noise draw.
        let bright = image.exposure * peak;
        let no_clip = !(shot && read) || bright + MAX_NORMAL * (bright / image.full_well).sqrt() < 1.0;
        Self {
            sixteen: image.bit_depth == 16,
            shot,
            read,
            vignette: image.vignetting > 0.0,
            paired: (shot || read) && no_clip,
            radius: blur_radius(image.blur_sigma),
        }
    }

    /// sensor.wgsl's switches, as pipeline constants.
    pub(crate) fn constants(&self) -> Vec<(&'static str, f64)> {
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        vec![("SHOT", flag(self.shot)), ("READ", flag(self.read)), ("VIGNETTE", flag(self.vignette)), ("PAIRED", flag(self.paired))]
    }

    pub(crate) fn format(&self) -> wgpu::TextureFormat {
        if self.sixteen {
            wgpu::TextureFormat::Rgba16Uint
        } else {
            wgpu::TextureFormat::Rgba8Uint
        }
    }

    pub(crate) fn max_value(&self) -> u16 {
        if self.sixteen {
            65535
        } else {
            255
        }
    }
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct SensorGpu {
    size_keys: [u32; 4],
    center: [f32; 2],
    inv_corner2: f32,
    vignetting: f32,
    exposure: f32,
    inv_full_well: f32,
    read_sigma: f32,
    max_value: f32,
    plate: f32,
    pad: [f32; 3],
}

impl SensorGpu {
    /// sensor.wgsl's uniform for one frame of `c`: the noise key from the
    /// seed and the frame index, vignetting about the principal point.
    pub(crate) fn new(c: &Camera, image: &ImageSpec, key: SensorKey, plate: f64, frame_index: u64) -> Self {
        let (w, h) = (c.width, c.height);
        let noise_key = splitmix(splitmix(image.seed) ^ frame_index.wrapping_mul(0xD1B5_4A32_D192_ED03));
        SensorGpu {
            size_keys: [w, h, noise_key as u32, (noise_key >> 32) as u32],
            center: [c.cx as f32, c.cy as f32],
            inv_corner2: (1.0 / c.farthest_corner2()) as f32,
            vignetting: image.vignetting as f32,
            exposure: image.exposure as f32,
            inv_full_well: if image.full_well > 0.0 { (1.0 / image.full_well) as f32 } else { 0.0 },
            read_sigma: (image.read_noise / 255.0) as f32,
            max_value: key.max_value() as f32,
            plate: plate as f32,
            pad: [0.0; 3],
        }
    }
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The blur's normalised Gaussian weights ([`jointfree_scene::scenario::blur_taps`]), as the shader takes them.
pub(crate) fn blur_weights(sigma: f64) -> Vec<f32> {
    jointfree_scene::scenario::blur_taps(sigma).iter().map(|&v| v as f32).collect()
}

/// The plate's output value without noise or vignetting, exactly as the
/// shader computes it (f32, round half to even).
pub(crate) fn plate_value(plate: f64, image: &ImageSpec, max_value: u16) -> u32 {
    let v = plate as f32 * image.exposure as f32;
    (v * max_value as f32).round_ties_even().clamp(0.0, max_value as f32) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mutation: `MAX_NORMAL` for a whole 16-bit step, u = 2^−16 (4.71), is
    /// below the largest radius 4.8546: fails.
    #[test]
    fn max_normal_bounds_the_largest_box_muller_radius() {
        // sensor.wgsl's smallest u1 is half a step of 16 bits.
        let largest = (-2.0 * (0.5f64 / 65536.0).ln()).sqrt();
        assert!(largest <= MAX_NORMAL && MAX_NORMAL - largest < 0.01, "largest radius {largest}");
    }

    /// Mutation: the exposure dropped from the brightest pixel (`bright = peak`
    /// in `SensorKey::of`) pairs the normals at exposure 1.2: fails.
    #[test]
    fn normals_pair_only_where_the_well_cannot_fill_before_the_read_out() {
        let both = ImageSpec { read_noise: 2.0, full_well: 20000.0, ..ImageSpec::default() };
        // 0.85 + 4.86 sqrt(0.85 / 20000) = 0.882; the bound is at 0.96622.
        assert!(SensorKey::of(&both, 0.85).paired);
        // At full scale the shot noise fills the well half the time.
        assert!(!SensorKey::of(&both, 1.0).paired);
        // The bound sits where the largest draw reaches full scale.
        let edge = |v: f64| v + MAX_NORMAL * (v / both.full_well).sqrt();
        let (below, above) = (0.9660, 0.9665);
        assert!(edge(below) < 1.0 && edge(above) > 1.0);
        assert!(SensorKey::of(&both, below).paired && !SensorKey::of(&both, above).paired);
        // Exposure scales the brightest pixel.
        assert!(!SensorKey::of(&ImageSpec { exposure: 1.2, ..both.clone() }, 0.85).paired);
        // One noise alone always pairs; no noise needs no normals.
        assert!(SensorKey::of(&ImageSpec { full_well: 0.0, ..both.clone() }, 1.0).paired);
        assert!(SensorKey::of(&ImageSpec { read_noise: 0.0, ..both.clone() }, 1.0).paired);
        assert!(!SensorKey::of(&ImageSpec::default(), 0.85).paired);
    }
}
