//! MP4/MOV demuxing: pick the H.264 video track, build its sample table, hand out access units
//! in Annex-B form.
//!
//! The `mp4` crate parses the box tree; we build the sample table ourselves from its `stbl`
//! boxes, once, with checked arithmetic. Its own per-sample lookup re-walks the tables for every
//! sample (quadratic over a video) and panics on malformed tables (`samples_per_chunk` = 0
//! divides by zero, a short `stts` hits an `unwrap`), which a file from the wild must not do.

use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use super::boxes::{self, ColourBox, TrackSummary};
use super::error::{Result, VideoError};

/// Display rotation from the track header matrix, in degrees clockwise.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum Rotation {
    #[default]
    R0,
    R90,
    R180,
    R270,
}

impl Rotation {
    pub fn degrees(self) -> u16 {
        match self {
            Rotation::R0 => 0,
            Rotation::R90 => 90,
            Rotation::R180 => 180,
            Rotation::R270 => 270,
        }
    }

    /// Read the rotation from a `tkhd` matrix; `None` for a matrix that is not a pure rotation
    /// by a multiple of 90° (mirroring, shear, scale).
    ///
    /// The matrix maps `(x, y)` to `(a·x + c·y, b·x + d·y)` (16.16 fixed point); with y pointing
    /// down, `a=0 b=1 c=−1 d=0` turns the x axis downwards: a 90° clockwise turn, which is what
    /// phones write for portrait video (and what ffmpeg reports as `rotate: 90`).
    pub fn from_matrix(a: i32, b: i32, c: i32, d: i32) -> Option<Rotation> {
        const ONE: i32 = 1 << 16;
        match (a, b, c, d) {
            (ONE, 0, 0, ONE) => Some(Rotation::R0),
            (0, ONE, x, 0) if x == -ONE => Some(Rotation::R90),
            (x, 0, 0, y) if x == -ONE && y == -ONE => Some(Rotation::R180),
            (0, x, ONE, 0) if x == -ONE => Some(Rotation::R270),
            _ => None,
        }
    }

    /// Whether width and height swap when the rotation is applied.
    pub fn swaps_axes(self) -> bool {
        matches!(self, Rotation::R90 | Rotation::R270)
    }
}

/// One coded picture of the video track.
#[derive(Clone, Copy, Debug)]
pub struct Sample {
    pub offset: u64,
    pub size: u32,
    /// Presentation time in track timescale units.
    pub pts: i64,
    /// Listed in `stss` (or every sample when there is no `stss`).
    pub sync: bool,
}

/// The selected video track: everything needed to decode it and to time its frames.
#[derive(Clone, Debug)]
pub struct VideoTrack {
    pub track_id: u32,
    pub timescale: u32,
    pub width: u32,
    pub height: u32,
    pub rotation: Rotation,
    /// Human-readable codec, e.g. "H.264 High L3.1 (avc1)".
    pub codec: String,
    pub profile_idc: u8,
    pub colour: Option<ColourBox>,
    nal_length_size: usize,
    /// SPS and PPS from `avcC`, already in Annex-B form.
    parameter_sets: Vec<u8>,
    /// In decode (file) order.
    pub samples: Vec<Sample>,
    /// `display[k]` is the decode index of the k-th frame in presentation order.
    pub display: Vec<usize>,
    /// `rank[s]` is the presentation index of decode-order sample `s`.
    pub rank: Vec<usize>,
    /// Presentation time of each frame in display order, seconds from the first frame.
    pub timestamps: Vec<f64>,
    pub duration: f64,
    pub fps: f64,
}

/// Reads access units of the H.264 track of an MP4/MOV file.
pub struct Mp4Demuxer<R> {
    reader: R,
    path: PathBuf,
    file_len: u64,
    pub track: VideoTrack,
    raw: Vec<u8>,
}

/// The first bytes of a start code, as Annex-B wants before every NAL unit.
const START_CODE: [u8; 4] = [0, 0, 0, 1];

impl<R: Read + Seek> Mp4Demuxer<R> {
    /// Parse the file's index and select its H.264 video track. `name` is used in messages.
    pub fn new(mut reader: R, file_len: u64, name: &Path) -> Result<Self> {
        let path = name.to_path_buf();
        let io = |what: &'static str| {
            let path = path.clone();
            move |source| VideoError::Io { path, what, source }
        };
        let top =
            boxes::scan_top_level(&mut reader, file_len).map_err(io("reading box headers"))?;
        if !top.looks_like_mp4() {
            let mut head = [0u8; 12];
            reader.seek(SeekFrom::Start(0)).map_err(io("seeking"))?;
            let n = read_up_to(&mut reader, &mut head).map_err(io("reading"))?;
            return Err(VideoError::NotMp4 {
                path,
                detail: format!(
                    "it does not start with an MP4 box (first bytes: {})",
                    hex_preview(&head[..n])
                ),
            });
        }
        if let Some((fourcc, start, size)) = top.overrun {
            if size < 8 {
                return Err(VideoError::Corrupt {
                    path,
                    detail: format!(
                        "top-level box '{}' at offset {start} declares an impossible size of {size} bytes",
                        boxes::fourcc_str(&fourcc)
                    ),
                });
            }
            let is_mdat = &fourcc == b"mdat";
            if top.moov.is_none() || !is_mdat {
                return Err(VideoError::Truncated {
                    path,
                    detail: format!(
                        "box '{}' at offset {start} declares {size} bytes but the file ends after {file_len} bytes{}",
                        boxes::fourcc_str(&fourcc),
                        if top.moov.is_none() {
                            " (and no 'moov' index was found before it: the recording was not finalised or the file was cut)"
                        } else {
                            ""
                        }
                    ),
                });
            }
            // A cut `mdat` behind a complete index: the sample table check below names the
            // first missing frame, which is more useful than the box size.
        }
        let Some((moov_at, moov_len)) = top.moov else {
            return Err(VideoError::Truncated {
                path,
                detail: format!(
                    "no 'moov' box (the index of the file) among the top-level boxes [{}]: the recording was not finalised or the file was cut",
                    top.boxes
                        .iter()
                        .map(boxes::fourcc_str)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            });
        };
        if top.boxes.iter().any(|b| b == b"moof") {
            return Err(VideoError::UnsupportedH264 {
                path,
                detail: "fragmented MP4 ('moof' boxes) is not supported: remux it to a plain MP4 \
                         (e.g. `ffmpeg -i in.mp4 -c copy out.mp4`) or pass a folder of frames"
                    .into(),
            });
        }

        let moov_body = read_moov(&mut reader, moov_at, moov_len, file_len, &path)?;
        let summaries = boxes::track_summaries(&moov_body);
        // Judge the codec before the `mp4` crate parses the index: it would fail on (or drop)
        // sample entries it does not know, and "cannot parse" is not what a user needs to hear.
        let track_id = check_codecs(&summaries, &path)?;

        let minimal =
            boxes::minimal_mp4(&moov_body, track_id).map_err(|detail| VideoError::Corrupt {
                path: path.clone(),
                detail: format!("in the 'moov' index: {detail}"),
            })?;
        let minimal_len = minimal.len() as u64;
        let parsed = mp4::Mp4Reader::read_header(std::io::Cursor::new(minimal), minimal_len)
            .map_err(|e| map_mp4_error(e, &path))?;
        let moov = parsed.moov;

        let index = moov
            .traks
            .iter()
            .position(|t| t.tkhd.track_id == track_id && t.mdia.minf.stbl.stsd.avc1.is_some())
            .ok_or_else(|| VideoError::Corrupt {
                path: path.clone(),
                detail: format!("the 'avc1' entry of track {track_id} could not be read"),
            })?;
        let track = build_track(&moov, index, &summaries, file_len, &path)?;
        Ok(Self {
            reader,
            path,
            file_len,
            track,
            raw: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Read sample `s` (decode order) into `out` as Annex-B; SPS/PPS go in front of sync samples
    /// (and of the first sample fed, `with_parameter_sets`) so decoding can start there.
    pub fn read_access_unit(
        &mut self,
        s: usize,
        with_parameter_sets: bool,
        out: &mut Vec<u8>,
    ) -> Result<()> {
        let sample = *self
            .track
            .samples
            .get(s)
            .ok_or_else(|| VideoError::Corrupt {
                path: self.path.clone(),
                detail: format!("sample {s} does not exist"),
            })?;
        let frame = self.track.rank[s];
        let bad = |detail: String| VideoError::CorruptFrame {
            path: self.path.clone(),
            frame,
            sample: s,
            offset: sample.offset,
            size: sample.size,
            detail,
        };
        self.raw.resize(sample.size as usize, 0);
        self.reader
            .seek(SeekFrom::Start(sample.offset))
            .and_then(|_| self.reader.read_exact(&mut self.raw))
            .map_err(|e| {
                if e.kind() == std::io::ErrorKind::UnexpectedEof {
                    VideoError::Truncated {
                        path: self.path.clone(),
                        detail: format!(
                            "sample {s} ends at byte {} but the file now ends after {} bytes",
                            sample.offset + sample.size as u64,
                            self.file_len
                        ),
                    }
                } else {
                    VideoError::Io {
                        path: self.path.clone(),
                        what: "reading a sample",
                        source: e,
                    }
                }
            })?;
        out.clear();
        if with_parameter_sets || sample.sync {
            out.extend_from_slice(&self.track.parameter_sets);
        }
        avcc_to_annexb(&self.raw, self.track.nal_length_size, out).map_err(bad)
    }

    /// Whether sample `s` holds an IDR picture (NAL type 5), where decoding can start cleanly.
    pub fn is_idr(&mut self, s: usize) -> Result<bool> {
        let mut au = Vec::new();
        self.read_access_unit(s, false, &mut au)?;
        Ok(nal_types(&au).any(|t| t == 5))
    }
}

fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

fn hex_preview(b: &[u8]) -> String {
    if b.is_empty() {
        return "none: the file is empty".into();
    }
    b.iter()
        .map(|x| format!("{x:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// `moov` is an index, not media: anything beyond this is not a video we can handle anyway, and
/// the bound keeps a hostile size field from allocating the machine's memory.
const MAX_MOOV: u64 = 256 << 20;

fn read_moov<R: Read + Seek>(
    reader: &mut R,
    at: u64,
    len: u64,
    file_len: u64,
    path: &Path,
) -> Result<Vec<u8>> {
    if len > MAX_MOOV {
        return Err(VideoError::Corrupt {
            path: path.to_path_buf(),
            detail: format!("'moov' box of {len} bytes is larger than the {MAX_MOOV}-byte limit"),
        });
    }
    let header = if len >= 16 && at + 16 <= file_len {
        // 64-bit size form has a 16-byte header.
        let mut h = [0u8; 4];
        reader
            .seek(SeekFrom::Start(at))
            .and_then(|_| reader.read_exact(&mut h))
            .map_err(|source| VideoError::Io {
                path: path.to_path_buf(),
                what: "reading 'moov'",
                source,
            })?;
        if u32::from_be_bytes(h) == 1 { 16 } else { 8 }
    } else {
        8
    };
    let mut body = vec![0u8; (len - header) as usize];
    reader
        .seek(SeekFrom::Start(at + header))
        .and_then(|_| reader.read_exact(&mut body))
        .map_err(|source| VideoError::Io {
            path: path.to_path_buf(),
            what: "reading 'moov'",
            source,
        })?;
    Ok(body)
}

fn map_mp4_error(e: mp4::Error, path: &Path) -> VideoError {
    let path = path.to_path_buf();
    match e {
        mp4::Error::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            VideoError::Truncated {
                path,
                detail: "the 'moov' index ends in the middle of a box".into(),
            }
        }
        other => VideoError::Corrupt {
            path,
            detail: format!("cannot parse the 'moov' index: {other}"),
        },
    }
}

fn describe_tracks(summaries: &[TrackSummary]) -> String {
    if summaries.is_empty() {
        return "none".into();
    }
    summaries
        .iter()
        .map(|t| {
            format!(
                "#{} {} '{}'",
                t.track_id,
                if t.handler.is_empty() {
                    "?"
                } else {
                    &t.handler
                },
                t.entry.as_deref().unwrap_or("no sample entry")
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn is_hevc(fourcc: &str) -> bool {
    matches!(fourcc, "hvc1" | "hev1" | "dvh1" | "dvhe")
}

/// Track id of the first H.264 video track; otherwise an error naming what the video tracks are.
fn check_codecs(summaries: &[TrackSummary], path: &Path) -> Result<u32> {
    let videos: Vec<&TrackSummary> = summaries.iter().filter(|s| s.handler == "vide").collect();
    if let Some(t) = videos.iter().find(|t| t.entry.as_deref() == Some("avc1")) {
        return Ok(t.track_id);
    }
    let Some(first) = videos.first() else {
        return Err(VideoError::NoVideoTrack {
            path: path.to_path_buf(),
            found: describe_tracks(summaries),
        });
    };
    let fourcc = first.entry.clone().unwrap_or_else(|| "none".into());
    Err(match fourcc.as_str() {
        f if is_hevc(f) => VideoError::Hevc {
            path: path.to_path_buf(),
            fourcc,
        },
        "avc3" => VideoError::UnsupportedH264 {
            path: path.to_path_buf(),
            detail: "H.264 with in-band parameter sets ('avc3') is not supported: remux to 'avc1' \
                     (e.g. `ffmpeg -i in.mp4 -c copy -tag:v avc1 out.mp4`) or pass a folder of frames"
                .into(),
        },
        _ => VideoError::UnsupportedCodec {
            path: path.to_path_buf(),
            fourcc,
        },
    })
}

fn profile_name(idc: u8, compat: u8) -> &'static str {
    match idc {
        66 if compat & 0x40 != 0 => "Constrained Baseline",
        66 => "Baseline",
        77 => "Main",
        88 => "Extended",
        100 => "High",
        110 => "High 10",
        122 => "High 4:2:2",
        244 => "High 4:4:4",
        _ => "unknown profile",
    }
}

fn build_track(
    moov: &mp4::MoovBox,
    index: usize,
    summaries: &[TrackSummary],
    file_len: u64,
    path: &Path,
) -> Result<VideoTrack> {
    let corrupt = |detail: String| VideoError::Corrupt {
        path: path.to_path_buf(),
        detail,
    };
    let unsupported = |detail: String| VideoError::UnsupportedH264 {
        path: path.to_path_buf(),
        detail,
    };
    let trak = &moov.traks[index];
    let track_id = trak.tkhd.track_id;
    let Some(avc1) = trak.mdia.minf.stbl.stsd.avc1.as_ref() else {
        return Err(corrupt("video track lost its 'avc1' entry".into()));
    };
    let avcc = &avc1.avcc;
    let profile_idc = avcc.avc_profile_indication;
    // openh264 decodes 8-bit 4:2:0 (Baseline/Main/High); the range extensions it does not.
    if matches!(profile_idc, 110 | 122 | 244 | 44) {
        return Err(unsupported(format!(
            "profile {} (profile_idc {profile_idc}) uses more than 8 bits or 4:2:0 chroma, which the \
             decoder cannot read: re-encode as 8-bit H.264 High or pass a folder of frames",
            profile_name(profile_idc, 0)
        )));
    }
    let nal_length_size = usize::from(avcc.length_size_minus_one) + 1;
    if nal_length_size == 3 {
        return Err(corrupt(
            "avcC declares 3-byte NAL lengths, which H.264 does not allow".into(),
        ));
    }
    if avcc.sequence_parameter_sets.is_empty() || avcc.picture_parameter_sets.is_empty() {
        return Err(unsupported(format!(
            "'avcC' holds {} SPS and {} PPS; both are needed",
            avcc.sequence_parameter_sets.len(),
            avcc.picture_parameter_sets.len()
        )));
    }
    let mut parameter_sets = Vec::new();
    for nal in avcc
        .sequence_parameter_sets
        .iter()
        .chain(&avcc.picture_parameter_sets)
    {
        parameter_sets.extend_from_slice(&START_CODE);
        parameter_sets.extend_from_slice(&nal.bytes);
    }
    let level = avcc.avc_level_indication;
    let codec = format!(
        "H.264 {} L{}.{} (avc1)",
        profile_name(profile_idc, avcc.profile_compatibility),
        level / 10,
        level % 10
    );

    let timescale = trak.mdia.mdhd.timescale;
    if timescale == 0 {
        return Err(corrupt("track timescale ('mdhd') is 0".into()));
    }
    let (width, height) = (u32::from(avc1.width), u32::from(avc1.height));
    if width == 0 || height == 0 {
        return Err(corrupt(format!("video size in 'avc1' is {width}x{height}")));
    }
    let m = &trak.tkhd.matrix;
    let rotation = Rotation::from_matrix(m.a, m.b, m.c, m.d).unwrap_or_else(|| {
        tracing::warn!(
            "{}: track matrix [{} {} {} {}] is not a 90° rotation; ignoring it",
            path.display(),
            m.a,
            m.b,
            m.c,
            m.d
        );
        Rotation::R0
    });
    let colour = summaries
        .iter()
        .find(|s| s.track_id == track_id)
        .and_then(|s| s.colour);

    let table = SampleTable::build(moov, index, file_len).map_err(corrupt)?;
    if let Some((first, count)) = table.past_end(file_len) {
        let s = table.samples[first];
        return Err(VideoError::Truncated {
            path: path.to_path_buf(),
            detail: format!(
                "{count} of {} video samples lie beyond the end of the file ({file_len} bytes), \
                 the first is sample {first} at bytes {}..{}: the file was cut short",
                table.samples.len(),
                s.offset,
                s.offset + u64::from(s.size)
            ),
        });
    }
    let samples = table.samples;
    let mut display: Vec<usize> = (0..samples.len()).collect();
    display.sort_by_key(|&s| (samples[s].pts, s));
    for w in display.windows(2) {
        if samples[w[0]].pts == samples[w[1]].pts {
            return Err(corrupt(format!(
                "samples {} and {} have the same presentation time ({} in timescale {timescale})",
                w[0], w[1], samples[w[0]].pts
            )));
        }
    }
    let mut rank = vec![0usize; samples.len()];
    for (k, &s) in display.iter().enumerate() {
        rank[s] = k;
    }
    // Differences in i128: a hostile `ctts` can put times at both ends of the i64 range.
    let t0 = i128::from(samples[display[0]].pts);
    let ts = f64::from(timescale);
    let timestamps: Vec<f64> = display
        .iter()
        .map(|&s| (i128::from(samples[s].pts) - t0) as f64 / ts)
        .collect();
    let last = display[display.len() - 1];
    let end = i128::from(samples[last].pts) + i128::from(table.deltas[last]);
    let duration = (end - t0) as f64 / ts;
    let fps = match table.uniform_delta {
        Some(d) if d > 0 => ts / f64::from(d),
        _ if duration > 0.0 => samples.len() as f64 / duration,
        _ => 0.0,
    };
    Ok(VideoTrack {
        track_id,
        timescale,
        width,
        height,
        rotation,
        codec,
        profile_idc,
        colour,
        nal_length_size,
        parameter_sets,
        samples,
        display,
        rank,
        timestamps,
        duration,
        fps,
    })
}

struct SampleTable {
    samples: Vec<Sample>,
    /// `stts` duration of each sample (decode order).
    deltas: Vec<u32>,
    uniform_delta: Option<u32>,
}

impl SampleTable {
    fn build(
        moov: &mp4::MoovBox,
        index: usize,
        file_len: u64,
    ) -> std::result::Result<Self, String> {
        let stbl = &moov.traks[index].mdia.minf.stbl;
        let stsz = &stbl.stsz;
        let n = stsz.sample_count as usize;
        if n == 0 {
            return Err("the video track has no samples".into());
        }
        // Every sample occupies at least one byte of the file; this bounds the allocations below
        // by the file size whatever the tables claim.
        if stsz.sample_size > 0 {
            let total = u64::from(stsz.sample_size) * n as u64;
            if total > file_len {
                return Err(format!(
                    "'stsz' declares {n} samples of {} bytes, more than the {file_len}-byte file holds",
                    stsz.sample_size
                ));
            }
        } else if stsz.sample_sizes.len() != n {
            return Err(format!(
                "'stsz' lists {} sizes for {n} samples",
                stsz.sample_sizes.len()
            ));
        }
        let size_of = |i: usize| {
            if stsz.sample_size > 0 {
                stsz.sample_size
            } else {
                stsz.sample_sizes[i]
            }
        };

        // Decode times.
        let mut deltas = Vec::with_capacity(n);
        'stts: for e in &stbl.stts.entries {
            for _ in 0..e.sample_count {
                if deltas.len() == n {
                    break 'stts;
                }
                deltas.push(e.sample_delta);
            }
        }
        if deltas.len() < n {
            return Err(format!(
                "'stts' gives durations for {} of {n} samples",
                deltas.len()
            ));
        }
        let uniform_delta = deltas.iter().all(|&d| d == deltas[0]).then_some(deltas[0]);

        // Composition offsets.
        let mut offsets = vec![0i64; n];
        if let Some(ctts) = &stbl.ctts {
            let mut i = 0usize;
            'ctts: for e in &ctts.entries {
                for _ in 0..e.sample_count {
                    if i == n {
                        break 'ctts;
                    }
                    offsets[i] = i64::from(e.sample_offset);
                    i += 1;
                }
            }
            if i < n {
                return Err(format!("'ctts' gives offsets for {i} of {n} samples"));
            }
        }

        // Chunk layout: samples are stored chunk by chunk, back to back inside a chunk.
        let chunk_offsets: Vec<u64> = match (&stbl.stco, &stbl.co64) {
            (Some(stco), _) => stco.entries.iter().map(|&o| u64::from(o)).collect(),
            (None, Some(co64)) => co64.entries.clone(),
            (None, None) => return Err("no chunk offset table ('stco' or 'co64')".into()),
        };
        let stsc = &stbl.stsc.entries;
        if stsc.is_empty() {
            return Err("empty sample-to-chunk table ('stsc')".into());
        }
        if stsc[0].first_chunk != 1 {
            return Err(format!(
                "'stsc' starts at chunk {} instead of 1",
                stsc[0].first_chunk
            ));
        }
        let mut locations: Vec<(u64, u32)> = Vec::with_capacity(n);
        'chunks: for (k, entry) in stsc.iter().enumerate() {
            let first = entry.first_chunk as usize;
            let end = match stsc.get(k + 1) {
                Some(next) if (next.first_chunk as usize) <= first => {
                    return Err(format!(
                        "'stsc' chunk numbers do not increase ({} then {})",
                        first, next.first_chunk
                    ));
                }
                Some(next) => (next.first_chunk as usize).min(chunk_offsets.len() + 1),
                None => chunk_offsets.len() + 1,
            };
            for chunk in first..end {
                let Some(&base) = chunk_offsets.get(chunk - 1) else {
                    break 'chunks;
                };
                let mut at = base;
                for _ in 0..entry.samples_per_chunk {
                    if locations.len() == n {
                        break 'chunks;
                    }
                    let size = size_of(locations.len());
                    locations.push((at, size));
                    at = at.saturating_add(u64::from(size));
                }
            }
        }
        if locations.len() < n {
            return Err(format!(
                "the chunk tables ('stsc', 'stco') place {} of {n} samples",
                locations.len()
            ));
        }

        let sync: Option<Vec<bool>> = stbl.stss.as_ref().map(|stss| {
            let mut v = vec![false; n];
            for &s in &stss.entries {
                if let Some(x) = (s as usize).checked_sub(1).and_then(|i| v.get_mut(i)) {
                    *x = true;
                }
            }
            v
        });

        let mut samples = Vec::with_capacity(n);
        let mut dts: i64 = 0;
        for i in 0..n {
            let pts = dts
                .checked_add(offsets[i])
                .ok_or_else(|| format!("presentation time of sample {i} overflows"))?;
            samples.push(Sample {
                offset: locations[i].0,
                size: locations[i].1,
                pts,
                sync: sync.as_ref().is_none_or(|v| v[i]),
            });
            dts = dts
                .checked_add(i64::from(deltas[i]))
                .ok_or_else(|| format!("decode time of sample {i} overflows"))?;
        }
        Ok(Self {
            samples,
            deltas,
            uniform_delta,
        })
    }

    /// First sample (decode order) that does not fit in the file, and how many do not.
    fn past_end(&self, file_len: u64) -> Option<(usize, usize)> {
        let outside = |s: &Sample| s.offset.saturating_add(u64::from(s.size)) > file_len;
        let first = self.samples.iter().position(outside)?;
        Some((first, self.samples.iter().filter(|s| outside(s)).count()))
    }
}

/// Rewrite length-prefixed NAL units (MP4's AVCC form) as start-code-prefixed (Annex-B), which
/// is what openh264 parses.
pub fn avcc_to_annexb(
    sample: &[u8],
    nal_length_size: usize,
    out: &mut Vec<u8>,
) -> std::result::Result<(), String> {
    let mut pos = 0usize;
    let mut count = 0usize;
    while pos < sample.len() {
        let Some(len_bytes) = sample.get(pos..pos + nal_length_size) else {
            return Err(format!(
                "{} stray bytes after NAL unit {count} where a {nal_length_size}-byte length was expected",
                sample.len() - pos
            ));
        };
        let len = len_bytes
            .iter()
            .fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
        pos += nal_length_size;
        let Some(nal) = sample.get(pos..pos + len) else {
            return Err(format!(
                "NAL unit {count} at byte {} declares {len} bytes but only {} remain in the sample",
                pos - nal_length_size,
                sample.len() - pos
            ));
        };
        if !nal.is_empty() {
            out.extend_from_slice(&START_CODE);
            out.extend_from_slice(nal);
        }
        pos += len;
        count += 1;
    }
    if count == 0 {
        return Err("the sample is empty".into());
    }
    Ok(())
}

/// NAL unit types of an Annex-B buffer with 4-byte start codes (as written by this module).
fn nal_types(annexb: &[u8]) -> impl Iterator<Item = u8> + '_ {
    annexb
        .windows(5)
        .filter(|w| w[..4] == START_CODE)
        .map(|w| w[4] & 0x1f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_from_matrix() {
        const O: i32 = 1 << 16;
        assert_eq!(Rotation::from_matrix(O, 0, 0, O), Some(Rotation::R0));
        assert_eq!(Rotation::from_matrix(0, O, -O, 0), Some(Rotation::R90));
        assert_eq!(Rotation::from_matrix(-O, 0, 0, -O), Some(Rotation::R180));
        assert_eq!(Rotation::from_matrix(0, -O, O, 0), Some(Rotation::R270));
        assert_eq!(Rotation::from_matrix(-O, 0, 0, O), None, "mirror");
        assert_eq!(Rotation::from_matrix(2 * O, 0, 0, 2 * O), None, "scale");
    }

    #[test]
    fn avcc_rewrites_lengths_and_rejects_overruns() {
        let sample = [0, 0, 0, 2, 0x65, 0xaa, 0, 0, 0, 1, 0x06];
        let mut out = Vec::new();
        avcc_to_annexb(&sample, 4, &mut out).unwrap();
        assert_eq!(out, [0, 0, 0, 1, 0x65, 0xaa, 0, 0, 0, 1, 0x06]);
        assert_eq!(nal_types(&out).collect::<Vec<_>>(), vec![5, 6]);

        out.clear();
        let err = avcc_to_annexb(&[0, 0, 0, 9, 0x65], 4, &mut out).unwrap_err();
        assert!(err.contains("declares 9 bytes but only 1 remain"), "{err}");
        let err = avcc_to_annexb(&[0, 1, 0x65, 0], 2, &mut out).unwrap_err();
        assert!(err.contains("1 stray bytes"), "{err}");
        let err = avcc_to_annexb(&[], 4, &mut out).unwrap_err();
        assert!(err.contains("empty"), "{err}");
    }
}
