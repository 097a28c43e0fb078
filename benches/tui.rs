//! TUI speed: a full frame of a one-hour 200 Hz recording (12 plotted channels, two annotation tracks) on a
//! 200×60 TestBackend, and a keystroke handled plus the frame redrawn.
//! Run: `cargo bench --bench tui`.

use criterion::{Criterion, criterion_group, criterion_main};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::annotate::{Segment, Track, TrackKind};
use surgemark::keymap::{Key, Keymap};
use surgemark::session::{
    Arm, Channel, ChannelRef, Group, GroupChannels, Session, SessionMeta, Stream,
};
use surgemark::tui::app::{App, Config, Event, Opened, Plot};
use surgemark::tui::theme::Theme;
use surgemark::tui::view;

const HZ: f64 = 200.0;
const SECS: f64 = 3600.0;

fn hour_session() -> Session {
    let n = (HZ * SECS) as usize;
    let mut streams = Vec::new();
    for (si, topic) in [
        "/PSM1/measured_cp",
        "/PSM2/measured_cp",
        "/PSM1/measured_cv",
        "/PSM1/body/measured_cf",
    ]
    .iter()
    .enumerate()
    {
        let mut s = Stream::new(*topic, "");
        s.timestamps = (0..n).map(|i| (i as f64 * 1e9 / HZ) as i64).collect();
        for k in 0..3 {
            let values = (0..n)
                .map(|i| ((i as f64) * 1e-3 * (k + 1 + si) as f64).sin())
                .collect();
            s.channels.push(Channel {
                name: format!("c{k}"),
                values,
            });
        }
        streams.push(s);
    }
    let groups = vec![GroupChannels {
        arm: Arm::PSM1,
        group: Group::Position,
        channels: (0..3)
            .map(|c| ChannelRef {
                stream: 0,
                channel: c,
            })
            .collect(),
    }];
    Session {
        meta: SessionMeta {
            id: "Hour".into(),
            task: Some("suturing".into()),
            ..SessionMeta::default()
        },
        streams,
        groups,
        ..Session::default()
    }
}

fn app() -> App {
    let mut app = App::new(
        Keymap::default_keymap(),
        Theme::colored(),
        Vocabularies::builtin(),
        Config::default(),
        vec!["Hour.mcap".into()],
    );
    app.update(Event::Resize(200, 60));
    app.start();
    let mut o = Opened::new(hour_session(), "bench");
    // Two tracks: surgemes every 4 s, force states every 10 s.
    let mut s = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
    s.segments = (0..900)
        .map(|i| {
            Segment::new(
                i * 4_000_000_000,
                (i + 1) * 4_000_000_000,
                format!("G{}", i % 15 + 1),
            )
        })
        .collect();
    let mut f = Track::new("force_states", TrackKind::ForceState, "force_states");
    f.segments = (0..360)
        .map(|i| {
            Segment::new(
                i * 10_000_000_000,
                (i + 1) * 10_000_000_000,
                ["idle", "interaction", "free_motion", "thread_traction"][(i % 4) as usize],
            )
        })
        .collect();
    o.annotation.tracks = vec![s, f];
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(o)),
    });
    let d = app.doc_mut().expect("loaded");
    // 12 channels in four plots of three.
    d.view.plots = (0..4)
        .map(|si| Plot {
            title: format!("stream {si}"),
            channels: (0..3)
                .map(|c| ChannelRef {
                    stream: si,
                    channel: c,
                })
                .collect(),
        })
        .collect();
    app
}

fn bench(c: &mut Criterion) {
    let mut app = app();
    let mut term = Terminal::new(TestBackend::new(200, 60)).expect("test backend");
    c.bench_function("frame 1 h 200 Hz, 12 channels, 2 tracks, 200x60", |b| {
        b.iter(|| {
            term.draw(|f| view::draw(f, &app)).expect("draw");
        })
    });
    // Opening: from App::new to the first frame on screen (the session list with the loading gauge; the loader
    // thread reads the file meanwhile, the UI never waits for it).
    c.bench_function(
        "open: App::new + start + first frame (before data), 200x60",
        |b| {
            let mut t = Terminal::new(TestBackend::new(200, 60)).expect("test backend");
            b.iter(|| {
                let mut a = App::new(
                    Keymap::default_keymap(),
                    Theme::colored(),
                    Vocabularies::builtin(),
                    Config::default(),
                    vec!["Hour.mcap".into()],
                );
                a.update(Event::Resize(200, 60));
                let effects = a.start();
                t.draw(|f| view::draw(f, &a)).expect("draw");
                effects
            })
        },
    );
    let right = Key::parse("<Right>").expect("key").to_event();
    c.bench_function("keystroke (cursor right) + frame", |b| {
        b.iter(|| {
            app.update(Event::Key(right));
            term.draw(|f| view::draw(f, &app)).expect("draw");
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
