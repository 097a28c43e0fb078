//! Image messages to pixels. The five message types of `session::images::ImageKind`, serialised as
//! ROS 2 CDR (XCDR1, little or big endian) or as Foxglove JSON (bytes as base64). CDR alignment is
//! relative to the end of the 4-byte encapsulation header (OMG DDS-XTypes 1.3 §7.4.3.5, "XCDR1").

use crate::session::images::{ImageKind, MessageEncoding};
use base64::Engine as _;
use image::RgbImage;
use std::borrow::Cow;

/// The largest width or height accepted (a corrupt size must not allocate gigabytes).
pub const MAX_SIDE: u32 = 16_384;

/// Why a message is not an image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    #[error("the message is cut off at byte {at} (it has {len} bytes)")]
    Truncated { at: usize, len: usize },
    #[error("unknown CDR encapsulation {0:02x} {1:02x} (expected CDR little or big endian)")]
    Encapsulation(u8, u8),
    #[error("a string field is not UTF-8")]
    Utf8,
    #[error("the JSON message cannot be read: {0}")]
    Json(String),
    #[error("the base64 data of the JSON message cannot be read: {0}")]
    Base64(String),
    #[error("unknown image encoding {0:?} (rgb8, bgr8, rgba8, bgra8, mono8, mono16)")]
    UnknownEncoding(String),
    #[error("unknown compressed format {0:?} (jpeg or png)")]
    UnknownFormat(String),
    #[error("the image is {width}×{height}: a side is 0 or larger than {MAX_SIDE}")]
    BadSize { width: u32, height: u32 },
    #[error(
        "the image is {width}×{height} {encoding} with rows of {step} bytes: it needs {need} bytes, the message has {have}"
    )]
    SizeMismatch {
        width: u32,
        height: u32,
        encoding: String,
        step: u32,
        need: u64,
        have: usize,
    },
    #[error("the {format} data cannot be decoded: {message}")]
    Codec { format: String, message: String },
    #[error(
        "{format} video frames are decoded together from their keyframe (video::FrameSource::compressed_video), not one by one"
    )]
    Video { format: String },
}

/// A decoded message: its pixels still encoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Picture<'a> {
    Compressed {
        format: String,
        data: Cow<'a, [u8]>,
    },
    Raw {
        width: u32,
        height: u32,
        encoding: String,
        big_endian: bool,
        step: u32,
        data: Cow<'a, [u8]>,
    },
    Video {
        format: String,
        data: Cow<'a, [u8]>,
    },
}

/// A CDR reader over one message.
struct Cdr<'a> {
    b: &'a [u8],
    pos: usize,
    le: bool,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Result<Self, ImageError> {
        if b.len() < 4 {
            return Err(ImageError::Truncated {
                at: 0,
                len: b.len(),
            });
        }
        let le = match (b[0], b[1]) {
            (0, 1) => true,
            (0, 0) => false,
            (x, y) => return Err(ImageError::Encapsulation(x, y)),
        };
        Ok(Cdr { b, pos: 4, le })
    }
    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos += (n - rel % n) % n;
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], ImageError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.b.len());
        let Some(end) = end else {
            return Err(ImageError::Truncated {
                at: self.pos,
                len: self.b.len(),
            });
        };
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, ImageError> {
        self.align(4);
        let s = self.take(4)?;
        let a = [s[0], s[1], s[2], s[3]];
        Ok(if self.le {
            u32::from_le_bytes(a)
        } else {
            u32::from_be_bytes(a)
        })
    }
    fn u8(&mut self) -> Result<u8, ImageError> {
        Ok(self.take(1)?[0])
    }
    /// `(sec, nanosec)` of a `builtin_interfaces/Time`.
    fn time(&mut self) -> Result<(i64, i64), ImageError> {
        let sec = self.u32()? as i32 as i64;
        let nsec = self.u32()? as i64;
        Ok((sec, nsec))
    }
    fn bytes(&mut self) -> Result<&'a [u8], ImageError> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn string(&mut self) -> Result<String, ImageError> {
        let b = self.bytes()?;
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        std::str::from_utf8(b)
            .map(str::to_string)
            .map_err(|_| ImageError::Utf8)
    }
}

/// The message's own time: moved down to the session model, where the readers use it.
pub use crate::session::images::stamp_ns;

#[derive(serde::Deserialize)]
struct JsonImage {
    #[serde(default)]
    format: String,
    #[serde(default)]
    encoding: String,
    #[serde(default)]
    width: u32,
    #[serde(default)]
    height: u32,
    #[serde(default)]
    step: u32,
    #[serde(default)]
    is_bigendian: u8,
    #[serde(default)]
    data: String,
}

/// Read one image message of `kind`.
pub fn parse(
    data: &[u8],
    kind: ImageKind,
    encoding: MessageEncoding,
) -> Result<Picture<'_>, ImageError> {
    match encoding {
        MessageEncoding::Cdr => parse_cdr(data, kind),
        MessageEncoding::Json => {
            let m: JsonImage =
                serde_json::from_slice(data).map_err(|e| ImageError::Json(e.to_string()))?;
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(m.data.as_bytes())
                .map_err(|e| ImageError::Base64(e.to_string()))?;
            Ok(match kind {
                ImageKind::RosCompressed | ImageKind::FoxgloveCompressed => Picture::Compressed {
                    format: m.format,
                    data: Cow::Owned(bytes),
                },
                ImageKind::FoxgloveVideo => Picture::Video {
                    format: m.format,
                    data: Cow::Owned(bytes),
                },
                ImageKind::RosRaw | ImageKind::FoxgloveRaw => Picture::Raw {
                    width: m.width,
                    height: m.height,
                    encoding: m.encoding,
                    big_endian: m.is_bigendian != 0,
                    step: m.step,
                    data: Cow::Owned(bytes),
                },
            })
        }
    }
}

fn parse_cdr(data: &[u8], kind: ImageKind) -> Result<Picture<'_>, ImageError> {
    let mut c = Cdr::new(data)?;
    c.time()?;
    c.string()?; // frame_id
    Ok(match kind {
        ImageKind::RosCompressed => {
            let format = c.string()?;
            Picture::Compressed {
                format,
                data: Cow::Borrowed(c.bytes()?),
            }
        }
        ImageKind::RosRaw => {
            let height = c.u32()?;
            let width = c.u32()?;
            let encoding = c.string()?;
            let big_endian = c.u8()? != 0;
            let step = c.u32()?;
            Picture::Raw {
                width,
                height,
                encoding,
                big_endian,
                step,
                data: Cow::Borrowed(c.bytes()?),
            }
        }
        ImageKind::FoxgloveCompressed | ImageKind::FoxgloveVideo => {
            let bytes = c.bytes()?;
            let format = c.string()?;
            if kind == ImageKind::FoxgloveVideo {
                Picture::Video {
                    format,
                    data: Cow::Borrowed(bytes),
                }
            } else {
                Picture::Compressed {
                    format,
                    data: Cow::Borrowed(bytes),
                }
            }
        }
        ImageKind::FoxgloveRaw => {
            let width = c.u32()?;
            let height = c.u32()?;
            let encoding = c.string()?;
            let step = c.u32()?;
            Picture::Raw {
                width,
                height,
                encoding,
                big_endian: false,
                step,
                data: Cow::Borrowed(c.bytes()?),
            }
        }
    })
}

/// Bytes per pixel of a raw encoding (ROS `sensor_msgs/image_encodings` names and their OpenCV aliases).
fn bytes_per_pixel(encoding: &str) -> Option<usize> {
    Some(match encoding {
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" => 4,
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        _ => return None,
    })
}

/// The picture as 8-bit RGB: compressed data decoded, BGR swapped, alpha dropped, grey replicated,
/// 16-bit grey scaled by its high byte.
/// The size of a picture from its header only (a JPEG's frame header, a PNG's IHDR, a raw image's fields):
/// what `info` reports without decoding. Compressed video has no size here (its first frame is decoded).
pub fn dimensions(p: &Picture<'_>) -> Result<(u32, u32), ImageError> {
    let (w, h) = match p {
        Picture::Compressed { format, data } => {
            let f = format.to_ascii_lowercase();
            let fmt = if f.contains("jpeg") || f.contains("jpg") {
                image::ImageFormat::Jpeg
            } else if f.contains("png") {
                image::ImageFormat::Png
            } else {
                return Err(ImageError::UnknownFormat(format.clone()));
            };
            image::ImageReader::with_format(std::io::Cursor::new(&data[..]), fmt)
                .into_dimensions()
                .map_err(|e| ImageError::Codec {
                    format: format.clone(),
                    message: e.to_string(),
                })?
        }
        Picture::Raw { .. } => {
            let img = to_rgb(p)?;
            (img.width(), img.height())
        }
        Picture::Video { format, .. } => return Err(ImageError::UnknownFormat(format.clone())),
    };
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
        return Err(ImageError::BadSize {
            width: w,
            height: h,
        });
    }
    Ok((w, h))
}

pub fn to_rgb(p: &Picture<'_>) -> Result<RgbImage, ImageError> {
    match p {
        Picture::Compressed { format, data } => {
            let f = format.to_ascii_lowercase();
            let fmt = if f.contains("jpeg") || f.contains("jpg") {
                image::ImageFormat::Jpeg
            } else if f.contains("png") {
                image::ImageFormat::Png
            } else {
                return Err(ImageError::UnknownFormat(format.clone()));
            };
            // Limits before decoding: a corrupt header must not allocate gigabytes.
            let mut limits = image::Limits::default();
            limits.max_image_width = Some(MAX_SIDE);
            limits.max_image_height = Some(MAX_SIDE);
            limits.max_alloc = Some(MAX_SIDE as u64 * MAX_SIDE as u64);
            let mut reader = image::ImageReader::with_format(std::io::Cursor::new(&data[..]), fmt);
            reader.limits(limits);
            let img = reader.decode().map_err(|e| ImageError::Codec {
                format: format.clone(),
                message: e.to_string(),
            })?;
            if img.width() == 0
                || img.height() == 0
                || img.width() > MAX_SIDE
                || img.height() > MAX_SIDE
            {
                return Err(ImageError::BadSize {
                    width: img.width(),
                    height: img.height(),
                });
            }
            Ok(img.to_rgb8())
        }
        Picture::Video { format, .. } => Err(ImageError::Video {
            format: format.clone(),
        }),
        Picture::Raw {
            width,
            height,
            encoding,
            big_endian,
            step,
            data,
        } => {
            let (w, h) = (*width, *height);
            if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
                return Err(ImageError::BadSize {
                    width: w,
                    height: h,
                });
            }
            let bpp = bytes_per_pixel(encoding)
                .ok_or_else(|| ImageError::UnknownEncoding(encoding.clone()))?;
            let row = w as usize * bpp;
            let step_b = if *step == 0 { row } else { *step as usize };
            let need = step_b as u64 * (h as u64 - 1) + row as u64;
            if step_b < row || (data.len() as u64) < need {
                return Err(ImageError::SizeMismatch {
                    width: w,
                    height: h,
                    encoding: encoding.clone(),
                    step: step_b as u32,
                    need: need.max(row as u64 * h as u64),
                    have: data.len(),
                });
            }
            let mut out = RgbImage::new(w, h);
            for y in 0..h as usize {
                let r = &data[y * step_b..y * step_b + row];
                for x in 0..w as usize {
                    let px = &r[x * bpp..(x + 1) * bpp];
                    let rgb = match encoding.as_str() {
                        "rgb8" | "rgba8" => [px[0], px[1], px[2]],
                        "bgr8" | "8UC3" | "bgra8" | "8UC4" => [px[2], px[1], px[0]],
                        "mono8" | "8UC1" => [px[0]; 3],
                        _ => {
                            let v = if *big_endian {
                                u16::from_be_bytes([px[0], px[1]])
                            } else {
                                u16::from_le_bytes([px[0], px[1]])
                            };
                            [(v >> 8) as u8; 3]
                        }
                    };
                    out.put_pixel(x as u32, y as u32, image::Rgb(rgb));
                }
            }
            Ok(out)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CDR `sensor_msgs/msg/Image` as a ROS 2 writer lays it out.
    fn ros_raw(w: u32, h: u32, enc: &str, step: u32, data: &[u8]) -> Vec<u8> {
        let mut b = vec![0, 1, 0, 0];
        let pad = |b: &mut Vec<u8>, n: usize| {
            while !(b.len() - 4).is_multiple_of(n) {
                b.push(0);
            }
        };
        b.extend(5i32.to_le_bytes());
        b.extend(7u32.to_le_bytes());
        let s = |b: &mut Vec<u8>, t: &str| {
            pad(b, 4);
            b.extend((t.len() as u32 + 1).to_le_bytes());
            b.extend(t.as_bytes());
            b.push(0);
        };
        s(&mut b, "cam");
        pad(&mut b, 4);
        b.extend(h.to_le_bytes());
        b.extend(w.to_le_bytes());
        s(&mut b, enc);
        b.push(0);
        pad(&mut b, 4);
        b.extend(step.to_le_bytes());
        b.extend((data.len() as u32).to_le_bytes());
        b.extend(data);
        b
    }

    #[test]
    fn raw_encodings_convert_and_sizes_are_checked() {
        let m = ros_raw(2, 1, "bgr8", 6, &[1, 2, 3, 4, 5, 6]);
        assert_eq!(stamp_ns(&m, MessageEncoding::Cdr), Some(5_000_000_007));
        let p = parse(&m, ImageKind::RosRaw, MessageEncoding::Cdr).unwrap();
        let img = to_rgb(&p).unwrap();
        assert_eq!(img.get_pixel(0, 0).0, [3, 2, 1]);
        assert_eq!(img.get_pixel(1, 0).0, [6, 5, 4]);
        let m = ros_raw(1, 1, "mono16", 2, &[0x34, 0x12]);
        let img = to_rgb(&parse(&m, ImageKind::RosRaw, MessageEncoding::Cdr).unwrap()).unwrap();
        assert_eq!(img.get_pixel(0, 0).0, [0x12; 3]);
        let m = ros_raw(4, 4, "rgb8", 12, &[0; 10]);
        let e = to_rgb(&parse(&m, ImageKind::RosRaw, MessageEncoding::Cdr).unwrap()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the image is 4×4 rgb8 with rows of 12 bytes: it needs 48 bytes, the message has 10"
        );
        let m = ros_raw(1, 1, "yuv9", 1, &[0]);
        let e = to_rgb(&parse(&m, ImageKind::RosRaw, MessageEncoding::Cdr).unwrap()).unwrap_err();
        assert!(matches!(e, ImageError::UnknownEncoding(_)));
        // Every prefix of a valid message is an error, never a panic.
        let m = ros_raw(2, 1, "rgb8", 6, &[9; 6]);
        for n in 0..m.len() {
            let r = parse(&m[..n], ImageKind::RosRaw, MessageEncoding::Cdr)
                .and_then(|p| to_rgb(&p).map(|_| ()));
            assert!(r.is_err(), "prefix {n}");
        }
    }

    #[test]
    fn json_images_are_base64() {
        let j = br#"{"timestamp":{"sec":2,"nsec":5},"frame_id":"c","width":1,"height":1,"encoding":"rgb8","step":3,"data":"AQID"}"#;
        assert_eq!(stamp_ns(j, MessageEncoding::Json), Some(2_000_000_005));
        let p = parse(j, ImageKind::FoxgloveRaw, MessageEncoding::Json).unwrap();
        assert_eq!(to_rgb(&p).unwrap().get_pixel(0, 0).0, [1, 2, 3]);
        let bad = br#"{"format":"jpeg","data":"@@@"}"#;
        assert!(matches!(
            parse(bad, ImageKind::FoxgloveCompressed, MessageEncoding::Json),
            Err(ImageError::Base64(_))
        ));
        let p = parse(
            br#"{"format":"webp","data":""}"#,
            ImageKind::FoxgloveCompressed,
            MessageEncoding::Json,
        )
        .unwrap();
        assert_eq!(
            to_rgb(&p).unwrap_err(),
            ImageError::UnknownFormat("webp".into())
        );
    }
}
