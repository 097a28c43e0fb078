//! Shared by the TUI tests: in-memory sessions and an App driven by keys through the real default keymap.

use std::sync::mpsc;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::keymap::{Chord, Keymap};
use surgemark::session::{
    Arm, Channel, ChannelRef, Group, GroupChannels, Session, SessionMeta, Skill, Stream,
};
use surgemark::train::job::{JobEvent, JobOptions, spawn_job};
use surgemark::tui::app::{App, Config, Effect, Event, Opened};
use surgemark::tui::ml::{RetrainRequest, TrainerState, run_retrain};
use surgemark::tui::theme::Theme;

pub const S: i64 = 1_000_000_000;
/// Sessions start at an arbitrary epoch time, as real recordings do.
pub const T0: i64 = 1_700_000_000 * S;

/// A kinematic stream with position x, y, z and a jaw angle at `hz` for `secs` seconds: smooth, deterministic.
fn arm_stream(topic: &str, hz: f64, secs: f64, phase: f64) -> Stream {
    let n = (secs * hz) as usize + 1;
    let mut s = Stream::new(topic, "geometry_msgs/msg/PoseStamped");
    s.timestamps = (0..n).map(|i| T0 + (i as f64 * 1e9 / hz) as i64).collect();
    let t = |i: usize| i as f64 / hz;
    for (k, name) in ["pose.position.x", "pose.position.y", "pose.position.z"]
        .iter()
        .enumerate()
    {
        let values = (0..n)
            .map(|i| {
                0.05 * (0.7 * t(i) + phase + k as f64).sin() + 0.01 * (3.1 * t(i) + k as f64).cos()
            })
            .collect();
        s.channels.push(Channel {
            name: name.to_string(),
            values,
        });
    }
    s
}

/// A session of `secs` seconds: PSM1 and PSM2 positions at `hz`, and a PSM1 force stream when `force`.
pub fn session(id: &str, task: Option<&str>, secs: f64, hz: f64, force: bool) -> Session {
    let mut streams = vec![
        arm_stream("/PSM1/measured_cp", hz, secs, 0.0),
        arm_stream("/PSM2/measured_cp", hz, secs, 1.3),
    ];
    let mut groups = vec![
        GroupChannels {
            arm: Arm::PSM1,
            group: Group::Position,
            channels: (0..3)
                .map(|c| ChannelRef {
                    stream: 0,
                    channel: c,
                })
                .collect(),
        },
        GroupChannels {
            arm: Arm::PSM2,
            group: Group::Position,
            channels: (0..3)
                .map(|c| ChannelRef {
                    stream: 1,
                    channel: c,
                })
                .collect(),
        },
    ];
    if force {
        let mut f = arm_stream("/PSM1/body/measured_cf", hz, secs, 2.0);
        for (c, name) in
            f.channels
                .iter_mut()
                .zip(["wrench.force.x", "wrench.force.y", "wrench.force.z"])
        {
            c.name = name.to_string();
            for v in &mut c.values {
                *v *= 40.0;
            }
        }
        f.schema = "geometry_msgs/msg/WrenchStamped".into();
        streams.push(f);
        groups.push(GroupChannels {
            arm: Arm::PSM1,
            group: Group::Force,
            channels: (0..3)
                .map(|c| ChannelRef {
                    stream: 2,
                    channel: c,
                })
                .collect(),
        });
    }
    Session {
        meta: SessionMeta {
            id: id.to_string(),
            task: task.map(str::to_string),
            surgeon: Some("S1".into()),
            skill: Some(Skill::Expert),
            source: format!("{id}.mcap").into(),
            content_hash: "0".repeat(64),
            warnings: Vec::new(),
            simulated: false,
        },
        streams,
        groups,
        ..Session::default()
    }
}

/// An App with the default keymap and built-in vocabularies, showing `session`, at `w`×`h`.
pub fn app_with(session: Session, w: u16, h: u16, theme: Theme) -> App {
    let km = Keymap::default_keymap();
    let config = Config {
        annotator: "tester".into(),
        reaction_ns: 250_000_000,
        ..Config::default()
    };
    let mut app = App::new(
        km,
        theme,
        Vocabularies::builtin(),
        config,
        vec![format!("{}.mcap", session.meta.id).into()],
    );
    app.update(Event::Resize(w, h));
    let fx = app.start();
    assert!(
        matches!(fx.as_slice(), [Effect::Load { session: 0, .. }]),
        "{fx:?}"
    );
    let opened = Opened::new(session, "tester");
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(opened)),
    });
    app
}

/// A one-minute suturing session at 30 Hz in a 120×40 terminal.
pub fn suturing_app() -> App {
    app_with(
        session("Suturing_T001", Some("suturing"), 60.0, 30.0, false),
        120,
        40,
        Theme::colored(),
    )
}

/// Press keys written in keymap syntax, separated by spaces (`"0 3"` is the two keys 0 and 3). Returns every
/// effect.
pub fn press(app: &mut App, keys: &str) -> Vec<Effect> {
    let chord = Chord::parse(keys).unwrap_or_else(|e| panic!("bad keys {keys:?}: {e}"));
    let mut fx = Vec::new();
    for k in chord.keys() {
        fx.extend(app.update(Event::Key(k.to_event())));
    }
    fx
}

/// Type text into a picker.
pub fn type_text(app: &mut App, text: &str) {
    for c in text.chars() {
        let k = if c == ' ' {
            surgemark::keymap::Key::named(surgemark::keymap::key::Named::Space)
        } else {
            surgemark::keymap::Key::char(c)
        };
        app.update(Event::Key(k.to_event()));
    }
}

/// Put the cursor at `secs` seconds after the session start.
pub fn cursor_at(app: &mut App, secs: f64) {
    let d = app.doc_mut().expect("a session is open");
    d.view.cursor = d.start + (secs * 1e9) as i64;
}

/// Segments of a track as (start s, end s, label), relative to the session start, rounded to ms.
pub fn segments(app: &App, track: &str) -> Vec<(f64, f64, String)> {
    let d = app.doc().expect("a session is open");
    let t = d
        .annotation
        .track(track)
        .unwrap_or_else(|| panic!("no track {track}"));
    t.segments
        .iter()
        .map(|s| {
            (
                ms(d.rel_s(s.start_ns)),
                ms(d.rel_s(s.end_ns)),
                s.label.clone(),
            )
        })
        .collect()
}

fn ms(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

pub fn labels(app: &App, track: &str) -> Vec<String> {
    segments(app, track).into_iter().map(|s| s.2).collect()
}

pub fn message(app: &App) -> String {
    app.message
        .as_ref()
        .map(|m| m.text.clone())
        .unwrap_or_default()
}

/// The cursor in seconds after the session start, rounded to ms.
pub fn cursor_s(app: &App) -> f64 {
    let d = app.doc().expect("a session is open");
    ms(d.rel_s(d.view.cursor))
}

/// Run a retrain job as the runtime does (a real job thread, its events fed to the App) and then
/// every job the App starts after it. Returns the message shown at the end of each job.
pub fn run_jobs(app: &mut App, state: &mut TrainerState, first: RetrainRequest) -> Vec<String> {
    let mut messages = Vec::new();
    let mut next = Some(first);
    while let Some(req) = next.take() {
        let (tx, rx) = mpsc::channel();
        let st = std::mem::replace(
            state,
            TrainerState::new(None, "tester", Vocabularies::builtin()),
        );
        let (stx, srx) = mpsc::channel();
        let handle = spawn_job(
            "retrain",
            JobOptions::default(),
            move |ev| {
                let _ = tx.send(ev);
            },
            move |ctx| {
                let mut st = st;
                let r = run_retrain(&mut st, &req, ctx);
                let _ = stx.send(st);
                r
            },
        )
        .expect("job thread");
        for ev in rx {
            let last = matches!(ev, JobEvent::Finished { .. });
            let fx = app.update(Event::Job(ev));
            if last {
                next = fx.into_iter().find_map(|e| match e {
                    Effect::StartRetrain(r) => Some(r),
                    _ => None,
                });
                break;
            }
        }
        handle.join();
        *state = srx.recv().expect("state back");
        messages.push(message(app));
    }
    messages
}
