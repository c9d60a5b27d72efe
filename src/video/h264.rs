//! H.264 decoding with openh264, pictures tagged with the sample they came from.
//!
//! openh264's safe `Decoder::decode` does not pass a timestamp in, so with B-frames there is no
//! way to tell which sample a reordered picture belongs to. We call the same C entry point
//! (`DecodeFrameNoDelay`) through the crate's raw API with `uiInBsTimeStamp` set to the sample
//! index, and read it back from `uiOutYuvTimeStamp` of each output picture. Reordering follows the
//! measured recipe: no flush after each packet, flush the remaining pictures at end of stream.

use std::os::raw::c_int;
use std::ptr::null_mut;

use openh264::OpenH264API;
use openh264::decoder::{Decoder, DecoderConfig, Flush};
use openh264_sys2::{
    DECODER_OPTION, DECODER_OPTION_NUM_OF_FRAMES_REMAINING_IN_BUFFER, SBufferInfo, dsErrorFree,
    videoFormatI420,
};

/// One decoded picture in I420, borrowed from the decoder until the next call.
pub struct Picture<'a> {
    /// The tag passed with the access unit this picture was coded in.
    pub tag: u64,
    pub width: u32,
    pub height: u32,
    pub y: &'a [u8],
    pub u: &'a [u8],
    pub v: &'a [u8],
    pub y_stride: u32,
    pub uv_stride: u32,
}

/// YUV → RGB conversion parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ColourSpace {
    pub matrix: Matrix,
    pub full_range: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
pub enum Matrix {
    Bt601,
    Bt709,
}

impl std::fmt::Display for ColourSpace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m = match self.matrix {
            Matrix::Bt601 => "BT.601",
            Matrix::Bt709 => "BT.709",
        };
        let r = if self.full_range { "full" } else { "limited" };
        write!(f, "{m} {r} range")
    }
}

/// Why a picture could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("openh264 could not start: {0}")]
    Init(String),
    #[error("the decoder rejected the access unit ({0})")]
    Rejected(String),
    #[error("access unit of {0} bytes is too large")]
    TooLarge(usize),
    #[error("the decoder returned a picture it cannot describe ({0})")]
    BadPicture(String),
}

/// Names of the `DECODING_STATE` bits, for messages.
fn describe_state(state: c_int) -> String {
    const NAMES: [(c_int, &str); 12] = [
        (0x01, "frame pending"),
        (0x02, "reference lost"),
        (0x04, "bitstream error"),
        (0x08, "dependent layer lost"),
        (0x10, "no parameter sets"),
        (0x20, "data error concealed"),
        (0x40, "reference list null pointers"),
        (0x1000, "invalid argument"),
        (0x2000, "initial option expected"),
        (0x4000, "out of memory"),
        (0x8000, "destination buffer too small"),
        (0x100, "unknown"),
    ];
    let names: Vec<&str> = NAMES
        .iter()
        .filter(|(bit, _)| state & bit != 0)
        .map(|(_, n)| *n)
        .collect();
    format!("state 0x{state:x}: {}", names.join(", "))
}

pub struct H264Decoder {
    inner: Decoder,
}

impl H264Decoder {
    pub fn new() -> Result<Self, DecodeError> {
        let config = DecoderConfig::new().flush_after_decode(Flush::NoFlush);
        let inner = Decoder::with_api_config(OpenH264API::from_source(), config)
            .map_err(|e| DecodeError::Init(e.to_string()))?;
        Ok(Self { inner })
    }

    /// Decode one access unit (Annex-B). Returns the next picture in display order, if one is
    /// ready; with B-frames that is usually a picture of an earlier access unit.
    pub fn decode(&mut self, au: &[u8], tag: u64) -> Result<Option<Picture<'_>>, DecodeError> {
        let len = c_int::try_from(au.len()).map_err(|_| DecodeError::TooLarge(au.len()))?;
        let mut dst = [null_mut::<u8>(); 3];
        let mut info = SBufferInfo {
            uiInBsTimeStamp: tag,
            ..SBufferInfo::default()
        };
        // SAFETY: `au` outlives the call, `dst` and `info` are valid for writes; this is the
        // call `Decoder::decode` makes, with the input timestamp set.
        let state = unsafe {
            self.inner.raw_api().decode_frame_no_delay(
                au.as_ptr(),
                len,
                dst.as_mut_ptr(),
                &raw mut info,
            )
        };
        if state != dsErrorFree {
            return Err(DecodeError::Rejected(describe_state(state)));
        }
        // SAFETY: on success the decoder filled `dst`/`info` describing its own buffer, which
        // stays valid until the next call on `self.inner` (tied to `&mut self`).
        unsafe { picture(&dst, &info) }
    }

    /// Take the next picture still held for reordering at end of stream; `None` when empty.
    pub fn flush(&mut self) -> Result<Option<Picture<'_>>, DecodeError> {
        let mut remaining: DECODER_OPTION = 0;
        // SAFETY: the option writes one `DECODER_OPTION` (an int) into `remaining`.
        let rc = unsafe {
            self.inner.raw_api().get_option(
                DECODER_OPTION_NUM_OF_FRAMES_REMAINING_IN_BUFFER,
                (&raw mut remaining).cast(),
            )
        };
        if rc != 0 {
            return Err(DecodeError::Rejected(format!(
                "querying buffered frames failed with {rc}"
            )));
        }
        if remaining <= 0 {
            return Ok(None);
        }
        let mut dst = [null_mut::<u8>(); 3];
        let mut info = SBufferInfo::default();
        // SAFETY: as in `decode`.
        let state = unsafe {
            self.inner
                .raw_api()
                .flush_frame(dst.as_mut_ptr(), &raw mut info)
        };
        if state != dsErrorFree {
            return Err(DecodeError::Rejected(describe_state(state)));
        }
        // SAFETY: as in `decode`.
        unsafe { picture(&dst, &info) }
    }
}

/// Borrow the decoder's output planes as slices.
///
/// # Safety
/// `dst`/`info` must come from a successful openh264 decode or flush call whose buffers are
/// still alive for `'a`.
unsafe fn picture<'a>(
    dst: &[*mut u8; 3],
    info: &SBufferInfo,
) -> Result<Option<Picture<'a>>, DecodeError> {
    if info.iBufferStatus != 1 || dst.iter().any(|p| p.is_null()) {
        return Ok(None);
    }
    // SAFETY: `sSystemBuffer` is the only member of the union.
    let buf = unsafe { info.UsrData.sSystemBuffer };
    if buf.iFormat != videoFormatI420 as c_int {
        return Err(DecodeError::BadPicture(format!(
            "format {} instead of I420",
            buf.iFormat
        )));
    }
    let dims = (
        u32::try_from(buf.iWidth),
        u32::try_from(buf.iHeight),
        u32::try_from(buf.iStride[0]),
        u32::try_from(buf.iStride[1]),
    );
    let (Ok(width), Ok(height), Ok(y_stride), Ok(uv_stride)) = dims else {
        return Err(DecodeError::BadPicture(format!(
            "size {}x{} strides {}/{}",
            buf.iWidth, buf.iHeight, buf.iStride[0], buf.iStride[1]
        )));
    };
    if width == 0 || height == 0 || y_stride < width || uv_stride < width.div_ceil(2) {
        return Err(DecodeError::BadPicture(format!(
            "size {width}x{height} strides {y_stride}/{uv_stride}"
        )));
    }
    let luma = y_stride as usize * height as usize;
    let chroma = uv_stride as usize * height.div_ceil(2) as usize;
    // SAFETY: openh264 allocates each plane as stride × rows (plus padding) and keeps it until
    // the next decode call; see the function contract.
    let (y, u, v) = unsafe {
        (
            std::slice::from_raw_parts(dst[0].cast_const(), luma),
            std::slice::from_raw_parts(dst[1].cast_const(), chroma),
            std::slice::from_raw_parts(dst[2].cast_const(), chroma),
        )
    };
    Ok(Some(Picture {
        tag: info.uiOutYuvTimeStamp,
        width,
        height,
        y,
        u,
        v,
        y_stride,
        uv_stride,
    }))
}

impl Picture<'_> {
    /// Convert to packed RGB8 into `out` (resized to `width × height × 3`).
    ///
    /// Chroma is replicated per 2×2 block, not interpolated: against the reference decoder's
    /// frames of 04_coffee this scores ~1.2 dB higher than bilinear chroma (see the
    /// `scaling_filter_survey` test), and it is the cheaper of the two.
    pub fn to_rgb(&self, colour: ColourSpace, out: &mut Vec<u8>) -> Result<(), DecodeError> {
        let len = self.width as usize * self.height as usize * 3;
        if out.len() != len {
            // A fresh zeroed allocation (calloc: untouched pages) rather than `resize`, which
            // would write every byte once before the conversion writes it again.
            *out = vec![0u8; len];
        }
        let planar = yuv::YuvPlanarImage {
            y_plane: self.y,
            y_stride: self.y_stride,
            u_plane: self.u,
            u_stride: self.uv_stride,
            v_plane: self.v,
            v_stride: self.uv_stride,
            width: self.width,
            height: self.height,
        };
        let range = if colour.full_range {
            yuv::YuvRange::Full
        } else {
            yuv::YuvRange::Limited
        };
        let matrix = match colour.matrix {
            Matrix::Bt601 => yuv::YuvStandardMatrix::Bt601,
            Matrix::Bt709 => yuv::YuvStandardMatrix::Bt709,
        };
        yuv::yuv420_to_rgb(&planar, out, self.width * 3, range, matrix)
            .map_err(|e| DecodeError::BadPicture(format!("YUV conversion: {e}")))
    }
}
