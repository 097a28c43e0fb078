//! The simulated endoscope (`simulate::camera`): every simulated session has a 10 Hz JPEG stream on
//! `/endoscope/left/image_raw/compressed`, one frame per 100 ms of the session; written to MCAP and loaded
//! back its frames decode through `video::decode_frame`; the tool tips are drawn where the camera model
//! projects the recorded PSM positions, the jaws follow the recorded jaw angle, the caption says SIMULATED,
//! and the same seed gives the same JPEG bytes.

use nalgebra::{UnitQuaternion, Vector3};
use surgemark::session::images::{FrameLoc, ImageStream};
use surgemark::session::load_session;
use surgemark::session::mcap::write::{WriteOptions, write_session};
use surgemark::session::{Session, Stream};
use surgemark::simulate::camera::{self, Camera, ToolView};
use surgemark::simulate::{self, Simulated, Task, TrialSpec, protocol};
use surgemark::video::{FrameSource, decode_frame, origin_ns};

fn spec(seed: u64, task: Task, surgeon: &str) -> TrialSpec {
    TrialSpec {
        id: format!("{}_{surgeon}_001", task.name()),
        task,
        surgeon: protocol::surgeon(seed, surgeon),
        seed,
        start_ns: 1_709_542_800_000_000_000,
    }
}

fn camera_stream(s: &Session) -> &ImageStream {
    let cams: Vec<&ImageStream> = s
        .images
        .iter()
        .filter(|i| i.name == camera::TOPIC)
        .collect();
    assert_eq!(cams.len(), 1, "one endoscope stream");
    cams[0]
}

/// Written to MCAP and loaded back (the real writer and reader).
fn written(sim: &Simulated, dir: &std::path::Path) -> (std::path::PathBuf, Session) {
    let path = dir.join(format!("{}.mcap", sim.session.meta.id));
    write_session(&sim.session, &path, WriteOptions::default()).unwrap();
    let back = load_session(&path).unwrap();
    assert!(back.meta.warnings.is_empty(), "{:?}", back.meta.warnings);
    (path, back)
}

fn value(s: &Stream, name: &str, i: usize) -> f64 {
    s.channels.iter().find(|c| c.name == name).unwrap().values[i]
}

/// The recorded tool at the sample taken at `t_ns` (the camera's frames fall on kinematic samples of the
/// bench-top tasks: 10 Hz divides 30 Hz).
fn tool_at(s: &Session, arm: &str, t_ns: i64) -> ToolView {
    let pose = s.stream(&format!("/{arm}/measured_cp")).unwrap();
    let i = pose
        .timestamps
        .binary_search(&t_ns)
        .expect("a sample at the frame time");
    let jaw = s.stream(&format!("/{arm}/jaw/measured_js")).unwrap();
    let q = nalgebra::Quaternion::new(
        value(pose, "pose.orientation.w", i),
        value(pose, "pose.orientation.x", i),
        value(pose, "pose.orientation.y", i),
        value(pose, "pose.orientation.z", i),
    );
    ToolView {
        tip: Vector3::new(
            value(pose, "pose.position.x", i),
            value(pose, "pose.position.y", i),
            value(pose, "pose.position.z", i),
        ),
        orientation: UnitQuaternion::from_quaternion(q),
        jaw: value(jaw, "position[0]", i),
    }
}

fn luma(p: [u8; 3]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

/// PSM1's tip dot after JPEG: yellow (red and green high, blue low).
fn is_yellow(p: [u8; 3]) -> bool {
    let [r, g, b] = p.map(|c| c as f64);
    (r + g) / 2.0 - b > 110.0 && g > 140.0
}

/// PSM2's: cyan.
fn is_cyan(p: [u8; 3]) -> bool {
    let [r, g, b] = p.map(|c| c as f64);
    (g + b) / 2.0 - r > 100.0 && b > 150.0
}

#[test]
fn every_session_has_a_10_hz_camera_one_frame_per_period() {
    for (task, who) in [
        (Task::Suturing, "E1"),
        (Task::NeedlePassing, "N1"),
        (Task::KnotTying, "I1"),
        (Task::ReconstructiveSuturing, "R1"),
    ] {
        let sim = simulate::simulate(&spec(4, task, who));
        let s = &sim.session;
        let cam = camera_stream(s);
        assert_eq!(cam.schema, "sensor_msgs/msg/CompressedImage");
        let rate = cam.rate_hz();
        // (n − 1) / (last − first) in floating point: 10 Hz within rounding.
        assert!(
            (10.0 - 1e-9..=30.0).contains(&rate),
            "{}: {rate} Hz",
            task.name()
        );
        assert!((rate - camera::RATE_HZ).abs() < 1e-9, "{rate}");
        // One frame per 100 ms from the first sample to the last, exactly on the period.
        let (start, end) = s.time_range().unwrap();
        let n = ((end - start) / camera::PERIOD_NS + 1) as usize;
        assert_eq!(cam.frames.len(), n, "{}", task.name());
        for (j, f) in cam.frames.iter().enumerate() {
            assert_eq!(f.time_ns, start + j as i64 * 100_000_000);
            assert!(matches!(f.loc, FrameLoc::Inline(_)));
        }
        assert!(end - cam.frames[n - 1].time_ns < 100_000_000);
        // The images do not change the session's span (the data streams set it).
        assert_eq!(
            s.time_range(),
            simulate::simulate_kinematics(&spec(4, task, who))
                .session
                .time_range()
        );
        assert!(
            s.meta.simulated && s.meta.warnings.is_empty(),
            "{:?}",
            s.meta.warnings
        );
    }
}

#[test]
fn the_camera_leaves_kinematics_and_ground_truth_unchanged() {
    for task in [Task::Suturing, Task::ReconstructiveSuturing] {
        let with = simulate::simulate(&spec(8, task, "E2"));
        let without = simulate::simulate_kinematics(&spec(8, task, "E2"));
        assert_eq!(with.session.streams, without.session.streams);
        assert_eq!(with.annotation, without.annotation);
        assert!(without.session.images.is_empty());
        assert_eq!(with.session.images.len(), 1);
    }
}

#[test]
fn frames_decode_after_writing_and_loading() {
    let dir = tempfile::tempdir().unwrap();
    for (task, who) in [
        (Task::KnotTying, "E1"),
        (Task::ReconstructiveSuturing, "R3"),
    ] {
        let sim = simulate::simulate(&spec(2, task, who));
        let (path, back) = written(&sim, dir.path());
        let a = camera_stream(&sim.session);
        let b = camera_stream(&back);
        let times = |s: &ImageStream| s.frames.iter().map(|f| f.time_ns).collect::<Vec<_>>();
        assert_eq!(times(a), times(b));
        let origin = origin_ns(&back);
        let mut src = FrameSource::new(&path);
        let mut mem = FrameSource::new(&path);
        let n = b.frames.len();
        for j in (0..n).step_by(37).chain([n - 1]) {
            let img = decode_frame(b, j, &mut src, origin).unwrap();
            assert_eq!((img.width(), img.height()), (camera::WIDTH, camera::HEIGHT));
            // The file holds the simulator's message byte for byte, so both decode to the same pixels.
            let FrameLoc::Inline(msg) = &a.frames[j].loc else {
                unreachable!()
            };
            assert_eq!(&src.message(&b.frames[j].loc).unwrap()[..], &msg[..]);
            assert_eq!(
                img,
                decode_frame(a, j, &mut mem, origin).unwrap(),
                "frame {j}"
            );
        }
    }
}

#[test]
fn tool_tips_are_drawn_where_the_camera_projects_them() {
    let dir = tempfile::tempdir().unwrap();
    let sim = simulate::simulate(&spec(3, Task::Suturing, "E2"));
    let (path, s) = written(&sim, dir.path());
    let cam = camera_stream(&s);
    let model = Camera::endoscope();
    let (bx0, by0, bx1, by1) = camera::caption_box();
    let origin = origin_ns(&s);
    let mut src = FrameSource::new(&path);
    let inside = |p: (u32, u32)| {
        p.0 >= 3
            && p.1 >= 3
            && p.0 + 3 < camera::WIDTH
            && p.1 + 3 < camera::HEIGHT
            && !(p.0 < bx1 + 3 && p.1 < by1 + 3 && p.0 + 3 >= bx0 && p.1 + 3 >= by0)
    };
    let dist = |a: (u32, u32), b: (u32, u32)| {
        ((a.0 as f64 - b.0 as f64).powi(2) + (a.1 as f64 - b.1 as f64).powi(2)).sqrt()
    };
    let mut checked = [Vec::new(), Vec::new()];
    for (j, f) in cam.frames.iter().enumerate().step_by(7) {
        let tools = [
            tool_at(&s, "PSM1", f.time_ns),
            tool_at(&s, "PSM2", f.time_ns),
        ];
        let (Some(p1), Some(p2)) = (model.pixel(&tools[0].tip), model.pixel(&tools[1].tip)) else {
            continue;
        };
        if !inside(p1) || !inside(p2) || dist(p1, p2) < 10.0 {
            continue;
        }
        let img = decode_frame(cam, j, &mut src, origin).unwrap();
        assert!(
            is_yellow(img.get_pixel(p1.0, p1.1).0),
            "frame {j}: PSM1 at {p1:?} is {:?}",
            img.get_pixel(p1.0, p1.1).0
        );
        assert!(
            is_cyan(img.get_pixel(p2.0, p2.1).0),
            "frame {j}: PSM2 at {p2:?} is {:?}",
            img.get_pixel(p2.0, p2.1).0
        );
        checked[0].push((j, p1));
        checked[1].push((j, p2));
    }
    assert!(
        checked[0].len() >= 20,
        "{} frames with both tips in view",
        checked[0].len()
    );
    // The tip moves as the recorded position does: two frames whose projected tips are far apart, each
    // yellow at its own place and not at the other's.
    let (ja, pa) = checked[0][0];
    let (jb, pb) = *checked[0]
        .iter()
        .max_by(|x, y| dist(x.1, pa).total_cmp(&dist(y.1, pa)))
        .unwrap();
    assert!(dist(pa, pb) > 15.0, "{pa:?} {pb:?}");
    let a = decode_frame(cam, ja, &mut src, origin).unwrap();
    let b = decode_frame(cam, jb, &mut src, origin).unwrap();
    assert!(is_yellow(a.get_pixel(pa.0, pa.1).0) && is_yellow(b.get_pixel(pb.0, pb.1).0));
    assert!(!is_yellow(a.get_pixel(pb.0, pb.1).0) && !is_yellow(b.get_pixel(pa.0, pa.1).0));
}

#[test]
fn jaws_are_drawn_with_the_recorded_jaw_angle() {
    let dir = tempfile::tempdir().unwrap();
    let sim = simulate::simulate(&spec(3, Task::NeedlePassing, "E1"));
    let (path, s) = written(&sim, dir.path());
    let cam = camera_stream(&s);
    let model = Camera::endoscope();
    let origin = origin_ns(&s);
    let mut src = FrameSource::new(&path);
    let port = Vector3::from(camera::PORTS[0]);
    // PSM1's jaw ends at the recorded angle are dark (the jaws) when the jaw is open; when it is closed, the
    // places the ends would have at 0.9 rad show the pad (the closed jaws lie along the axis between them).
    let (mut open, mut closed) = (Vec::new(), Vec::new());
    for (j, f) in cam.frames.iter().enumerate() {
        let t = tool_at(&s, "PSM1", f.time_ns);
        let other = tool_at(&s, "PSM2", f.time_ns);
        if (t.tip - other.tip).norm() < 0.03 || !(t.jaw > 0.6 || t.jaw < 0.12) {
            continue;
        }
        let angle = if t.jaw > 0.6 { t.jaw } else { 0.9 };
        let ends = camera::jaw_ends(&model, &ToolView { jaw: angle, ..t }, &port);
        let (Some(e0), Some(e1)) = (model.pixel(&ends[0]), model.pixel(&ends[1])) else {
            continue;
        };
        let img = decode_frame(cam, j, &mut src, origin).unwrap();
        let l = (luma(img.get_pixel(e0.0, e0.1).0) + luma(img.get_pixel(e1.0, e1.1).0)) / 2.0;
        if t.jaw > 0.6 {
            open.push(l)
        } else {
            closed.push(l)
        }
    }
    assert!(
        open.len() >= 5 && closed.len() >= 5,
        "{} open, {} closed frames",
        open.len(),
        closed.len()
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&open) < 95.0,
        "open jaws: mean luma {} at their ends",
        mean(&open)
    );
    assert!(
        mean(&closed) > 120.0,
        "closed jaws: mean luma {} off the axis",
        mean(&closed)
    );
}

#[test]
fn every_frame_is_captioned_simulated() {
    let dir = tempfile::tempdir().unwrap();
    let sim = simulate::simulate(&spec(6, Task::Suturing, "N1"));
    let (path, s) = written(&sim, dir.path());
    let cam = camera_stream(&s);
    let origin = origin_ns(&s);
    let mut src = FrameSource::new(&path);
    let strokes = camera::caption_pixels();
    let (x0, y0, x1, y1) = camera::caption_box();
    let n = cam.frames.len();
    for j in (0..n).step_by(101).chain([n - 1]) {
        let img = decode_frame(cam, j, &mut src, origin).unwrap();
        let on: Vec<f64> = strokes
            .iter()
            .map(|&(x, y)| luma(img.get_pixel(x, y).0))
            .collect();
        let off: Vec<f64> = (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|p| !strokes.contains(p))
            .map(|(x, y)| luma(img.get_pixel(x, y).0))
            .collect();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!(mean(&on) > 150.0, "frame {j}: strokes {}", mean(&on));
        assert!(mean(&off) < 70.0, "frame {j}: box {}", mean(&off));
        // Every stroke pixel is brighter than the box around it.
        let bright = on.iter().filter(|&&l| l > 100.0).count();
        assert!(
            bright as f64 >= 0.9 * on.len() as f64,
            "frame {j}: {bright} of {}",
            on.len()
        );
    }
}

#[test]
fn same_seed_same_jpeg_bytes_other_seed_other_pictures() {
    let a = simulate::simulate(&spec(9, Task::KnotTying, "E1"));
    let b = simulate::simulate(&spec(9, Task::KnotTying, "E1"));
    let c = simulate::simulate(&spec(10, Task::KnotTying, "E1"));
    let bytes = |s: &Simulated| -> Vec<Vec<u8>> {
        camera_stream(&s.session)
            .frames
            .iter()
            .map(|f| match &f.loc {
                FrameLoc::Inline(b) => b.to_vec(),
                other => panic!("{other:?}"),
            })
            .collect()
    };
    assert_eq!(bytes(&a), bytes(&b));
    let (fa, fc) = (bytes(&a), bytes(&c));
    let differ = fa.iter().zip(&fc).filter(|(x, y)| x != y).count();
    assert!(
        differ * 10 > fa.len().min(fc.len()) * 9,
        "{differ} of {} frames differ",
        fa.len()
    );
}
