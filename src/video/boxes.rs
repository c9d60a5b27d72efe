//! A minimal ISO-BMFF box walker for the facts the `mp4` crate does not keep.
//!
//! `mp4` 0.14 drops sample entries it does not know (`hvc1`, `avc3`, `av01`, …) without a trace,
//! ignores `colr`, and reports a cut-off file as a generic size error. To tell the user which
//! codec they recorded and that the file is truncated, we walk box headers ourselves: top level
//! from the reader (headers only), and the `moov` box in memory (it is small: an index).

use std::io::{Read, Seek, SeekFrom};

pub(crate) fn fourcc_str(f: &[u8; 4]) -> String {
    f.iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '?'
            }
        })
        .collect()
}

/// What the top level of a file holds.
#[derive(Debug, Default)]
pub(crate) struct TopLevel {
    /// Fourcc of each top-level box, in file order.
    pub boxes: Vec<[u8; 4]>,
    /// `(offset, size)` of the first `moov` box.
    pub moov: Option<(u64, u64)>,
    /// Set when a box runs past the end of the file: `(fourcc, start, declared size)`.
    pub overrun: Option<([u8; 4], u64, u64)>,
}

/// Top-level box types we expect in an MP4/MOV; used to decide whether a file is one at all.
const KNOWN_TOP: [&[u8; 4]; 12] = [
    b"ftyp", b"moov", b"mdat", b"free", b"skip", b"wide", b"uuid", b"moof", b"mfra", b"meta",
    b"pnot", b"styp",
];

/// Walk the top-level box headers of a `len`-byte file. Stops at the first box that does not fit.
pub(crate) fn scan_top_level<R: Read + Seek>(
    reader: &mut R,
    len: u64,
) -> std::io::Result<TopLevel> {
    let mut top = TopLevel::default();
    let mut pos = 0u64;
    while pos + 8 <= len {
        reader.seek(SeekFrom::Start(pos))?;
        let mut h = [0u8; 8];
        reader.read_exact(&mut h)?;
        let size32 = u32::from_be_bytes([h[0], h[1], h[2], h[3]]) as u64;
        let fourcc = [h[4], h[5], h[6], h[7]];
        let (size, header_len) = match size32 {
            0 => (None, 8),
            1 => {
                if pos + 16 > len {
                    top.overrun = Some((fourcc, pos, 16));
                    break;
                }
                let mut l = [0u8; 8];
                reader.read_exact(&mut l)?;
                (Some(u64::from_be_bytes(l)), 16)
            }
            s => (Some(s), 8),
        };
        let end = match size {
            None => len,
            Some(s) if s < header_len => {
                // Not a box: stop and let the caller judge by what came before.
                top.overrun = Some((fourcc, pos, s));
                break;
            }
            Some(s) => match pos.checked_add(s) {
                Some(e) if e <= len => e,
                _ => {
                    top.boxes.push(fourcc);
                    top.overrun = Some((fourcc, pos, s));
                    break;
                }
            },
        };
        top.boxes.push(fourcc);
        if &fourcc == b"moov" && top.moov.is_none() {
            top.moov = Some((pos, end - pos));
        }
        pos = end;
    }
    Ok(top)
}

impl TopLevel {
    /// Whether the first box looks like the start of an MP4/MOV file.
    pub fn looks_like_mp4(&self) -> bool {
        self.boxes.first().is_some_and(|b| KNOWN_TOP.contains(&b))
    }
}

/// Iterate the child boxes inside `body` (a box body held in memory).
pub(crate) fn children(body: &[u8]) -> Children<'_> {
    Children { body, pos: 0 }
}

pub(crate) struct Children<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> Iterator for Children<'a> {
    /// `(fourcc, body of the child)`; iteration stops at the first malformed header.
    type Item = ([u8; 4], &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        let rest = self.body.get(self.pos..)?;
        if rest.len() < 8 {
            return None;
        }
        let size32 = u32::from_be_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let fourcc = [rest[4], rest[5], rest[6], rest[7]];
        let (size, hl) = match size32 {
            0 => (rest.len(), 8),
            1 => {
                let l = rest.get(8..16)?;
                let s = u64::from_be_bytes(l.try_into().ok()?);
                (usize::try_from(s).ok()?, 16)
            }
            s => (s, 8),
        };
        if size < hl || size > rest.len() {
            self.pos = self.body.len();
            return None;
        }
        self.pos += size;
        Some((fourcc, &rest[hl..size]))
    }
}

pub(crate) fn child<'a>(body: &'a [u8], fourcc: &[u8; 4]) -> Option<&'a [u8]> {
    children(body).find(|(f, _)| f == fourcc).map(|(_, b)| b)
}

/// Colour description from a `colr` box (ISO/IEC 23001-8 code points).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ColourBox {
    pub matrix: u16,
    /// `None` for QuickTime `nclc`, which has no range flag.
    pub full_range: Option<bool>,
}

/// One `trak` as seen by the walker.
#[derive(Clone, Debug, Default)]
pub(crate) struct TrackSummary {
    pub track_id: u32,
    /// `hdlr` handler type, e.g. `vide`, `soun`, `tmcd`.
    pub handler: String,
    /// Fourcc of the first sample entry in `stsd`, e.g. `avc1`, `hvc1`, `mp4a`.
    pub entry: Option<String>,
    pub colour: Option<ColourBox>,
}

/// Summaries of every `trak` in a `moov` body.
pub(crate) fn track_summaries(moov_body: &[u8]) -> Vec<TrackSummary> {
    children(moov_body)
        .filter(|(f, _)| f == b"trak")
        .map(|(_, trak)| summarise_trak(trak))
        .collect()
}

fn be_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_be_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn be_u16(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_be_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn summarise_trak(trak: &[u8]) -> TrackSummary {
    let mut s = TrackSummary::default();
    if let Some(tkhd) = child(trak, b"tkhd") {
        // Full box: version(1) flags(3), then times of 4 or 8 bytes each, then the track id.
        let at = if tkhd.first() == Some(&1) { 20 } else { 12 };
        s.track_id = be_u32(tkhd, at).unwrap_or(0);
    }
    let Some(mdia) = child(trak, b"mdia") else {
        return s;
    };
    if let Some(hdlr) = child(mdia, b"hdlr") {
        // version/flags(4) pre_defined(4) handler_type(4)
        if let Some(h) = hdlr.get(8..12) {
            s.handler = fourcc_str(&[h[0], h[1], h[2], h[3]]);
        }
    }
    let stsd = child(mdia, b"minf")
        .and_then(|m| child(m, b"stbl"))
        .and_then(|st| child(st, b"stsd"));
    if let Some(stsd) = stsd {
        // version/flags(4) entry_count(4), then sample entries as boxes.
        if let Some((fourcc, entry)) = stsd.get(8..).and_then(|e| children(e).next()) {
            s.entry = Some(fourcc_str(&fourcc));
            if s.handler == "vide" {
                // VisualSampleEntry: 78 bytes of fixed fields, then child boxes.
                s.colour = entry
                    .get(78..)
                    .and_then(|c| child(c, b"colr"))
                    .and_then(parse_colr);
            }
        }
    }
    s
}

fn parse_colr(colr: &[u8]) -> Option<ColourBox> {
    let kind = colr.get(0..4)?;
    // colour_type(4) primaries(2) transfer(2) matrix(2) [full_range_flag(1 bit)]
    let matrix = be_u16(colr, 8)?;
    match kind {
        b"nclx" => Some(ColourBox {
            matrix,
            full_range: colr.get(10).map(|b| b & 0x80 != 0),
        }),
        b"nclc" => Some(ColourBox {
            matrix,
            full_range: None,
        }),
        _ => None,
    }
}

/// `(fourcc, whole box bytes, body)` of one child box.
type Child<'a> = ([u8; 4], &'a [u8], &'a [u8]);

/// Children of a container, strictly: every header is a plain 32-bit size of at least 8 that
/// fits in the parent; up to 7 trailing zero bytes (a QuickTime terminator) are allowed.
/// Returns `(fourcc, whole box bytes, body)`.
fn strict_children<'a>(body: &'a [u8], parent: &str) -> Result<Vec<Child<'a>>, String> {
    let mut out = Vec::new();
    let mut pos = 0usize;
    while pos < body.len() {
        let rest = &body[pos..];
        if rest.len() < 8 {
            if rest.iter().all(|&b| b == 0) {
                break;
            }
            return Err(format!(
                "{} stray bytes at the end of '{parent}'",
                rest.len()
            ));
        }
        let size = u32::from_be_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let fourcc = [rest[4], rest[5], rest[6], rest[7]];
        if size < 8 || size > rest.len() {
            return Err(format!(
                "box '{}' inside '{parent}' declares {size} bytes where {} remain (at least 8 needed)",
                fourcc_str(&fourcc),
                rest.len()
            ));
        }
        out.push((fourcc, &rest[..size], &rest[8..size]));
        pos += size;
    }
    Ok(out)
}

fn put_box(out: &mut Vec<u8>, fourcc: &[u8; 4], body: &[u8]) -> Result<(), String> {
    let size = u32::try_from(body.len() + 8).map_err(|_| "box too large".to_string())?;
    out.extend_from_slice(&size.to_be_bytes());
    out.extend_from_slice(fourcc);
    out.extend_from_slice(body);
    Ok(())
}

/// The one child `fourcc` of a container (first if repeated), or an error naming what is missing.
fn need<'a>(
    kids: &[Child<'a>],
    fourcc: &[u8; 4],
    parent: &str,
) -> Result<(&'a [u8], &'a [u8]), String> {
    kids.iter()
        .find(|(f, _, _)| f == fourcc)
        .map(|(_, whole, body)| (*whole, *body))
        .ok_or_else(|| format!("'{parent}' has no '{}' box", fourcc_str(fourcc)))
}

/// A minimal MP4 (`ftyp` + `moov`) holding only the H.264 track `track_id` and the boxes we read
/// from it, rebuilt from the original `moov` body.
///
/// Why: `mp4` 0.14 walks every container in the index and loops forever (or seeks backwards) on
/// a child whose size is 0 or under 8, and parses boxes we never use (`udta`, `meta`, audio
/// entries). Rebuilding keeps its parser to boxes we validated, with plain 8-byte headers.
/// Sample offsets in `stco`/`co64` stay absolute, so samples are still read from the original.
pub(crate) fn minimal_mp4(moov_body: &[u8], track_id: u32) -> Result<Vec<u8>, String> {
    let moov_kids = strict_children(moov_body, "moov")?;
    let trak = moov_kids
        .iter()
        .filter(|(f, _, _)| f == b"trak")
        .find(|(_, _, body)| summarise_trak(body).track_id == track_id)
        .map(|(_, _, body)| *body)
        .ok_or_else(|| format!("track {track_id} not found in 'moov'"))?;
    let trak_kids = strict_children(trak, "trak")?;
    let (tkhd, _) = need(&trak_kids, b"tkhd", "trak")?;
    let (_, mdia) = need(&trak_kids, b"mdia", "trak")?;
    let mdia_kids = strict_children(mdia, "mdia")?;
    let (mdhd, _) = need(&mdia_kids, b"mdhd", "mdia")?;
    let (_, minf) = need(&mdia_kids, b"minf", "mdia")?;
    let (_, stbl) = need(&strict_children(minf, "minf")?, b"stbl", "minf")?;
    let stbl_kids = strict_children(stbl, "stbl")?;

    // stsd: version/flags(4) entry_count(4), then the first sample entry; keep its 78 bytes of
    // VisualSampleEntry fields and its avcC.
    let (_, stsd) = need(&stbl_kids, b"stsd", "stbl")?;
    let entries = strict_children(stsd.get(8..).unwrap_or_default(), "stsd")?;
    let (fourcc, _, entry) = entries.first().ok_or("'stsd' has no sample entry")?;
    let fixed = entry.get(..78).ok_or_else(|| {
        format!(
            "'{}' sample entry is {} bytes, too short",
            fourcc_str(fourcc),
            entry.len()
        )
    })?;
    let (avcc, _) = need(&strict_children(&entry[78..], "avc1")?, b"avcC", "avc1")?;
    let mut avc1 = fixed.to_vec();
    avc1.extend_from_slice(avcc);
    let mut stsd_body = vec![0, 0, 0, 0, 0, 0, 0, 1];
    put_box(&mut stsd_body, fourcc, &avc1)?;

    let mut stbl_body = Vec::new();
    put_box(&mut stbl_body, b"stsd", &stsd_body)?;
    for (f, whole, _) in &stbl_kids {
        if [
            b"stts", b"ctts", b"stss", b"stsc", b"stsz", b"stco", b"co64",
        ]
        .contains(&f)
        {
            stbl_body.extend_from_slice(whole);
        }
    }

    // dinf with one self-contained 'url ' entry: required by the parser, meaningless to us.
    const DINF: [u8; 28] = [
        0, 0, 0, 28, b'd', b'r', b'e', b'f', 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 12, b'u', b'r', b'l',
        b' ', 0, 0, 0, 1,
    ];
    let mut minf_body = Vec::new();
    put_box(&mut minf_body, b"dinf", &DINF)?;
    put_box(&mut minf_body, b"stbl", &stbl_body)?;

    let mut hdlr = vec![0u8; 8];
    hdlr.extend_from_slice(b"vide");
    hdlr.extend_from_slice(&[0u8; 13]);
    let mut mdia_body = mdhd.to_vec();
    put_box(&mut mdia_body, b"hdlr", &hdlr)?;
    put_box(&mut mdia_body, b"minf", &minf_body)?;

    let mut trak_body = tkhd.to_vec();
    put_box(&mut trak_body, b"mdia", &mdia_body)?;

    // mvhd v0 with timescale 1000; its values are not used.
    let mut mvhd = vec![0u8; 100];
    mvhd[12..16].copy_from_slice(&1000u32.to_be_bytes());
    mvhd[20..24].copy_from_slice(&0x0001_0000u32.to_be_bytes());
    mvhd[24..26].copy_from_slice(&0x0100u16.to_be_bytes());
    let mut moov = Vec::new();
    put_box(&mut moov, b"mvhd", &mvhd)?;
    put_box(&mut moov, b"trak", &trak_body)?;

    let mut file = Vec::new();
    put_box(&mut file, b"ftyp", b"isom\0\0\0\0isom")?;
    put_box(&mut file, b"moov", &moov)?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(fourcc: &[u8; 4], body: &[u8]) -> Vec<u8> {
        let mut v = ((body.len() + 8) as u32).to_be_bytes().to_vec();
        v.extend_from_slice(fourcc);
        v.extend_from_slice(body);
        v
    }

    #[test]
    fn top_level_reports_overrun() {
        let mut file = bx(b"ftyp", b"isom\0\0\0\0");
        let mut mdat = bx(b"mdat", &[0u8; 100]);
        mdat.truncate(50);
        file.extend_from_slice(&mdat);
        let len = file.len() as u64;
        let top = scan_top_level(&mut std::io::Cursor::new(file), len).unwrap();
        assert!(top.looks_like_mp4());
        assert_eq!(top.boxes.len(), 2);
        assert_eq!(top.overrun, Some((*b"mdat", 16, 108)));
        assert!(top.moov.is_none());
    }

    #[test]
    fn summaries_find_handler_entry_and_colour() {
        let hdlr = bx(b"hdlr", &[0, 0, 0, 0, 0, 0, 0, 0, b'v', b'i', b'd', b'e']);
        let mut colr_body = b"nclx".to_vec();
        colr_body.extend_from_slice(&[0, 1, 0, 1, 0, 1, 0x80]);
        let mut entry_body = vec![0u8; 78];
        entry_body.extend_from_slice(&bx(b"colr", &colr_body));
        let mut stsd_body = vec![0, 0, 0, 0, 0, 0, 0, 1];
        stsd_body.extend_from_slice(&bx(b"hvc1", &entry_body));
        let stbl = bx(b"stbl", &bx(b"stsd", &stsd_body));
        let minf = bx(b"minf", &stbl);
        let mut mdia_body = hdlr;
        mdia_body.extend_from_slice(&minf);
        let mut tkhd_body = vec![0u8; 12];
        tkhd_body.extend_from_slice(&7u32.to_be_bytes());
        let mut trak_body = bx(b"tkhd", &tkhd_body);
        trak_body.extend_from_slice(&bx(b"mdia", &mdia_body));
        let moov_body = bx(b"trak", &trak_body);
        let s = track_summaries(&moov_body);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].track_id, 7);
        assert_eq!(s[0].handler, "vide");
        assert_eq!(s[0].entry.as_deref(), Some("hvc1"));
        assert_eq!(
            s[0].colour,
            Some(ColourBox {
                matrix: 1,
                full_range: Some(true)
            })
        );
    }

    #[test]
    fn children_stop_at_malformed_header() {
        let mut body = bx(b"free", b"abc");
        body.extend_from_slice(&[0, 0, 0, 200, b'x', b'x', b'x', b'x']);
        let kids: Vec<_> = children(&body).collect();
        assert_eq!(kids.len(), 1);
        assert_eq!(&kids[0].0, b"free");
    }
}
