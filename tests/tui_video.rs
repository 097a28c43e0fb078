//! The video pane: keys through the real default keymap into `App::update`, frames decoded and drawn
//! as half-blocks exactly as the runtime's player thread does (`video::decode_frame` +
//! `tui::video::render`), fed back as `Event::Frame`. Recordings from tests/fixtures/images (written
//! by Python `mcap` + Pillow).

use crate::tui_support;

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::style::Color;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;
use surgemark::session::load_session;
use surgemark::tui::app::{App, Effect, Event};
use surgemark::tui::theme::Theme;
use surgemark::tui::video::{render, split};
use surgemark::tui::view;
use surgemark::video::player::{FrameReply, FrameRequest, Player};
use surgemark::video::{FrameSource, decode_frame};
use tui_support::{app_with, cursor_at, press};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/images")
        .join(name)
}

fn app_of(file: &str, w: u16, h: u16) -> App {
    let s = load_session(&fixture(file)).unwrap();
    app_with(s, w, h, Theme::colored())
}

/// What the runtime does with a `RequestFrame`: decode on the "player thread" (here, inline) and send
/// the reply back as an event.
fn serve(app: &mut App, fx: Vec<Effect>) -> Vec<FrameRequest> {
    let picker = ratatui_image::picker::Picker::halfblocks();
    let reqs: Vec<FrameRequest> = fx
        .into_iter()
        .filter_map(|e| match e {
            Effect::RequestFrame(r) => Some(r),
            _ => None,
        })
        .collect();
    for r in &reqs {
        let path = match &r.stream.source {
            surgemark::session::images::ImageSource::Mcap { path, .. }
            | surgemark::session::images::ImageSource::Video { path } => path.clone(),
        };
        let result = decode_frame(
            &r.stream,
            r.index,
            &mut FrameSource::new(&path),
            r.origin_ns,
        )
        .map_err(|e| e.to_string())
        .and_then(|img| render(&picker, &img, r.size));
        let more = app.update(Event::Frame(FrameReply {
            session: r.session,
            stream: r.stream.name.clone(),
            index: r.index,
            size: r.size,
            dropped: 0,
            result,
        }));
        assert!(
            !more.iter().any(|e| matches!(e, Effect::RequestFrame(_))),
            "a reply for the wanted frame asks for nothing more"
        );
    }
    reqs
}

fn draw(app: &App) -> Buffer {
    let mut term = Terminal::new(TestBackend::new(app.size.0, app.size.1)).unwrap();
    term.draw(|f| view::draw(f, app)).unwrap();
    term.backend().buffer().clone()
}

fn text(buf: &Buffer) -> String {
    let a = buf.area;
    let mut out = String::new();
    for y in 0..a.height {
        let mut line = String::new();
        for x in 0..a.width {
            line.push_str(buf[(x, y)].symbol());
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

#[test]
fn the_pane_shows_the_frame_at_the_cursor_in_half_blocks() {
    let mut app = app_of("long_jpeg.mcap", 120, 36);
    assert!(!app.video_shown());
    let before = app.columns();
    let fx = press(&mut app, "V");
    assert!(app.video_shown());
    // Wide terminal: the pane sits beside the plots, which get fewer columns.
    let (pane, rest) = split(app.main_area());
    assert!(
        pane.x > 0 && pane.height == app.main_area().height,
        "{pane:?}"
    );
    assert_eq!(app.columns(), before - pane.width as usize);
    assert_eq!(rest.width + pane.width, 120);
    let reqs = serve(&mut app, fx);
    assert_eq!(reqs.len(), 1);
    assert_eq!(reqs[0].index, 0, "the cursor starts at the session start");
    // 5 s in: frame 150 (frames at k/30 s).
    cursor_at(&mut app, 5.0);
    let fx = press(&mut app, "<Right>");
    let reqs = serve(&mut app, fx);
    let want = app
        .video_stream()
        .unwrap()
        .nearest(app.doc().unwrap().view.cursor)
        .unwrap();
    assert_eq!(reqs.last().unwrap().index, want);
    assert!(
        (150..=157).contains(&want),
        "{want}: one column right of 5 s"
    );
    // The same frame again asks for nothing.
    assert!(
        !app.update(Event::Resize(120, 36))
            .iter()
            .any(|e| matches!(e, Effect::RequestFrame(_)))
    );
    let buf = draw(&app);
    let screen = text(&buf);
    assert!(
        screen.contains(&format!("/endoscope/left/compressed · #{want} · ")),
        "{screen}"
    );
    // Half-blocks: the pane's inside is ▀/▄ cells coloured like the frame.
    let inside = surgemark::tui::video::inner(pane);
    let mut blocks = 0;
    let mut colours = std::collections::HashSet::new();
    for y in inside.y..inside.y + inside.height {
        for x in inside.x..inside.x + inside.width {
            let c = &buf[(x, y)];
            if c.symbol() == "▀" || c.symbol() == "▄" {
                blocks += 1;
                if let Color::Rgb(r, g, b) = c.fg {
                    colours.insert((r, g, b));
                }
            }
        }
    }
    assert!(blocks > 200, "{blocks} half-block cells");
    assert!(colours.len() > 20, "{} colours", colours.len());
    insta::assert_snapshot!("video_pane_half_blocks", screen);
}

#[test]
fn a_tall_terminal_puts_the_pane_above_and_streams_are_chosen_like_channels() {
    let mut app = app_of("ros2_raw.mcap", 80, 40);
    let fx = press(&mut app, "V");
    let (pane, rest) = split(app.main_area());
    assert_eq!(pane.y, 1, "above the plots");
    assert_eq!(pane.width, 80);
    assert_eq!(rest.y, pane.y + pane.height);
    assert_eq!(
        app.columns(),
        view::plot_columns(80),
        "plots keep every column"
    );
    let first = serve(&mut app, fx);
    assert_eq!(first[0].stream.name, "/raw/rgb8");
    // g c: the next stream, then around.
    let mut seen = vec!["/raw/rgb8".to_string()];
    for _ in 0..7 {
        let fx = press(&mut app, "g c");
        let r = serve(&mut app, fx);
        seen.push(r[0].stream.name.clone());
    }
    assert_eq!(
        seen,
        [
            "/raw/rgb8",
            "/raw/bgr8",
            "/raw/rgba8",
            "/raw/bgra8",
            "/raw/mono8",
            "/raw/mono16",
            "/raw/mono16_be",
            "/raw/rgb8"
        ]
    );
    let screen = text(&draw(&app));
    assert!(screen.contains("1/7 /raw/rgb8 · #0"), "{screen}");
    // C: the cameras picker, like the channel picker — every stream with its frames, rate and type, the
    // shown one selected; a search and Enter show another, Esc keeps the one shown.
    press(&mut app, "C");
    let screen = text(&draw(&app));
    assert!(screen.contains("cameras (Enter shows it"), "{screen}");
    for name in ["/raw/rgb8", "/raw/bgra8", "/raw/mono16_be"] {
        assert!(screen.contains(name), "{name}:\n{screen}");
    }
    assert!(
        screen.contains("3 frames · 10.0 Hz · sensor_msgs/msg/Image"),
        "{screen}"
    );
    press(&mut app, "<Esc>");
    assert!(app.popup.is_none());
    assert_eq!(app.video.stream, 0);
    press(&mut app, "C");
    tui_support::type_text(&mut app, "mono16_be");
    let fx = press(&mut app, "<Enter>");
    let r = serve(&mut app, fx);
    assert_eq!(r[0].stream.name, "/raw/mono16_be");
    assert!(text(&draw(&app)).contains("7/7 /raw/mono16_be · #0"));
    press(&mut app, "C");
    tui_support::type_text(&mut app, "no such camera");
    press(&mut app, "<Enter>");
    assert!(tui_support::message(&app).contains("no image stream matches"));
    assert_eq!(app.video.stream, 6);
    press(&mut app, "g c");
    // V closes it: the plots get the whole screen back.
    press(&mut app, "V");
    assert!(!app.video_shown());
    assert!(!text(&draw(&app)).contains("/raw/rgb8 ·"));
}

#[test]
fn bad_frames_are_a_message_in_the_pane_and_everything_else_works() {
    let mut app = app_of("bad_images.mcap", 120, 36);
    let fx = press(&mut app, "V");
    serve(&mut app, fx); // /bad/corrupt_jpeg frame 0 is fine
    assert!(app.video.error.is_none());
    cursor_at(&mut app, 0.2);
    let fx = press(&mut app, "<Right>");
    let r = serve(&mut app, fx);
    assert_eq!(r[0].index, 2);
    let e = app.video.error.clone().expect("an error");
    assert!(
        e.starts_with(
            "image stream /bad/corrupt_jpeg, frame 2 at 0.200 s: the jpeg data cannot be decoded"
        ),
        "{e}"
    );
    let screen = text(&draw(&app));
    assert!(
        screen.contains("image stream /bad/corrupt_jpeg, frame 2"),
        "{screen}"
    );
    for (stream, problem) in [
        (
            "/bad/size_mismatch",
            "it needs 2304 bytes, the message has 100",
        ),
        ("/bad/unknown_encoding", "unknown image encoding"),
        ("/bad/unknown_format", "unknown compressed format"),
    ] {
        let fx = press(&mut app, "g c");
        let r = serve(&mut app, fx);
        assert_eq!(r[0].stream.name, stream);
        let e = app.video.error.clone().unwrap_or_default();
        assert!(e.contains(stream) && e.contains(problem), "{e}");
    }
    // The rest of the session works: a segment is marked and the plots draw.
    press(&mut app, "[");
    cursor_at(&mut app, 0.25);
    press(&mut app, "1");
    press(&mut app, "]");
    let segs = tui_support::segments(&app, "surgemes");
    assert_eq!(segs.len(), 1, "{segs:?}");
    assert!(text(&draw(&app)).contains("PSM1 position"));
}

#[test]
fn a_session_without_images_says_so_and_playback_asks_for_new_frames() {
    let mut app = app_with(
        tui_support::session("Suturing_T001", Some("suturing"), 20.0, 30.0, false),
        120,
        36,
        Theme::colored(),
    );
    let fx = press(&mut app, "V");
    assert!(!fx.iter().any(|e| matches!(e, Effect::RequestFrame(_))));
    assert!(!app.video_shown(), "no pane without images");
    assert!(tui_support::message(&app).contains("no image stream"));
    press(&mut app, "C");
    assert!(tui_support::message(&app).contains("no image stream"));

    // Playback at 1×: each tick moves the cursor and asks for the frame there.
    let mut app = app_of("long_jpeg.mcap", 120, 36);
    let fx = press(&mut app, "V");
    serve(&mut app, fx);
    press(&mut app, "p");
    let t0 = std::time::Instant::now();
    app.update(Event::Tick(t0));
    let mut asked = Vec::new();
    for k in 1..=15 {
        let fx = app.update(Event::Tick(t0 + Duration::from_millis(33 * k)));
        asked.extend(serve(&mut app, fx).into_iter().map(|r| r.index));
    }
    assert!(asked.len() >= 12, "{asked:?}");
    assert!(asked.windows(2).all(|w| w[0] < w[1]), "{asked:?}");
    assert!(app.video.frames as usize >= asked.len());
}

#[test]
fn the_player_serves_the_newest_request_and_drops_overtaken_ones() {
    let s = load_session(&fixture("long_jpeg.mcap")).unwrap();
    let stream = std::sync::Arc::new(s.images[0].clone());
    let (tx, rx) = mpsc::channel::<FrameReply<(u32, u32)>>();
    let player = Player::spawn(
        |img, _| {
            // A slow consumer: the requests pile up meanwhile.
            std::thread::sleep(Duration::from_millis(20));
            Ok((img.width(), img.height()))
        },
        move |r| {
            let _ = tx.send(r);
        },
    )
    .unwrap();
    for index in 0..100 {
        assert!(player.request(FrameRequest {
            session: 0,
            stream: stream.clone(),
            index,
            origin_ns: 0,
            size: (40, 20),
        }));
    }
    let mut replies = Vec::new();
    while let Ok(r) = rx.recv_timeout(Duration::from_secs(10)) {
        let last = r.index == 99;
        replies.push(r);
        if last {
            break;
        }
    }
    assert_eq!(
        replies.last().map(|r| r.index),
        Some(99),
        "the newest is served"
    );
    assert!(replies.len() < 100, "overtaken requests are dropped");
    let served: usize = replies.len() + replies.iter().map(|r| r.dropped).sum::<usize>();
    assert_eq!(served, 100, "every request is served or counted as dropped");
    assert!(replies.iter().all(|r| r.result == Ok((64, 48))));
}
