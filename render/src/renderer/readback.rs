//! Reading a frame back: the packed integer output (the direct path's
//! texture or the effects' interleaved row targets) copied to the mapped
//! buffer and unpacked into a [`GrayImage`], whole or only around the dots.

use jointfree_scene::GrayImage;

use super::Renderer;
use crate::dot_instances::DotGpu;
use crate::sensor::SensorKey;
use crate::RenderError;

/// Where a frame's packed integers are before the read-back: the output
/// texture (the pattern's direct path) or the effects' row targets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Packed {
    Texture,
    Rows,
}

/// The effects pass's colour attachments: attachment k holds rows
/// k, k + rows, k + 2 rows ... of the packed output (post8 / post4 in
/// effects.wgsl), so that copies with a stride of `rows` image rows
/// interleave them into the read-back buffer.
#[derive(Debug)]
pub(super) struct RowTargets {
    /// The fragment entry point that writes them.
    pub(super) entry: &'static str,
    pub(super) rows: u32,
    pub(super) textures: Vec<wgpu::Texture>,
    pub(super) views: Vec<wgpu::TextureView>,
}

impl RowTargets {
    pub(super) fn new(device: &wgpu::Device, format: wgpu::TextureFormat, entry: &'static str, rows: u32, packed_width: u32, height: u32) -> Self {
        let textures: Vec<wgpu::Texture> = (0..rows)
            .map(|_| {
                device.create_texture(&wgpu::TextureDescriptor {
                    label: Some("effect-rows"),
                    size: wgpu::Extent3d { width: packed_width, height: height.div_ceil(rows), depth_or_array_layers: 1 },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                    view_formats: &[],
                })
            })
            .collect();
        let views = textures.iter().map(|t| t.create_view(&Default::default())).collect();
        Self { entry, rows, textures, views }
    }
}

/// Bytes per row of a texture copy: padded to wgpu's 256-byte alignment.
pub(super) fn padded_row(width: u32, bytes_per_pixel: u32) -> u32 {
    (width * bytes_per_pixel).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT
}

/// Width of the packed targets: 4 pixels a texel.
pub(crate) fn packed_width(width: u32) -> u32 {
    width.div_ceil(4)
}

impl Renderer {
    /// Copies the integer output to the mapped buffer and reads it.
    pub(super) fn read_back(&mut self, mut encoder: wgpu::CommandEncoder, key: SensorKey, src: Packed) -> Result<GrayImage, RenderError> {
        let (w, h) = (self.camera.width, self.camera.height);
        let bpp = if key.sixteen { 2 } else { 1 };
        let pw = packed_width(w);
        let row = padded_row(pw, 4 * bpp);
        // The effects' attachment k holds image rows k, k + n, ...: copies
        // with a stride of n rows interleave them (n = 1: one whole texture).
        let (textures, n) = match src {
            Packed::Texture => (std::slice::from_ref(self.out(key)), 1),
            Packed::Rows => (self.rows(key).textures.as_slice(), self.rows(key).rows),
        };
        for (k, texture) in textures.iter().enumerate() {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo { texture, mip_level: 0, origin: wgpu::Origin3d::ZERO, aspect: wgpu::TextureAspect::All },
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.read_buf,
                    layout: wgpu::TexelCopyBufferLayout { offset: k as u64 * row as u64, bytes_per_row: Some(n * row), rows_per_image: None },
                },
                wgpu::Extent3d { width: pw, height: h.div_ceil(n), depth_or_array_layers: 1 },
            );
        }
        self.queue.submit([encoder.finish()]);
        let data = self.with_mapped(row as u64 * h as u64, |view| {
            let mut data = Vec::with_capacity(w as usize * h as usize);
            for line in view.chunks_exact(row as usize) {
                let line = &line[..(w * bpp) as usize];
                if key.sixteen {
                    data.extend(line.chunks_exact(2).map(|b| u16::from_ne_bytes([b[0], b[1]])));
                } else {
                    data.extend(line.iter().map(|&b| b as u16));
                }
            }
            data
        })?;
        Ok(GrayImage { width: w, height: h, max_value: key.max_value(), data })
    }

    /// Reads back only the packed texels around each dot's quad, over an
    /// image filled with the plate value the target was cleared to: the
    /// same image as [`Self::read_back`] of the whole frame, without the
    /// full-frame copy and conversion that were most of a clean frame's
    /// cost. Falls back to the whole frame when the quads are too large.
    pub(super) fn read_back_quads(&mut self, mut encoder: wgpu::CommandEncoder, key: SensorKey, instances: &[DotGpu], fill: u16) -> Result<GrayImage, RenderError> {
        let (w, h) = (self.camera.width, self.camera.height);
        let bpp = if key.sixteen { 2u32 } else { 1 };
        let pw = packed_width(w);
        // Texel rects [x0, x1) x [y0, y1), a texel beyond what the quad can
        // shade on every side (reading cleared texels is harmless).
        let rects: Vec<(u32, u32, u32, u32)> = instances
            .iter()
            .filter_map(|d| {
                let [x0, y0, x1, y1] = d.bbox.map(|v| v as f64);
                let tx0 = (((x0 + 0.5) / 4.0).floor() - 1.0).clamp(0.0, pw as f64) as u32;
                let tx1 = (((x1 + 0.5) / 4.0).ceil() + 1.0).clamp(0.0, pw as f64) as u32;
                let ty0 = (y0.floor() - 1.0).clamp(0.0, h as f64) as u32;
                let ty1 = (y1.ceil() + 2.0).clamp(0.0, h as f64) as u32;
                (tx1 > tx0 && ty1 > ty0).then_some((tx0, ty0, tx1, ty1))
            })
            .collect();
        let row_bytes = |r: &(u32, u32, u32, u32)| padded_row(r.2 - r.0, 4 * bpp);
        let total: u64 = rects.iter().map(|r| row_bytes(r) as u64 * (r.3 - r.1) as u64).sum();
        if total > self.read_buf.size() / 2 {
            return self.read_back(encoder, key, Packed::Texture);
        }
        let mut offsets = Vec::with_capacity(rects.len());
        let mut offset = 0u64;
        for r in &rects {
            let row = row_bytes(r);
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo { texture: self.out(key), mip_level: 0, origin: wgpu::Origin3d { x: r.0, y: r.1, z: 0 }, aspect: wgpu::TextureAspect::All },
                wgpu::TexelCopyBufferInfo { buffer: &self.read_buf, layout: wgpu::TexelCopyBufferLayout { offset, bytes_per_row: Some(row), rows_per_image: Some(r.3 - r.1) } },
                wgpu::Extent3d { width: r.2 - r.0, height: r.3 - r.1, depth_or_array_layers: 1 },
            );
            offsets.push(offset);
            offset += row as u64 * (r.3 - r.1) as u64;
        }
        self.queue.submit([encoder.finish()]);
        let mut data = vec![fill; w as usize * h as usize];
        if offset == 0 {
            return Ok(GrayImage { width: w, height: h, max_value: key.max_value(), data });
        }
        self.with_mapped(offset, |view| {
            for (r, &off) in rects.iter().zip(&offsets) {
                let row = row_bytes(r) as usize;
                // Pixels of the rect inside the image (the last texel may pass its edge).
                let (px0, px1) = ((r.0 * 4) as usize, ((r.2 * 4).min(w)) as usize);
                for (k, y) in (r.1..r.3).enumerate() {
                    let line = &view[off as usize + k * row..][..(px1 - px0) * bpp as usize];
                    let out = &mut data[y as usize * w as usize + px0..y as usize * w as usize + px1];
                    if key.sixteen {
                        for (o, b) in out.iter_mut().zip(line.chunks_exact(2)) {
                            *o = u16::from_ne_bytes([b[0], b[1]]);
                        }
                    } else {
                        for (o, &b) in out.iter_mut().zip(line) {
                            *o = b as u16;
                        }
                    }
                }
            }
        })?;
        Ok(GrayImage { width: w, height: h, max_value: key.max_value(), data })
    }

    /// Waits for the submitted work, maps the first `bytes` of the
    /// read-back buffer, hands them to `f` and unmaps.
    fn with_mapped<T>(&self, bytes: u64, f: impl FnOnce(&[u8]) -> T) -> Result<T, RenderError> {
        let slice = self.read_buf.slice(0..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        let err = |e: &dyn std::fmt::Display| RenderError::Readback { reason: e.to_string() };
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| err(&e))?;
        rx.recv().map_err(|e| err(&e))?.map_err(|e| err(&e))?;
        let out = {
            let view = slice.get_mapped_range().map_err(|e| err(&e))?;
            f(&view)
        };
        self.read_buf.unmap();
        Ok(out)
    }

    pub(super) fn out(&self, key: SensorKey) -> &wgpu::Texture {
        if key.sixteen {
            &self.out16
        } else {
            &self.out8
        }
    }

    pub(super) fn rows(&self, key: SensorKey) -> &RowTargets {
        if key.sixteen {
            &self.rows16
        } else {
            &self.rows8
        }
    }
}
