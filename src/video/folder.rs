//! Frames stored as a folder of JPEG/PNG images.
//!
//! Files are taken in natural order (`2.jpg` before `10.jpg`). The frame rate comes from
//! [`SourceOptions::folder_fps`], else from a `frames.json` sidecar (written by
//! `showtell video frames`: `fps` and optionally one `timestamp` per frame), else
//! [`DEFAULT_FOLDER_FPS`]. EXIF orientation is not applied.

use std::path::{Path, PathBuf};

use super::error::{Result, VideoError};
use super::select::{Shaper, select_frames};
use super::source::{DEFAULT_FOLDER_FPS, SourceOptions, VideoInfo, VideoSource};
use crate::primitives::Frame;

/// Name of the sidecar file read next to the frames.
pub const SIDECAR: &str = "frames.json";

/// The parts of the sidecar a folder source reads; other fields are ignored.
#[derive(Debug, Default, serde::Deserialize)]
struct Sidecar {
    fps: Option<f64>,
    frames: Option<Vec<SidecarFrame>>,
}

#[derive(Debug, serde::Deserialize)]
struct SidecarFrame {
    file: String,
    timestamp: f64,
}

pub struct FolderSource {
    files: Vec<PathBuf>,
    info: VideoInfo,
    shaper: Shaper,
    /// Position in `info.selected` of the next frame to yield.
    next: usize,
    failed: bool,
}

fn is_frame(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
}

impl FolderSource {
    pub fn open(dir: &Path, options: &SourceOptions) -> Result<Self> {
        let io = |what: &'static str| {
            move |source| VideoError::Io {
                path: dir.to_path_buf(),
                what,
                source,
            }
        };
        let mut files = Vec::new();
        let mut other = 0usize;
        for entry in std::fs::read_dir(dir).map_err(io("cannot list the folder"))? {
            let path = entry.map_err(io("cannot list the folder"))?.path();
            if path.is_file() && is_frame(&path) {
                files.push(path);
            } else if path.file_name().and_then(|n| n.to_str()) != Some(SIDECAR) {
                other += 1;
            }
        }
        if files.is_empty() {
            return Err(VideoError::NoFrames {
                path: dir.to_path_buf(),
                other,
            });
        }
        files.sort_by(|a, b| natord::compare(&file_name(a), &file_name(b)));

        // Every frame must have one size; reading headers only keeps this cheap.
        let dims = |p: &Path| {
            image::image_dimensions(p).map_err(|source| VideoError::Image {
                path: p.to_path_buf(),
                source,
            })
        };
        let (width, height) = dims(&files[0])?;
        for f in &files[1..] {
            let d = dims(f)?;
            if d != (width, height) {
                return Err(VideoError::MixedSizes {
                    path: dir.to_path_buf(),
                    first: file_name(&files[0]),
                    first_size: (width, height),
                    other: file_name(f),
                    other_size: d,
                });
            }
        }

        let sidecar = read_sidecar(dir)?;
        let fps = options
            .folder_fps
            .or(sidecar.fps)
            .unwrap_or(DEFAULT_FOLDER_FPS);
        if !(fps.is_finite() && fps > 0.0) {
            return Err(VideoError::Options {
                path: dir.to_path_buf(),
                detail: format!("frame rate must be a positive number, got {fps}"),
            });
        }
        let timestamps = match (&sidecar.frames, options.folder_fps) {
            (Some(frames), None) => sidecar_timestamps(dir, frames, &files)?,
            _ => (0..files.len()).map(|i| i as f64 / fps).collect(),
        };
        let selected =
            select_frames(&timestamps, options.range.clone(), options.fps).map_err(|detail| {
                VideoError::Options {
                    path: dir.to_path_buf(),
                    detail,
                }
            })?;
        let (output_width, output_height) =
            Shaper::output_size(width, height, None, options.resize);
        let codec = if files.iter().all(|f| has_ext(f, "png")) {
            "PNG frames"
        } else if files.iter().any(|f| has_ext(f, "png")) {
            "JPEG/PNG frames"
        } else {
            "JPEG frames"
        };
        let duration = timestamps.last().map_or(0.0, |t| t + 1.0 / fps);
        let info = VideoInfo {
            path: dir.to_path_buf(),
            container: "folder",
            codec: codec.into(),
            width,
            height,
            rotation: 0,
            rotation_applied: false,
            frame_count: files.len(),
            fps,
            duration,
            timestamps,
            selected,
            output_width,
            output_height,
            colour: None,
        };
        Ok(Self {
            shaper: Shaper::new(width, height, None, options.resize),
            files,
            info,
            next: 0,
            failed: false,
        })
    }

    /// The image files in frame order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn has_ext(p: &Path, ext: &str) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

fn read_sidecar(dir: &Path) -> Result<Sidecar> {
    let path = dir.join(SIDECAR);
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Sidecar::default()),
        Err(source) => {
            return Err(VideoError::Io {
                path,
                what: "cannot read the sidecar",
                source,
            });
        }
    };
    serde_json::from_slice(&bytes).map_err(|e| VideoError::Sidecar {
        path,
        detail: format!("not a valid sidecar (expected {{\"fps\": number, \"frames\": [{{\"file\", \"timestamp\"}}]}}): {e}"),
    })
}

/// Per-frame timestamps from the sidecar, which must list exactly the folder's frames in order.
fn sidecar_timestamps(dir: &Path, frames: &[SidecarFrame], files: &[PathBuf]) -> Result<Vec<f64>> {
    let bad = |detail: String| VideoError::Sidecar {
        path: dir.join(SIDECAR),
        detail,
    };
    if frames.len() != files.len() {
        return Err(bad(format!(
            "lists {} frames but the folder holds {} images",
            frames.len(),
            files.len()
        )));
    }
    let mut out = Vec::with_capacity(frames.len());
    for (i, (f, path)) in frames.iter().zip(files).enumerate() {
        if f.file != file_name(path) {
            return Err(bad(format!(
                "frame {i} is '{}' in the sidecar but '{}' in the folder",
                f.file,
                file_name(path)
            )));
        }
        if !f.timestamp.is_finite() || out.last().is_some_and(|&t| f.timestamp <= t) {
            return Err(bad(format!(
                "timestamp {} of frame {i} ('{}') does not increase",
                f.timestamp, f.file
            )));
        }
        out.push(f.timestamp);
    }
    Ok(out)
}

impl Iterator for FolderSource {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let &k = self.info.selected.get(self.next)?;
        self.next += 1;
        let path = &self.files[k];
        let frame = image::open(path)
            .map_err(|source| VideoError::Image {
                path: path.clone(),
                source,
            })
            .and_then(|img| {
                let img = img.into_rgb8();
                if img.dimensions() != (self.info.width, self.info.height) {
                    return Err(VideoError::MixedSizes {
                        path: path.parent().unwrap_or(path).to_path_buf(),
                        first: file_name(&self.files[0]),
                        first_size: (self.info.width, self.info.height),
                        other: file_name(path),
                        other_size: img.dimensions(),
                    });
                }
                self.shaper
                    .shape(img)
                    .map_err(|detail| VideoError::Options {
                        path: path.clone(),
                        detail,
                    })
            })
            .map(|img| Frame::new(k, self.info.timestamps[k], img));
        if frame.is_err() {
            self.failed = true;
        }
        Some(frame)
    }
}

impl VideoSource for FolderSource {
    fn info(&self) -> &VideoInfo {
        &self.info
    }

    fn skipped(&self) -> &[usize] {
        &[]
    }
}
