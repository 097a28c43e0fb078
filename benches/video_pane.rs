//! The video pane's work per frame during playback, on a 640×480 endoscope-sized JPEG (the JIGSAWS
//! video size): parse the CDR `sensor_msgs/msg/CompressedImage`, decode the JPEG, and turn it into
//! half-blocks for a 60×30 pane (`tui::video::render`, what the player thread does), then draw it
//! into a buffer (what the UI thread does). Frames per second = 1 / time per frame.
//!
//! `cargo bench --bench video_pane`

use criterion::{Criterion, criterion_group, criterion_main};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::Widget;
use std::hint::black_box;
use surgemark::session::images::{ImageKind, MessageEncoding};
use surgemark::video::decode;

/// A 640×480 frame with smooth shading, edges and sensor noise (compresses like a real scene, not like
/// a flat test card), as a CDR CompressedImage message at JPEG quality 85.
fn message() -> Vec<u8> {
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut noise = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % 17) as i32 - 8
    };
    let img = image::RgbImage::from_fn(640, 480, |x, y| {
        let (fx, fy) = (x as f64 / 640.0, y as f64 / 480.0);
        let tissue = 150.0 + 60.0 * (fx * 9.0).sin() * (fy * 7.0).cos();
        let tool = ((x as i32 - 320).abs() < 18 && y > 200) as i32 * 90;
        let mut v = |base: f64, k: i32| (base as i32 + k + noise()).clamp(0, 255) as u8;
        image::Rgb([
            v(tissue + 40.0, tool),
            v(tissue * 0.55, tool),
            v(tissue * 0.5, tool),
        ])
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85)
        .encode_image(&img)
        .unwrap();
    let mut m = vec![0u8, 1, 0, 0];
    m.extend(0i32.to_le_bytes());
    m.extend(0u32.to_le_bytes());
    m.extend(1u32.to_le_bytes());
    m.push(0); // frame_id ""
    while !(m.len() - 4).is_multiple_of(4) {
        m.push(0);
    }
    m.extend(5u32.to_le_bytes());
    m.extend(b"jpeg\0");
    while !(m.len() - 4).is_multiple_of(4) {
        m.push(0);
    }
    m.extend((jpeg.len() as u32).to_le_bytes());
    m.extend(jpeg);
    m
}

fn bench(c: &mut Criterion) {
    let msg = message();
    let picker = ratatui_image::picker::Picker::halfblocks();
    let mut g = c.benchmark_group("video_pane");
    g.bench_function("decode_640x480_jpeg", |b| {
        b.iter(|| {
            let p = decode::parse(
                black_box(&msg),
                ImageKind::RosCompressed,
                MessageEncoding::Cdr,
            )
            .unwrap();
            decode::to_rgb(&p).unwrap()
        })
    });
    let p = decode::parse(&msg, ImageKind::RosCompressed, MessageEncoding::Cdr).unwrap();
    let rgb = decode::to_rgb(&p).unwrap();
    g.bench_function("halfblocks_60x30", |b| {
        b.iter(|| surgemark::tui::video::render(&picker, black_box(&rgb), (60, 30)).unwrap())
    });
    g.bench_function("frame_decode_render_draw", |b| {
        let mut buf = Buffer::empty(Rect::new(0, 0, 60, 30));
        b.iter(|| {
            let p = decode::parse(
                black_box(&msg),
                ImageKind::RosCompressed,
                MessageEncoding::Cdr,
            )
            .unwrap();
            let rgb = decode::to_rgb(&p).unwrap();
            let img = surgemark::tui::video::render(&picker, &rgb, (60, 30)).unwrap();
            ratatui_image::Image::new(&img.0).render(buf.area, &mut buf);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
