//! Compressed video frames (`foxglove.CompressedVideo`): H.264 / H.265 access units in Annex B byte-stream
//! form, one decodable picture per message (Foxglove's schema: "data must begin and end on packet boundaries
//! … enough video packets to decode exactly one image (either a keyframe or delta frame)"; B-frames are not
//! allowed, so message order is display order). A frame is decoded by feeding `ffmpeg` the access units from
//! the last keyframe that carries its parameter sets up to the frame ([`FrameSource::compressed_video`]).
//!
//! NAL unit header layouts: ITU-T H.264 §7.3.1 (`nal_unit_type` = low 5 bits of byte 0; 5 = IDR slice,
//! 7 = SPS, 8 = PPS) and ITU-T H.265 §7.3.1.2 (`nal_unit_type` = bits 1..7 of byte 0; 16–23 = IRAP pictures,
//! 32 = VPS, 33 = SPS, 34 = PPS). Start codes: H.264 Annex B (`00 00 01`, optionally after a `00`).
//!
//! [`FrameSource::compressed_video`]: super::fetch::FrameSource::compressed_video

/// A video codec surgemark can hand to `ffmpeg` as a raw byte stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    H264,
    H265,
}

impl Codec {
    /// The codec of a `format` field (`h264`, `h265`; also `avc`, `hevc`, any case). VP9 and AV1 frames
    /// need a container to be decoded from a pipe and are not read.
    pub fn of_format(format: &str) -> Option<Codec> {
        match format.trim().to_ascii_lowercase().as_str() {
            "h264" | "h.264" | "avc" => Some(Codec::H264),
            "h265" | "h.265" | "hevc" => Some(Codec::H265),
            _ => None,
        }
    }

    /// The ffmpeg demuxer of the raw byte stream.
    pub fn demuxer(self) -> &'static str {
        match self {
            Codec::H264 => "h264",
            Codec::H265 => "hevc",
        }
    }

    fn nal_type(self, header: u8) -> u8 {
        match self {
            Codec::H264 => header & 0x1f,
            Codec::H265 => (header >> 1) & 0x3f,
        }
    }
}

/// The first header byte of every NAL unit in an Annex B byte stream, in order.
fn nal_headers(data: &[u8]) -> impl Iterator<Item = u8> + '_ {
    // A start code is 00 00 01; the header byte follows it.
    data.windows(4)
        .filter(|w| w[0] == 0 && w[1] == 0 && w[2] == 1)
        .map(|w| w[3])
}

/// Whether the frame starts a decodable run: a keyframe (H.264 IDR, H.265 IRAP) that carries its sequence
/// parameter set, so decoding may start here without anything earlier.
pub fn starts_run(codec: Codec, data: &[u8]) -> bool {
    let (mut key, mut sps) = (false, false);
    for h in nal_headers(data) {
        let t = codec.nal_type(h);
        match codec {
            Codec::H264 => {
                key |= t == 5;
                sps |= t == 7;
            }
            Codec::H265 => {
                key |= (16..=23).contains(&t);
                sps |= t == 33;
            }
        }
    }
    key && sps
}

/// Whether the data holds any NAL unit at all (a frame with none is not Annex B).
pub fn has_nal_units(data: &[u8]) -> bool {
    nal_headers(data).next().is_some()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyframes_with_parameter_sets_start_a_run() {
        // H.264: SPS (0x67), PPS (0x68), IDR slice (0x65) with 4- and 3-byte start codes.
        let idr = [
            0, 0, 0, 1, 0x67, 0x42, 0, 0, 1, 0x68, 0xce, 0, 0, 1, 0x65, 0x88, 0x84,
        ];
        assert!(starts_run(Codec::H264, &idr));
        // An IDR slice alone (parameter sets sent once before) does not; nor a P slice (0x41).
        assert!(!starts_run(Codec::H264, &[0, 0, 1, 0x65, 0x88, 0x84]));
        assert!(!starts_run(Codec::H264, &[0, 0, 0, 1, 0x41, 0x9a, 0x02]));
        // H.265: VPS (0x40 0x01), SPS (0x42 0x01), PPS (0x44 0x01), IDR_W_RADL (type 19: 0x26 0x01).
        let irap = [
            0, 0, 0, 1, 0x40, 1, 0, 0, 1, 0x42, 1, 0, 0, 1, 0x44, 1, 0, 0, 1, 0x26, 1, 0xaf,
        ];
        assert!(starts_run(Codec::H265, &irap));
        // TRAIL_R (type 1: 0x02 0x01) is not a keyframe.
        assert!(!starts_run(Codec::H265, &[0, 0, 1, 0x02, 1, 0xd0]));
        // The same bytes read as the other codec mean other NAL types.
        assert!(!starts_run(Codec::H265, &idr));
        assert!(has_nal_units(&idr));
        assert!(!has_nal_units(&[0xff, 0xd8, 0xff, 0xe0, 0, 0x10]));
        assert!(!has_nal_units(&[]));
    }

    #[test]
    fn formats() {
        assert_eq!(Codec::of_format("h264"), Some(Codec::H264));
        assert_eq!(Codec::of_format("H265"), Some(Codec::H265));
        assert_eq!(Codec::of_format("hevc").map(Codec::demuxer), Some("hevc"));
        assert_eq!(Codec::of_format("vp9"), None);
        assert_eq!(Codec::of_format("av1"), None);
    }
}
