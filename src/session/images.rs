//! Image streams of a session: endoscope cameras recorded as MCAP image topics, or video files next
//! to a JIGSAWS trial. Loading only indexes them — a time and a place per frame, no pixels in memory;
//! `crate::video` fetches and decodes the frame a view asks for.

use std::path::PathBuf;
use std::sync::Arc;

/// The message types surgemark reads images from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ImageKind {
    /// `sensor_msgs/msg/CompressedImage`: header, format, data (jpeg / png).
    RosCompressed,
    /// `sensor_msgs/msg/Image`: header, height, width, encoding, is_bigendian, step, data.
    RosRaw,
    /// `foxglove_msgs/msg/CompressedImage` / `foxglove.CompressedImage`: timestamp, frame_id, data, format.
    FoxgloveCompressed,
    /// `foxglove_msgs/msg/RawImage` / `foxglove.RawImage`: timestamp, frame_id, width, height, encoding,
    /// step, data.
    FoxgloveRaw,
    /// `foxglove_msgs/msg/CompressedVideo` / `foxglove.CompressedVideo`: timestamp, frame_id, data, format
    /// (h264 access units).
    FoxgloveVideo,
}

impl ImageKind {
    /// The kind of a schema name, if it is an image type.
    pub fn of_schema(name: &str) -> Option<ImageKind> {
        Some(match name {
            "sensor_msgs/msg/CompressedImage" | "sensor_msgs/CompressedImage" => {
                ImageKind::RosCompressed
            }
            "sensor_msgs/msg/Image" | "sensor_msgs/Image" => ImageKind::RosRaw,
            "foxglove_msgs/msg/CompressedImage" | "foxglove.CompressedImage" => {
                ImageKind::FoxgloveCompressed
            }
            "foxglove_msgs/msg/RawImage" | "foxglove.RawImage" => ImageKind::FoxgloveRaw,
            "foxglove_msgs/msg/CompressedVideo" | "foxglove.CompressedVideo" => {
                ImageKind::FoxgloveVideo
            }
            _ => return None,
        })
    }

    pub fn is_video(self) -> bool {
        self == ImageKind::FoxgloveVideo
    }
}

/// How the messages are serialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageEncoding {
    Cdr,
    Json,
}

/// Where a frame's bytes are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameLoc {
    /// The message data (`data` of the message record, serialised) at `offset..offset + len` of the
    /// decompressed records of the chunk whose record starts at byte `chunk` of the file.
    Chunk { chunk: u64, offset: u32, len: u32 },
    /// The message data at `offset..offset + len` of the file (an unchunked message).
    File { offset: u64, len: u32 },
    /// The serialised message itself (a session built in memory, e.g. by the simulator).
    Inline(Arc<[u8]>),
    /// Frame `index` of a video file (`ImageSource::Video`).
    VideoFrame(u64),
}

/// One frame: its time on the session clock and where its bytes are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRef {
    pub time_ns: i64,
    pub loc: FrameLoc,
}

/// Where a stream's frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ImageSource {
    /// Messages of an MCAP file.
    Mcap {
        path: PathBuf,
        kind: ImageKind,
        encoding: MessageEncoding,
    },
    /// A video file decoded by `ffmpeg` (JIGSAWS `video/<Trial>_capture1.avi`); frame k is shown at the
    /// k-th time of `frames`.
    Video { path: PathBuf },
}

/// An image stream: a topic (or camera) and its frames in time order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageStream {
    /// The topic, or for a video file its camera name (`left`, `right`).
    pub name: String,
    /// The schema name (or `video` for a video file).
    pub schema: String,
    pub source: ImageSource,
    /// Sorted by `time_ns`.
    pub frames: Vec<FrameRef>,
}

impl ImageStream {
    /// Index of the frame nearest to `t_ns` (the later one on a tie), `None` without frames.
    pub fn nearest(&self, t_ns: i64) -> Option<usize> {
        if self.frames.is_empty() {
            return None;
        }
        let i = self.frames.partition_point(|f| f.time_ns < t_ns);
        if i == 0 {
            return Some(0);
        }
        if i == self.frames.len() {
            return Some(i - 1);
        }
        let before = t_ns - self.frames[i - 1].time_ns;
        let after = self.frames[i].time_ns - t_ns;
        Some(if before < after { i - 1 } else { i })
    }

    /// Mean frame rate in Hz from the first and last frames (0 with fewer than two).
    pub fn rate_hz(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) if self.frames.len() > 1 && b.time_ns > a.time_ns => {
                (self.frames.len() - 1) as f64 / ((b.time_ns - a.time_ns) as f64 * 1e-9)
            }
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stream(times: &[i64]) -> ImageStream {
        ImageStream {
            name: "/cam".into(),
            schema: "sensor_msgs/msg/CompressedImage".into(),
            source: ImageSource::Video {
                path: PathBuf::new(),
            },
            frames: times
                .iter()
                .enumerate()
                .map(|(k, &t)| FrameRef {
                    time_ns: t,
                    loc: FrameLoc::VideoFrame(k as u64),
                })
                .collect(),
        }
    }

    #[test]
    fn nearest_frame_and_rate() {
        let s = stream(&[100, 200, 300]);
        assert_eq!(s.nearest(-5), Some(0));
        assert_eq!(s.nearest(149), Some(0));
        assert_eq!(s.nearest(150), Some(1), "a tie takes the later frame");
        assert_eq!(s.nearest(251), Some(2));
        assert_eq!(s.nearest(10_000), Some(2));
        assert_eq!(stream(&[]).nearest(0), None);
        assert!((stream(&[0, 100_000_000]).rate_hz() - 10.0).abs() < 1e-9);
        assert_eq!(stream(&[5]).rate_hz(), 0.0);
        assert_eq!(
            ImageKind::of_schema("foxglove.RawImage"),
            Some(ImageKind::FoxgloveRaw)
        );
        assert_eq!(ImageKind::of_schema("geometry_msgs/msg/PoseStamped"), None);
    }
}

/// The message's own time (sensor_msgs: `header.stamp`; Foxglove: `timestamp`) in ns, when it can be read
/// cheaply; `None` when the message is too short or not of the expected shape. Both layouts start with the time:
/// CDR `int32 sec, uint32 nanosec` right after the 4-byte encapsulation header; JSON `timestamp` or
/// `header.stamp` with `sec` and `nsec` (or `nanosec`). The readers index image frames with it.
pub fn stamp_ns(data: &[u8], encoding: MessageEncoding) -> Option<i64> {
    let (sec, nsec) = match encoding {
        MessageEncoding::Cdr => {
            use byteorder::{BigEndian, ByteOrder, LittleEndian};
            let t = data.get(4..12)?;
            match (data[0], data[1]) {
                (0, 1) => (
                    LittleEndian::read_i32(&t[0..4]) as i64,
                    LittleEndian::read_u32(&t[4..8]) as i64,
                ),
                (0, 0) => (
                    BigEndian::read_i32(&t[0..4]) as i64,
                    BigEndian::read_u32(&t[4..8]) as i64,
                ),
                _ => return None,
            }
        }
        MessageEncoding::Json => {
            let m: JsonStamp = serde_json::from_slice(data).ok()?;
            let t = m.timestamp.or(m.header.map(|h| h.stamp))?;
            (t.sec, t.nsec)
        }
    };
    Some(sec.saturating_mul(1_000_000_000).saturating_add(nsec))
}

#[derive(serde::Deserialize)]
struct JsonTime {
    #[serde(default)]
    sec: i64,
    #[serde(default, alias = "nanosec")]
    nsec: i64,
}

#[derive(serde::Deserialize)]
struct JsonHeader {
    stamp: JsonTime,
}

#[derive(serde::Deserialize)]
struct JsonStamp {
    #[serde(default)]
    timestamp: Option<JsonTime>,
    #[serde(default)]
    header: Option<JsonHeader>,
}
