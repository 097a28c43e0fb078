//! write_session → load_session gives back the same streams, channel names, bit-identical values and timestamps,
//! for every compression × chunked/unchunked.

use surgemark::session::mcap::{Compression, WriteOptions, write_session};
use surgemark::session::{Arm, Channel, Group, Session, Stream, load_session};

fn stream(topic: &str, names: &[String], n: usize, t0: i64, period: i64, seed: u64) -> Stream {
    let mut s = Stream::new(topic, "");
    s.timestamps = (0..n as i64).map(|i| t0 + i * period).collect();
    // Deterministic, non-trivial values (full mantissas), with a NaN and infinities mixed in.
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    s.channels = names
        .iter()
        .map(|name| Channel {
            name: name.clone(),
            values: (0..n)
                .map(|i| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    match (i + name.len()) % 97 {
                        5 => f64::NAN,
                        11 => f64::NEG_INFINITY,
                        _ => (x as f64 / u64::MAX as f64 - 0.5) * 0.3,
                    }
                })
                .collect(),
        })
        .collect();
    s
}

fn names(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

fn joint_names(n: usize) -> Vec<String> {
    let mut v = Vec::new();
    for f in ["position", "velocity", "effort"] {
        for i in 0..n {
            v.push(format!("{f}[{i}]"));
        }
    }
    v
}

/// A session like the simulator's dVRK output, plus a stream no standard type fits.
fn dvrk_session() -> Session {
    let t0 = 1_700_000_000_123_456_789;
    let p = 5_000_000; // 200 Hz
    let mut s = Session::default();
    s.streams.push(stream(
        "/PSM1/measured_cp",
        &names(&[
            "pose.position.x",
            "pose.position.y",
            "pose.position.z",
            "pose.orientation.x",
            "pose.orientation.y",
            "pose.orientation.z",
            "pose.orientation.w",
        ]),
        300,
        t0,
        p,
        1,
    ));
    s.streams.push(stream(
        "/PSM1/measured_cv",
        &names(&[
            "twist.linear.x",
            "twist.linear.y",
            "twist.linear.z",
            "twist.angular.x",
            "twist.angular.y",
            "twist.angular.z",
        ]),
        300,
        t0 + 1,
        p,
        2,
    ));
    s.streams.push(stream(
        "/PSM1/body/measured_cf",
        &names(&[
            "wrench.force.x",
            "wrench.force.y",
            "wrench.force.z",
            "wrench.torque.x",
            "wrench.torque.y",
            "wrench.torque.z",
        ]),
        300,
        t0 + 2,
        p,
        3,
    ));
    s.streams.push(stream(
        "/PSM1/jaw/measured_js",
        &names(&["position[0]", "velocity[0]", "effort[0]"]),
        300,
        t0 + 3,
        p,
        4,
    ));
    s.streams.push(stream(
        "/MTML/gripper/measured_js",
        &names(&["position[0]", "velocity[0]", "effort[0]"]),
        300,
        t0 + 4,
        p,
        5,
    ));
    s.streams
        .push(stream("/PSM1/measured_js", &joint_names(6), 300, t0, p, 6));
    s.streams.push(stream(
        "/MTMR/measured_cp",
        &names(&[
            "transform.translation.x",
            "transform.translation.y",
            "transform.translation.z",
            "transform.rotation.x",
            "transform.rotation.y",
            "transform.rotation.z",
            "transform.rotation.w",
        ]),
        120,
        t0 + 7,
        3 * p,
        7,
    ));
    s.streams.push(stream(
        "/tissue/state",
        &names(&[
            "Contact Depth (mm)",
            "contact.x",
            "contact.y",
            "q[0]",
            "header.seq",
            "contact",
            "9lives",
        ]),
        50,
        t0 + 11,
        7 * p,
        8,
    ));
    // A stream with no messages keeps its topic.
    s.streams.push(stream(
        "/PSM2/measured_cv",
        &names(&["twist.linear.x"]),
        0,
        t0,
        p,
        9,
    ));
    s
}

fn assert_same(written: &Session, read: &Session) {
    assert_eq!(
        read.streams.len(),
        written.streams.len(),
        "warnings: {:?}",
        read.meta.warnings
    );
    for w in &written.streams {
        let r = read
            .stream(&w.topic)
            .unwrap_or_else(|| panic!("stream {} missing", w.topic));
        assert_eq!(r.timestamps, w.timestamps, "{}", w.topic);
        let mut wn: Vec<&str> = w.channels.iter().map(|c| c.name.as_str()).collect();
        let mut rn: Vec<&str> = r.channels.iter().map(|c| c.name.as_str()).collect();
        wn.sort();
        rn.sort();
        assert_eq!(rn, wn, "{}", w.topic);
        for wc in &w.channels {
            let Some(rc) = r.channel(&wc.name) else {
                assert!(w.is_empty(), "{}/{} missing", w.topic, wc.name);
                continue;
            };
            assert_eq!(rc.values.len(), wc.values.len());
            for (i, (a, b)) in wc.values.iter().zip(&rc.values).enumerate() {
                assert_eq!(
                    a.to_bits(),
                    b.to_bits(),
                    "{}/{} value {i}: wrote {a}, read {b}",
                    w.topic,
                    wc.name
                );
            }
        }
    }
}

#[test]
fn round_trip_all_compressions_chunked_and_unchunked() {
    let session = dvrk_session();
    let dir = tempfile::tempdir().unwrap();
    for compression in [Compression::None, Compression::Zstd, Compression::Lz4] {
        for chunked in [true, false] {
            let path = dir
                .path()
                .join(format!("rt_{compression:?}_{chunked}.mcap"));
            write_session(
                &session,
                &path,
                WriteOptions {
                    compression,
                    chunked,
                    ..WriteOptions::default()
                },
            )
            .unwrap();
            let read = load_session(&path).unwrap();
            assert!(
                read.meta.warnings.is_empty(),
                "{compression:?} chunked={chunked}: {:?}",
                read.meta.warnings
            );
            assert_same(&session, &read);
            assert_eq!(read.meta.id, format!("rt_{compression:?}_{chunked}"));
            assert_eq!(read.meta.content_hash.len(), 64);
        }
    }
}

#[test]
fn standard_types_and_channel_order() {
    let session = dvrk_session();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("types.mcap");
    write_session(&session, &path, WriteOptions::default()).unwrap();
    let read = load_session(&path).unwrap();
    let schema = |t: &str| read.stream(t).unwrap().schema.clone();
    assert_eq!(schema("/PSM1/measured_cp"), "geometry_msgs/msg/PoseStamped");
    assert_eq!(
        schema("/PSM1/measured_cv"),
        "geometry_msgs/msg/TwistStamped"
    );
    assert_eq!(
        schema("/PSM1/body/measured_cf"),
        "geometry_msgs/msg/WrenchStamped"
    );
    assert_eq!(
        schema("/PSM1/jaw/measured_js"),
        "sensor_msgs/msg/JointState"
    );
    assert_eq!(
        schema("/MTMR/measured_cp"),
        "geometry_msgs/msg/TransformStamped"
    );
    assert_eq!(schema("/tissue/state"), "surgemark_msgs/msg/TissueState");
    // Standard types come back in definition order.
    let js: Vec<String> = read
        .stream("/PSM1/measured_js")
        .unwrap()
        .channels
        .iter()
        .map(|c| c.name.clone())
        .collect();
    assert_eq!(js, joint_names(6));
    // Groups are found from the dVRK topics.
    let pos = read.group(Arm::PSM1, Group::Position).unwrap();
    assert_eq!(pos.channels.len(), 3);
    assert!(read.group(Arm::MTML, Group::Jaw).is_some());
    assert!(read.group(Arm::MTMR, Group::Orientation).is_some());
    assert_eq!(
        read.group(Arm::PSM1, Group::JointPosition)
            .unwrap()
            .channels
            .len(),
        6
    );
}

#[test]
fn writer_rejects_negative_times_and_ragged_channels() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Session::default();
    let mut st = stream("/x", &names(&["a"]), 3, 0, 1, 1);
    st.timestamps[1] = -5;
    s.streams.push(st);
    let e = write_session(&s, &dir.path().join("a.mcap"), WriteOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("message 1 has timestamp -5 ns"),
        "{e}"
    );
    s.streams[0].timestamps[1] = 1;
    s.streams[0].channels[0].values.pop();
    let e = write_session(&s, &dir.path().join("a.mcap"), WriteOptions::default()).unwrap_err();
    assert!(
        e.to_string()
            .contains("channel a has 2 values for 3 timestamps"),
        "{e}"
    );
    assert!(!dir.path().join("a.mcap").exists());
}

#[test]
fn sessions_starting_at_time_zero_round_trip_without_warnings() {
    // JIGSAWS imports and simulations start at t = 0 (30 Hz frames here).
    let mut s = Session::default();
    let mut st = stream(
        "/PSM1/measured_cv",
        &names(&[
            "twist.linear.x",
            "twist.linear.y",
            "twist.linear.z",
            "twist.angular.x",
            "twist.angular.y",
            "twist.angular.z",
        ]),
        200,
        0,
        33_333_333,
        3,
    );
    st.timestamps[199] = 3 * 3_600_000_000_000; // a last frame 3 h in: time 0 stays
    s.streams.push(st);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("zero.mcap");
    write_session(&s, &path, WriteOptions::default()).unwrap();
    let read = load_session(&path).unwrap();
    assert_eq!(read.streams[0].timestamps, s.streams[0].timestamps);
    assert_eq!(read.streams[0].timestamps[0], 0);
    assert_eq!(read.meta.warnings.len(), 1, "{:?}", read.meta.warnings);
    assert!(read.meta.warnings[0].contains("1 gaps longer than 100× the median period"));
}

#[test]
fn session_metadata_round_trips_through_summary_and_linear_scan() {
    use surgemark::session::Skill;
    let mut s = dvrk_session();
    s.meta.id = "trial_7".into();
    s.meta.task = Some("suturing".into());
    s.meta.surgeon = Some("E3".into());
    s.meta.skill = Some(Skill::Intermediate);
    s.meta.simulated = true;
    let dir = tempfile::tempdir().unwrap();
    for chunked in [true, false] {
        let path = dir.path().join(format!("meta_{chunked}.mcap"));
        let opts = WriteOptions {
            compression: Compression::Zstd,
            chunked,
            ..WriteOptions::default()
        };
        write_session(&s, &path, opts).unwrap();
        let r = load_session(&path).unwrap();
        assert!(r.meta.warnings.is_empty(), "{:?}", r.meta.warnings);
        assert_eq!(
            r.meta.id,
            format!("meta_{chunked}"),
            "the id stays the file stem"
        );
        assert_eq!(r.meta.task.as_deref(), Some("suturing"));
        assert_eq!(r.meta.surgeon.as_deref(), Some("E3"));
        assert_eq!(r.meta.skill, Some(Skill::Intermediate));
        assert!(r.meta.simulated, "chunked={chunked}");
    }
    // A session that is not simulated is not marked so, and a file without metadata loads with none.
    let mut real = dvrk_session();
    real.meta.task = Some("knot_tying".into());
    let path = dir.path().join("real.mcap");
    write_session(&real, &path, WriteOptions::default()).unwrap();
    let r = load_session(&path).unwrap();
    assert!(!r.meta.simulated);
    assert_eq!(r.meta.task.as_deref(), Some("knot_tying"));
    assert_eq!(r.meta.skill, None);
    let bare = dir.path().join("bare.mcap");
    write_session(&dvrk_session(), &bare, WriteOptions::default()).unwrap();
    let r = load_session(&bare).unwrap();
    assert_eq!((r.meta.task.clone(), r.meta.simulated), (None, false));
}

/// A session with an image stream held in memory (CDR `sensor_msgs/msg/CompressedImage`, as the simulator
/// makes them): three PNG frames (lossless) and two JPEG frames of a pattern, next to a pose stream.
fn session_with_images() -> (Session, Vec<image::RgbImage>) {
    use std::sync::Arc;
    use surgemark::session::images::{
        FrameLoc, FrameRef, ImageKind, ImageSource, ImageStream, MessageEncoding,
    };
    use surgemark::session::mcap::write::compressed_image_message;
    let t0 = 1_700_000_000_000_000_000i64;
    let mut s = Session::default();
    s.streams.push(stream(
        "/PSM1/measured_cp",
        &names(&[
            "pose.position.x",
            "pose.position.y",
            "pose.position.z",
            "pose.orientation.x",
            "pose.orientation.y",
            "pose.orientation.z",
            "pose.orientation.w",
        ]),
        60,
        t0,
        10_000_000,
        3,
    ));
    let mut pictures = Vec::new();
    let mut frames = Vec::new();
    for i in 0..5u32 {
        let img = image::RgbImage::from_fn(24, 16, |x, y| {
            image::Rgb([
                (9 * x + 50 * i) as u8,
                (13 * y) as u8,
                (x * y + 7 * i) as u8,
            ])
        });
        let (format, fmt) = if i < 3 {
            ("png", image::ImageFormat::Png)
        } else {
            ("jpeg", image::ImageFormat::Jpeg)
        };
        let mut bytes = std::io::Cursor::new(Vec::new());
        img.write_to(&mut bytes, fmt).unwrap();
        let t = t0 + i as i64 * 100_000_000 + 5;
        let msg = compressed_image_message(t, "cam_optical", format, bytes.get_ref());
        frames.push(FrameRef {
            time_ns: t,
            loc: FrameLoc::Inline(Arc::from(msg)),
        });
        pictures.push(img);
    }
    s.images.push(ImageStream {
        name: "/cam/image_raw/compressed".into(),
        schema: "sensor_msgs/msg/CompressedImage".into(),
        source: ImageSource::Mcap {
            path: Default::default(),
            kind: ImageKind::RosCompressed,
            encoding: MessageEncoding::Cdr,
        },
        frames,
    });
    (s, pictures)
}

#[test]
fn image_streams_in_memory_round_trip() {
    use surgemark::video::{FrameSource, decode_frame, origin_ns};
    let (session, pictures) = session_with_images();
    let dir = tempfile::tempdir().unwrap();
    for (compression, chunked) in [
        (Compression::Zstd, true),
        (Compression::Lz4, true),
        (Compression::None, false),
    ] {
        let path = dir
            .path()
            .join(format!("img_{compression:?}_{chunked}.mcap"));
        let opts = WriteOptions {
            compression,
            chunked,
            ..WriteOptions::default()
        };
        write_session(&session, &path, opts).unwrap();
        let read = load_session(&path).unwrap();
        assert!(read.meta.warnings.is_empty(), "{:?}", read.meta.warnings);
        assert_same(&session, &read);
        assert_eq!(read.images.len(), 1);
        let (a, b) = (&session.images[0], &read.images[0]);
        assert_eq!(
            (b.name.as_str(), b.schema.as_str()),
            (a.name.as_str(), a.schema.as_str())
        );
        let times = |s: &surgemark::session::images::ImageStream| {
            s.frames.iter().map(|f| f.time_ns).collect::<Vec<_>>()
        };
        assert_eq!(times(a), times(b));
        let origin = origin_ns(&read);
        let mut file = FrameSource::new(&path);
        let mut mem = FrameSource::new(&path);
        for (j, want) in pictures.iter().enumerate() {
            let got = decode_frame(b, j, &mut file, origin).unwrap();
            // The same bytes as in memory, so the same pixels; PNG frames are the pattern exactly.
            assert_eq!(
                got,
                decode_frame(a, j, &mut mem, origin).unwrap(),
                "frame {j}"
            );
            if j < 3 {
                assert_eq!(&got, want, "frame {j}");
            } else {
                assert_eq!(got.dimensions(), want.dimensions());
            }
        }
    }
    // An image stream in memory that is not a CDR CompressedImage is refused, naming it.
    let mut bad = session.clone();
    if let surgemark::session::images::ImageSource::Mcap { kind, .. } = &mut bad.images[0].source {
        *kind = surgemark::session::images::ImageKind::RosRaw;
    }
    let e = write_session(&bad, &dir.path().join("bad.mcap"), WriteOptions::default()).unwrap_err();
    assert!(
        e.to_string()
            .contains("image stream /cam/image_raw/compressed"),
        "{e}"
    );
    assert!(!dir.path().join("bad.mcap").exists());
}
