//! Camera sources for recorded images.

use std::path::{Path, PathBuf};

use jointfree_scene::GrayImage;

use crate::{CameraFrame, CameraSource, RigError};

/// An image-sequence folder: every `.png` in it, in file-name order, one
/// frame each, timestamped at the given frame period. Frames of another
/// size than the camera's, and files that do not decode, are errors that
/// name the file; the end of the folder is [`RigError::EndOfStream`].
#[derive(Debug, Clone)]
pub struct FolderSource {
    folder: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
    period: f64,
    size: (u32, u32),
}

impl FolderSource {
    /// The PNGs of `folder`, for a camera of `width` x `height` at `period` seconds a frame.
    pub fn open(folder: &Path, width: u32, height: u32, period: f64) -> Result<Self, RigError> {
        let name = folder.display().to_string();
        let entries = std::fs::read_dir(folder).map_err(|e| RigError::NoDevice { source_name: name.clone(), reason: e.to_string() })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(RigError::NoDevice { source_name: name, reason: "no .png images in the folder".into() });
        }
        if !(period.is_finite() && period > 0.0) {
            return Err(RigError::Unsupported(format!("{name}: frame period must be finite and > 0, got {period}")));
        }
        Ok(Self { folder: folder.to_path_buf(), files, next: 0, period, size: (width, height) })
    }

    /// How many frames the folder holds.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl CameraSource for FolderSource {
    fn capture(&mut self) -> Result<CameraFrame, RigError> {
        let Some(path) = self.files.get(self.next) else {
            return Err(RigError::EndOfStream { source_name: self.folder.display().to_string(), frames: self.next as u64 });
        };
        let index = self.next as u64;
        self.next += 1;
        let source_name = path.display().to_string();
        let image = GrayImage::load_png(path).map_err(|e| RigError::DroppedFrame { source_name: source_name.clone(), index, reason: e.to_string() })?;
        if (image.width, image.height) != self.size {
            return Err(RigError::WrongSize { source_name, index, width: image.width, height: image.height, expected_width: self.size.0, expected_height: self.size.1 });
        }
        Ok(CameraFrame { index, timestamp: index as f64 * self.period, image: Some(image), truth: None })
    }
}

/// OpenCV's `VideoCapture`: a camera device by index (`"0"`), a video file,
/// or a GStreamer pipeline (a string holding `!`), through Debian's OpenCV
/// videoio. Colour frames are read as grey. A file's frames are timestamped
/// by their index and the file's frame rate (or the given period), a
/// device's by the wall clock since the first frame. The end of a file is
/// [`RigError::EndOfStream`]; a device that gives no frame is
/// [`RigError::DroppedFrame`]; a frame of the wrong size is
/// [`RigError::WrongSize`]; each names the source.
pub struct VideoSource {
    capture: opencv::videoio::VideoCapture,
    name: String,
    live: bool,
    size: (u32, u32),
    period: f64,
    next: u64,
    started: Option<std::time::Instant>,
}

impl std::fmt::Debug for VideoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoSource").field("name", &self.name).field("size", &self.size).field("next", &self.next).finish_non_exhaustive()
    }
}

impl VideoSource {
    /// Opens `spec` for a camera of `width` x `height`; `period` (s) times
    /// a file's frames where the file gives no frame rate.
    pub fn open(spec: &str, width: u32, height: u32, period: f64) -> Result<Self, RigError> {
        use opencv::prelude::*;
        use opencv::videoio::{VideoCapture, CAP_ANY, CAP_GSTREAMER, CAP_PROP_FPS};
        let no_device = |reason: String| RigError::NoDevice { source_name: spec.to_string(), reason };
        let cv = |e: opencv::Error| no_device(e.to_string());
        let (capture, live) = if let Ok(index) = spec.parse::<i32>() {
            (VideoCapture::new(index, CAP_ANY).map_err(cv)?, true)
        } else if spec.contains('!') {
            (VideoCapture::from_file(spec, CAP_GSTREAMER).map_err(cv)?, true)
        } else {
            if !Path::new(spec).is_file() {
                return Err(no_device("no such video file".into()));
            }
            (VideoCapture::from_file(spec, CAP_ANY).map_err(cv)?, false)
        };
        if !capture.is_opened().map_err(cv)? {
            return Err(no_device(if live { "no such device, or it is busy".into() } else { "OpenCV cannot decode this file".into() }));
        }
        let fps = capture.get(CAP_PROP_FPS).unwrap_or(0.0);
        let period = if !live && fps.is_finite() && fps > 0.0 { 1.0 / fps } else { period };
        if !(period.is_finite() && period > 0.0) {
            return Err(RigError::Unsupported(format!("{spec}: frame period must be finite and > 0, got {period}")));
        }
        Ok(Self { capture, name: spec.to_string(), live, size: (width, height), period, next: 0, started: None })
    }

    /// The frame period used for timestamps, s.
    pub fn period(&self) -> f64 {
        self.period
    }
}

impl CameraSource for VideoSource {
    fn capture(&mut self) -> Result<CameraFrame, RigError> {
        use opencv::core::Mat;
        use opencv::prelude::*;
        let index = self.next;
        let dropped = |reason: String| RigError::DroppedFrame { source_name: self.name.clone(), index, reason };
        let mut frame = Mat::default();
        let got = self.capture.read(&mut frame).map_err(|e| dropped(e.to_string()))?;
        if !got || frame.empty() {
            return Err(if self.live { dropped("the device gave no frame".into()) } else { RigError::EndOfStream { source_name: self.name.clone(), frames: index } });
        }
        self.next += 1;
        let grey = match frame.channels() {
            1 => frame,
            3 | 4 => {
                let mut g = Mat::default();
                let code = if frame.channels() == 3 { opencv::imgproc::COLOR_BGR2GRAY } else { opencv::imgproc::COLOR_BGRA2GRAY };
                opencv::imgproc::cvt_color(&frame, &mut g, code, 0).map_err(|e| dropped(e.to_string()))?;
                g
            }
            c => return Err(dropped(format!("{c} channels, expected 1, 3 or 4"))),
        };
        let (w, h) = (grey.cols().max(0) as u32, grey.rows().max(0) as u32);
        if (w, h) != self.size {
            return Err(RigError::WrongSize { source_name: self.name.clone(), index, width: w, height: h, expected_width: self.size.0, expected_height: self.size.1 });
        }
        let max_value = match grey.depth() {
            opencv::core::CV_8U => 255u16,
            opencv::core::CV_16U => 65535,
            d => return Err(dropped(format!("pixel depth {d}, expected 8 or 16 bits"))),
        };
        let grey = if grey.is_continuous() { grey } else { grey.try_clone().map_err(|e| dropped(e.to_string()))? };
        let data: Vec<u16> = if max_value == 255 {
            grey.data_bytes().map_err(|e| dropped(e.to_string()))?.iter().map(|&v| v as u16).collect()
        } else {
            grey.data_typed::<u16>().map_err(|e| dropped(e.to_string()))?.to_vec()
        };
        let timestamp = if self.live {
            self.started.get_or_insert_with(std::time::Instant::now).elapsed().as_secs_f64()
        } else {
            index as f64 * self.period
        };
        Ok(CameraFrame { index, timestamp, image: Some(GrayImage { width: w, height: h, max_value, data }), truth: None })
    }
}
