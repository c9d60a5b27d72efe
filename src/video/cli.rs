//! `showtell video info` and `showtell video frames`.

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::folder::SIDECAR;
use super::h264::Matrix;
use super::select::Resize;
use super::source::{CorruptFrames, SourceOptions, VideoInfo, open};
use crate::util;

#[derive(clap::Args)]
pub struct VideoArgs {
    #[command(subcommand)]
    pub command: VideoCommand,
}

#[derive(clap::Subcommand)]
pub enum VideoCommand {
    /// Show the metadata of an MP4/MOV file or a folder of frames.
    Info(InfoArgs),
    /// Decode frames into a folder of images (written atomically, with a frames.json sidecar).
    Frames(FramesArgs),
}

/// How the input is read (shared by both commands).
#[derive(clap::Args)]
pub struct InputArgs {
    /// Source frames to read, as START..END (display order, END exclusive).
    #[arg(long, value_parser = parse_range)]
    pub range: Option<Range<usize>>,
    /// Keep frames as stored, ignoring the MP4 rotation matrix.
    #[arg(long)]
    pub no_rotate: bool,
    /// YUV matrix override (default: from the file, else BT.709 for HD, BT.601 for SD).
    #[arg(long, value_enum)]
    pub matrix: Option<Matrix>,
    /// Frame rate of a frame folder (default: its frames.json, else 30).
    #[arg(long)]
    pub input_fps: Option<f64>,
}

#[derive(clap::Args)]
pub struct InfoArgs {
    /// MP4/MOV file or folder of JPEG/PNG frames.
    pub path: PathBuf,
    /// Print JSON (with every timestamp and the file's SHA-256) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Subsample to this frame rate (shows which frames would be selected).
    #[arg(long)]
    pub fps: Option<f64>,
    #[command(flatten)]
    pub input: InputArgs,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ImageFormat {
    Jpg,
    Png,
}

#[derive(clap::Args)]
pub struct FramesArgs {
    /// MP4/MOV file or folder of JPEG/PNG frames.
    pub path: PathBuf,
    /// Output folder (replaced as a whole when complete).
    #[arg(long)]
    pub out: PathBuf,
    /// Subsample to this frame rate (first frame of each 1/F-second slot).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Shrink so the longer side is at most N pixels (aspect kept, never enlarged).
    #[arg(long, conflicts_with = "size")]
    pub max_side: Option<u32>,
    /// Resize to exactly WxH.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    #[arg(long, value_enum, default_value = "jpg")]
    pub format: ImageFormat,
    /// JPEG quality, 1-100.
    #[arg(long, default_value_t = 95, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub quality: u8,
    /// Leave out frames the decoder rejects instead of stopping.
    #[arg(long)]
    pub skip_corrupt: bool,
    #[command(flatten)]
    pub input: InputArgs,
}

fn parse_range(s: &str) -> Result<Range<usize>, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("expected START..END, got '{s}'"))?;
    let a: usize = a.trim().parse().map_err(|e| format!("start '{a}': {e}"))?;
    let b: usize = b.trim().parse().map_err(|e| format!("end '{b}': {e}"))?;
    Ok(a..b)
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, got '{s}'"))?;
    let w: u32 = w.trim().parse().map_err(|e| format!("width '{w}': {e}"))?;
    let h: u32 = h.trim().parse().map_err(|e| format!("height '{h}': {e}"))?;
    if w == 0 || h == 0 {
        return Err(format!("size must not be empty, got {w}x{h}"));
    }
    Ok((w, h))
}

fn source_options(input: &InputArgs, fps: Option<f64>, resize: Option<Resize>) -> SourceOptions {
    SourceOptions {
        fps,
        resize,
        range: input.range.clone(),
        apply_rotation: !input.no_rotate,
        matrix: input.matrix,
        folder_fps: input.input_fps,
        ..SourceOptions::default()
    }
}

pub fn run(args: VideoArgs) -> Result<()> {
    match args.command {
        VideoCommand::Info(a) => info(a),
        VideoCommand::Frames(a) => frames(a),
    }
}

fn sha256_of(path: &Path) -> Result<Option<String>> {
    if path.is_file() {
        Ok(Some(util::sha256_file(path)?))
    } else {
        Ok(None)
    }
}

fn info(a: InfoArgs) -> Result<()> {
    let source = open(&a.path, &source_options(&a.input, a.fps, None))?;
    let info = source.info();
    if a.json {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            #[serde(flatten)]
            info: &'a VideoInfo,
            sha256: Option<String>,
            showtell_version: &'static str,
        }
        let out = Out {
            info,
            sha256: sha256_of(&a.path)?,
            showtell_version: env!("CARGO_PKG_VERSION"),
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{}", table(info));
    }
    Ok(())
}

/// Human-readable summary of a source.
pub fn table(info: &VideoInfo) -> String {
    let mut rows: Vec<(&str, String)> = vec![
        ("path", info.path.display().to_string()),
        ("container", info.container.to_string()),
        ("codec", info.codec.clone()),
        ("size", format!("{}x{}", info.width, info.height)),
        (
            "rotation",
            format!(
                "{}° ({})",
                info.rotation,
                if info.rotation_applied {
                    "applied"
                } else if info.rotation == 0 {
                    "none"
                } else {
                    "not applied"
                }
            ),
        ),
        ("frames", info.frame_count.to_string()),
        ("fps", format!("{:.3}", info.fps)),
        ("duration", format!("{:.3} s", info.duration)),
    ];
    if let (Some(first), Some(last)) = (info.timestamps.first(), info.timestamps.last()) {
        rows.push(("timestamps", format!("{first:.3} s … {last:.3} s")));
    }
    if let Some(c) = &info.colour {
        rows.push(("colour", c.clone()));
    }
    let sel = &info.selected;
    let span = match (sel.first(), sel.last()) {
        (Some(a), Some(b)) => format!(" (frames {a}..={b})"),
        _ => String::new(),
    };
    rows.push((
        "selected",
        format!(
            "{} frames{span} at {}x{}",
            sel.len(),
            info.output_width,
            info.output_height
        ),
    ));
    rows.iter().map(|(k, v)| format!("{k:<11} {v}\n")).collect()
}

/// One frame as listed in the sidecar.
#[derive(serde::Serialize)]
struct FrameEntry {
    file: String,
    index: usize,
    timestamp: f64,
}

#[derive(serde::Serialize)]
struct Manifest<'a> {
    showtell_version: &'static str,
    source: &'a Path,
    source_sha256: Option<String>,
    source_info: SourceSummary<'a>,
    options: &'a SourceOptions,
    /// Frame rate of this folder: the target rate, or the source's when not subsampled.
    fps: f64,
    width: u32,
    height: u32,
    frames: Vec<FrameEntry>,
    /// Source frames left out because they could not be decoded.
    skipped: &'a [usize],
}

#[derive(serde::Serialize)]
struct SourceSummary<'a> {
    container: &'a str,
    codec: &'a str,
    width: u32,
    height: u32,
    rotation: u16,
    rotation_applied: bool,
    frame_count: usize,
    fps: f64,
    duration: f64,
    colour: &'a Option<String>,
}

fn frames(a: FramesArgs) -> Result<()> {
    let resize = match (a.max_side, a.size) {
        (Some(0), _) => bail!("--max-side must be at least 1"),
        (Some(m), _) => Some(Resize::MaxSide(m)),
        (None, Some((width, height))) => Some(Resize::Exact { width, height }),
        (None, None) => None,
    };
    let mut options = source_options(&a.input, a.fps, resize);
    if a.skip_corrupt {
        options.corrupt_frames = CorruptFrames::Skip;
    }
    let mut source = open(&a.path, &options)?;
    let staged = util::StagedDir::new(&a.out)?;
    let ext = match a.format {
        ImageFormat::Jpg => "jpg",
        ImageFormat::Png => "png",
    };
    let total = source.info().selected.len();
    let pb = util::progress(total as u64, "frames");
    let mut entries = Vec::with_capacity(total);
    for frame in source.by_ref() {
        let frame = frame?;
        let file = format!("{:05}.{ext}", frame.index);
        let path = staged.path().join(&file);
        write_image(&path, &frame.image, a.format, a.quality)?;
        entries.push(FrameEntry {
            file,
            index: frame.index,
            timestamp: frame.timestamp,
        });
        pb.inc(1);
    }
    pb.finish_and_clear();
    let info = source.info();
    let manifest = Manifest {
        showtell_version: env!("CARGO_PKG_VERSION"),
        source: &a.path,
        source_sha256: sha256_of(&a.path)?,
        source_info: SourceSummary {
            container: info.container,
            codec: &info.codec,
            width: info.width,
            height: info.height,
            rotation: info.rotation,
            rotation_applied: info.rotation_applied,
            frame_count: info.frame_count,
            fps: info.fps,
            duration: info.duration,
            colour: &info.colour,
        },
        options: &options,
        fps: a.fps.unwrap_or(info.fps),
        width: info.output_width,
        height: info.output_height,
        frames: entries,
        skipped: source.skipped(),
    };
    util::write_json(&staged.path().join(SIDECAR), &manifest)?;
    let n = manifest.frames.len();
    let skipped = manifest.skipped.len();
    let out = staged.commit()?;
    eprintln!(
        "wrote {n} frames ({}x{}) to {}{}",
        info.output_width,
        info.output_height,
        out.display(),
        if skipped > 0 {
            format!("; skipped {skipped} corrupt frames")
        } else {
            String::new()
        }
    );
    Ok(())
}

fn write_image(path: &Path, img: &image::RgbImage, format: ImageFormat, quality: u8) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    match format {
        ImageFormat::Jpg => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut w, quality)
            .encode_image(img)
            .with_context(|| format!("encoding {}", path.display()))?,
        ImageFormat::Png => img
            .write_to(&mut w, image::ImageFormat::Png)
            .with_context(|| format!("encoding {}", path.display()))?,
    }
    use std::io::Write;
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ranges_and_sizes() {
        assert_eq!(parse_range("10..20").unwrap(), 10..20);
        assert!(parse_range("10-20").unwrap_err().contains("START..END"));
        assert!(parse_range("a..2").unwrap_err().contains("start 'a'"));
        assert_eq!(parse_size("640x480").unwrap(), (640, 480));
        assert!(parse_size("640").unwrap_err().contains("WxH"));
        assert!(parse_size("0x480").unwrap_err().contains("empty"));
    }
}
