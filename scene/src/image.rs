//! A grey image in memory, shared by the renderer (which makes it), vision
//! (which reads it) and the loop, with no disk round trip in between.

use std::path::Path;

use crate::SceneError;

/// A grey image of `width` x `height` pixels, row-major from the top-left.
/// Values are on the scale `0..=max_value`: 255 for 8-bit images, 65535 for
/// 16-bit ones. Pixel (x, y) has its centre at (x, y) (OpenCV convention).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub max_value: u16,
    pub data: Vec<u16>,
}

impl GrayImage {
    pub fn new(width: u32, height: u32, max_value: u16) -> Self {
        Self { width, height, max_value, data: vec![0; width as usize * height as usize] }
    }

    pub fn bit_depth(&self) -> u32 {
        if self.max_value <= 255 {
            8
        } else {
            16
        }
    }

    pub fn get(&self, x: u32, y: u32) -> u16 {
        self.data[y as usize * self.width as usize + x as usize]
    }

    /// Value at (x, y) scaled to [0, 1].
    pub fn get_unit(&self, x: u32, y: u32) -> f64 {
        self.get(x, y) as f64 / self.max_value as f64
    }

    /// The image as 8 bits per pixel (16-bit values rounded down to 8).
    pub fn to_u8(&self) -> Vec<u8> {
        if self.max_value <= 255 {
            self.data.iter().map(|&v| v.min(255) as u8).collect()
        } else {
            let s = 255.0 / self.max_value as f64;
            self.data.iter().map(|&v| (v as f64 * s).round().min(255.0) as u8).collect()
        }
    }

    /// Reads a PNG: 8- or 16-bit grey, or RGB(A) converted to grey (alpha
    /// ignored). Errors name the file.
    pub fn load_png(path: &Path) -> Result<Self, SceneError> {
        let img = ::image::ImageReader::open(path)
            .map_err(|source| SceneError::Io { path: path.to_path_buf(), source })?
            .with_guessed_format()
            .map_err(|source| SceneError::Io { path: path.to_path_buf(), source })?
            .decode()
            .map_err(|e| SceneError::Parse { path: path.to_path_buf(), message: format!("cannot decode image: {e}") })?;
        use ::image::DynamicImage as D;
        let (w, h) = (img.width(), img.height());
        Ok(match img {
            D::ImageLuma8(b) => Self { width: w, height: h, max_value: 255, data: b.into_raw().into_iter().map(u16::from).collect() },
            D::ImageLuma16(b) => Self { width: w, height: h, max_value: 65535, data: b.into_raw() },
            other if matches!(other.color().bytes_per_pixel() / other.color().channel_count().max(1), 2) => {
                let g = other.into_luma16();
                Self { width: w, height: h, max_value: 65535, data: g.into_raw() }
            }
            other => {
                let g = other.into_luma8();
                Self { width: w, height: h, max_value: 255, data: g.into_raw().into_iter().map(u16::from).collect() }
            }
        })
    }

    /// Writes a grey PNG of the image's bit depth, atomically.
    pub fn save_png(&self, path: &Path) -> Result<(), SceneError> {
        let mut bytes = Vec::new();
        let enc_err = |e: ::image::ImageError| SceneError::Parse { path: path.to_path_buf(), message: format!("cannot encode PNG: {e}") };
        let encoder = ::image::codecs::png::PngEncoder::new(&mut bytes);
        use ::image::ImageEncoder;
        if self.bit_depth() == 8 {
            encoder.write_image(&self.to_u8(), self.width, self.height, ::image::ExtendedColorType::L8).map_err(enc_err)?;
        } else {
            // The encoder takes native-endian samples and writes PNG big-endian.
            let ne: Vec<u8> = self.data.iter().flat_map(|v| v.to_ne_bytes()).collect();
            encoder.write_image(&ne, self.width, self.height, ::image::ExtendedColorType::L16).map_err(enc_err)?;
        }
        crate::write_atomic(path, &bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_in_8_and_16_bits() {
        let dir = tempfile::tempdir().expect("tempdir");
        for max in [255u16, 65535] {
            let mut img = GrayImage::new(7, 5, max);
            for (i, v) in img.data.iter_mut().enumerate() {
                *v = ((i as u32 * 7919) % (max as u32 + 1)) as u16;
            }
            let p = dir.path().join(format!("t{max}.png"));
            img.save_png(&p).expect("save");
            assert_eq!(GrayImage::load_png(&p).expect("load"), img);
        }
    }

    #[test]
    fn corrupt_png_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("bad.png");
        std::fs::write(&p, b"\x89PNG\r\n\x1a\nnot really").expect("write");
        let e = GrayImage::load_png(&p).expect_err("must be refused").to_string();
        assert!(e.contains("bad.png"), "{e}");
    }
}
