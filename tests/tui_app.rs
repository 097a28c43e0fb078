//! `App::update` driven by key events through the real default keymap, without a terminal: the resulting
//! annotations, effects and messages.

use crate::tui_support;

use std::time::{Duration, Instant};
use surgemark::annotate::journal::JournalOp;
use surgemark::annotate::{Edit, FORCE_TRACK, SURGEME_TRACK};
use surgemark::keymap::Mode;
use surgemark::tui::app::{Effect, Event, MessageKind, Opened, Popup};
use surgemark::tui::theme::Theme;
use tui_support::*;

const TEMPLATE: [&str; 4] = ["G2", "G3", "G6", "G4"];

#[test]
fn template_mode_marks_a_full_sixteen_surgeme_suturing_trial() {
    let mut app = suturing_app();
    press(&mut app, "t");
    assert_eq!(app.mode(), Mode::Template);
    // 17 marks: the start of the first surgeme, then the end of each.
    for k in 0..=16 {
        cursor_at(&mut app, 2.0 + 3.0 * k as f64);
        press(&mut app, "<Enter>");
    }
    let got = segments(&app, SURGEME_TRACK);
    assert_eq!(got.len(), 16);
    for (k, (s, e, l)) in got.iter().enumerate() {
        assert_eq!(
            (*s, *e),
            (2.0 + 3.0 * k as f64, 5.0 + 3.0 * k as f64),
            "segment {k}"
        );
        assert_eq!(l, TEMPLATE[k % 4], "segment {k}");
    }
    assert!(
        message(&app).contains("template complete"),
        "{}",
        message(&app)
    );
    // A further mark is refused: the template is done.
    cursor_at(&mut app, 55.0);
    press(&mut app, "<Enter>");
    assert_eq!(
        app.message.as_ref().map(|m| m.kind),
        Some(MessageKind::Error)
    );
    assert_eq!(segments(&app, SURGEME_TRACK).len(), 16);
    press(&mut app, "<Esc>");
    assert_eq!(app.mode(), Mode::Normal);
}

#[test]
fn template_skip_and_out_of_template_inserts() {
    let mut app = suturing_app();
    press(&mut app, "t");
    cursor_at(&mut app, 1.0);
    press(&mut app, "<Enter>"); // start of G2
    // An out-of-template G8 by its label key: the open segment becomes G8, the template waits at G2.
    press(&mut app, "8");
    cursor_at(&mut app, 2.0);
    press(&mut app, "<Enter>");
    cursor_at(&mut app, 4.0);
    press(&mut app, "<Enter>"); // G2
    press(&mut app, "s"); // skip G3
    cursor_at(&mut app, 6.0);
    press(&mut app, "<Enter>"); // G6
    // Insert through the picker: i, type, Enter.
    press(&mut app, "i");
    assert_eq!(app.mode(), Mode::Picker);
    type_text(&mut app, "G9");
    press(&mut app, "<Enter>");
    cursor_at(&mut app, 7.5);
    press(&mut app, "<Enter>"); // G9 (inserted)
    cursor_at(&mut app, 9.0);
    press(&mut app, "<Enter>"); // G4
    assert_eq!(
        segments(&app, SURGEME_TRACK),
        vec![
            (1.0, 2.0, "G8".to_string()),
            (2.0, 4.0, "G2".to_string()),
            (4.0, 6.0, "G6".to_string()),
            (6.0, 7.5, "G9".to_string()),
            (7.5, 9.0, "G4".to_string()),
        ]
    );
    // The template now waits at the second throw.
    let m = app.doc().unwrap().marker.clone().unwrap();
    assert_eq!(m.template_label(), Some("G2"));
    assert_eq!(m.next, 4);
}

#[test]
fn undo_in_template_mode_steps_the_template_back() {
    let mut app = suturing_app();
    press(&mut app, "t");
    for (k, t) in [1.0, 2.0, 3.0, 4.0].iter().enumerate() {
        cursor_at(&mut app, *t);
        press(&mut app, "<Enter>");
        let _ = k;
    }
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G2", "G3", "G6"]);
    press(&mut app, "u");
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G2", "G3"]);
    // Marking again gives G6 again, from the restored boundary at 3 s.
    cursor_at(&mut app, 3.5);
    press(&mut app, "<Enter>");
    assert_eq!(
        segments(&app, SURGEME_TRACK)[2],
        (3.0, 3.5, "G6".to_string())
    );
}

#[test]
fn begin_and_end_marks_make_a_labelled_segment_exclusive() {
    let mut app = suturing_app();
    cursor_at(&mut app, 10.0);
    press(&mut app, "[");
    assert!(
        message(&app).contains("begin mark at 10.000 s"),
        "{}",
        message(&app)
    );
    cursor_at(&mut app, 20.0);
    // No label chosen yet: the picker opens; choose G1 by fuzzy search.
    press(&mut app, "]");
    assert_eq!(app.mode(), Mode::Picker);
    type_text(&mut app, "reaching right");
    press(&mut app, "<Enter>");
    assert_eq!(
        segments(&app, SURGEME_TRACK),
        vec![(10.0, 20.0, "G1".to_string())]
    );
    // The next segment takes the label key pressed with the begin mark pending, and splits what it overlaps.
    cursor_at(&mut app, 14.0);
    press(&mut app, "[");
    press(&mut app, "5");
    cursor_at(&mut app, 16.0);
    press(&mut app, "]");
    assert_eq!(
        segments(&app, SURGEME_TRACK),
        vec![
            (10.0, 14.0, "G1".to_string()),
            (14.0, 16.0, "G5".to_string()),
            (16.0, 20.0, "G1".to_string())
        ]
    );
    let d = app.doc().unwrap();
    assert_eq!(d.begin_mark, None);
    assert_eq!(d.next_label.as_deref(), Some("G5"));
}

#[test]
fn split_merge_delete_and_relabel() {
    let mut app = suturing_app();
    cursor_at(&mut app, 10.0);
    press(&mut app, "[ 2");
    cursor_at(&mut app, 20.0);
    press(&mut app, "]");
    cursor_at(&mut app, 15.0);
    press(&mut app, "s");
    assert_eq!(
        segments(&app, SURGEME_TRACK),
        vec![(10.0, 15.0, "G2".into()), (15.0, 20.0, "G2".into())]
    );
    // Relabel the second half with a label key while the cursor is in it.
    press(&mut app, "3");
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G2", "G3"]);
    // Merge it with the previous one: keeps the label under the cursor.
    press(&mut app, "M");
    assert_eq!(
        segments(&app, SURGEME_TRACK),
        vec![(10.0, 20.0, "G3".into())]
    );
    // Split at a boundary is refused with a message, nothing changes.
    cursor_at(&mut app, 10.0);
    press(&mut app, "s");
    assert_eq!(
        app.message.as_ref().map(|m| m.kind),
        Some(MessageKind::Error)
    );
    press(&mut app, "x");
    assert!(segments(&app, SURGEME_TRACK).is_empty());
    // Deleting where there is nothing says so.
    press(&mut app, "x");
    assert!(message(&app).contains("no segment"), "{}", message(&app));
}

#[test]
fn undo_redo_chains() {
    let mut app = suturing_app();
    let mut states = vec![segments(&app, SURGEME_TRACK)];
    cursor_at(&mut app, 10.0);
    press(&mut app, "[ 2");
    cursor_at(&mut app, 30.0);
    press(&mut app, "]");
    states.push(segments(&app, SURGEME_TRACK));
    cursor_at(&mut app, 20.0);
    press(&mut app, "s");
    states.push(segments(&app, SURGEME_TRACK));
    press(&mut app, "6");
    states.push(segments(&app, SURGEME_TRACK));
    press(&mut app, ".");
    states.push(segments(&app, SURGEME_TRACK));
    press(&mut app, "M");
    states.push(segments(&app, SURGEME_TRACK));
    assert_eq!(states.len(), 6);
    assert_eq!(
        states.windows(2).filter(|w| w[0] != w[1]).count(),
        5,
        "each step changed something: {states:?}"
    );
    // Undo everything, checking each state on the way back; then redo everything.
    for k in (0..5).rev() {
        press(&mut app, "u");
        assert_eq!(
            segments(&app, SURGEME_TRACK),
            states[k],
            "after undo to {k}"
        );
    }
    press(&mut app, "u");
    assert!(message(&app).contains("nothing to undo"));
    for (k, state) in states.iter().enumerate().skip(1) {
        press(&mut app, "<C-r>");
        assert_eq!(&segments(&app, SURGEME_TRACK), state, "after redo to {k}");
    }
    // Undo twice, then a new edit: the redo list is gone.
    press(&mut app, "u");
    press(&mut app, "<C-z>");
    assert_eq!(segments(&app, SURGEME_TRACK), states[3]);
    cursor_at(&mut app, 12.0);
    press(&mut app, "x");
    press(&mut app, "<C-y>");
    assert!(message(&app).contains("nothing to redo"));
}

#[test]
fn every_change_is_journalled_and_saved() {
    let mut app = suturing_app();
    cursor_at(&mut app, 10.0);
    let fx = press(&mut app, "[ 2");
    assert!(
        fx.is_empty(),
        "marks and label choice are not edits: {fx:?}"
    );
    cursor_at(&mut app, 20.0);
    let fx = press(&mut app, "]");
    // The work log goes along with every save: one edit so far, every key counted.
    let work: Vec<_> = fx
        .iter()
        .filter_map(|e| match e {
            Effect::RecordWork { session: 0, work } => Some(*work),
            _ => None,
        })
        .collect();
    assert_eq!(work.len(), 1, "{fx:?}");
    assert_eq!(work[0].edits, 1);
    assert!(work[0].keystrokes >= 3, "{:?}", work[0]);
    let fx = no_work(fx);
    match fx.as_slice() {
        [
            Effect::Journal {
                session: 0,
                op:
                    JournalOp::Edit {
                        edit: Edit::Insert { track, segment },
                    },
            },
            Effect::Save {
                session: 0,
                generation: 1,
                now: false,
            },
        ] => {
            assert_eq!(track, SURGEME_TRACK);
            assert_eq!(segment.label, "G2");
        }
        other => panic!("{other:?}"),
    }
    let fx = no_work(press(&mut app, "u"));
    assert_eq!(
        fx,
        vec![
            Effect::Journal {
                session: 0,
                op: JournalOp::Undo
            },
            Effect::Save {
                session: 0,
                generation: 2,
                now: false,
            }
        ]
    );
    let fx = no_work(press(&mut app, "<C-r>"));
    assert_eq!(
        fx,
        vec![
            Effect::Journal {
                session: 0,
                op: JournalOp::Redo
            },
            Effect::Save {
                session: 0,
                generation: 3,
                now: false,
            }
        ]
    );
    assert!(!app.doc().unwrap().save.is_saved());
    // An older save confirming does not mark newer edits saved.
    app.update(Event::Saved {
        session: 0,
        generation: 2,
        result: Ok(()),
    });
    assert!(!app.doc().unwrap().save.is_saved());
    app.update(Event::Saved {
        session: 0,
        generation: 3,
        result: Ok(()),
    });
    assert!(app.doc().unwrap().save.is_saved());
    app.update(Event::Saved {
        session: 0,
        generation: 3,
        result: Err("disk full".into()),
    });
    assert_eq!(app.doc().unwrap().save.error.as_deref(), Some("disk full"));
    // A refused edit emits nothing.
    cursor_at(&mut app, 40.0);
    assert!(press(&mut app, "s").is_empty());
    // Ctrl-s saves on demand.
    assert!(matches!(
        no_work(press(&mut app, "<C-s>")).as_slice(),
        [Effect::Save { .. }]
    ));
    // An annotated session's work log goes with a last save when the TUI quits.
    match press(&mut app, "q").as_slice() {
        [
            Effect::RecordWork { session: 0, work },
            Effect::Save {
                session: 0,
                now: true,
                ..
            },
            Effect::Quit,
        ] => assert_eq!(work.edits, 3, "{work:?}"),
        other => panic!("{other:?}"),
    }
}

/// The effects without the work-log records that accompany saves.
fn no_work(fx: Vec<Effect>) -> Vec<Effect> {
    fx.into_iter()
        .filter(|e| !matches!(e, Effect::RecordWork { .. }))
        .collect()
}

#[test]
fn label_numbers_cover_g10_to_g15_by_chord_and_force_states() {
    let mut app = app_with(
        session(
            "Recon_T001",
            Some("reconstructive_suturing"),
            30.0,
            200.0,
            true,
        ),
        120,
        40,
        Theme::colored(),
    );
    let tracks: Vec<String> = app
        .doc()
        .unwrap()
        .annotation
        .tracks
        .iter()
        .map(|t| t.name.clone())
        .collect();
    assert_eq!(tracks, vec![SURGEME_TRACK, FORCE_TRACK]);
    cursor_at(&mut app, 1.0);
    press(&mut app, "[");
    // "0" starts a chord: pending, no action yet.
    press(&mut app, "0");
    assert_eq!(app.pending.len(), 1);
    press(&mut app, "3");
    assert!(app.pending.is_empty());
    cursor_at(&mut app, 2.0);
    press(&mut app, "]");
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G13"]);
    // A chord that is not bound clears and says so.
    press(&mut app, "0 9");
    assert!(
        message(&app).contains("0 9 is not bound"),
        "{}",
        message(&app)
    );
    // The force-state track: digits are force states.
    press(&mut app, "<Down>");
    assert_eq!(app.doc().unwrap().active_track().unwrap().name, FORCE_TRACK);
    for (k, (a, b)) in [(0.0, 5.0), (5.0, 9.0), (9.0, 12.5), (12.5, 20.0)]
        .iter()
        .enumerate()
    {
        cursor_at(&mut app, *a);
        press(&mut app, "[");
        press(&mut app, &(k + 1).to_string());
        cursor_at(&mut app, *b);
        press(&mut app, "]");
    }
    assert_eq!(
        labels(&app, FORCE_TRACK),
        vec!["idle", "interaction", "free_motion", "thread_traction"]
    );
    press(&mut app, "[ 7");
    assert!(
        message(&app).contains("there is no label 7"),
        "{}",
        message(&app)
    );
}

#[test]
fn boundaries_move_by_fine_and_coarse_steps_and_navigation_jumps() {
    let mut app = suturing_app();
    cursor_at(&mut app, 10.0);
    press(&mut app, "[ 1");
    cursor_at(&mut app, 20.0);
    press(&mut app, "]");
    cursor_at(&mut app, 20.0);
    press(&mut app, "[ 2");
    cursor_at(&mut app, 30.0);
    press(&mut app, "]");
    let col = {
        let d = app.doc().unwrap();
        (d.view.t1 - d.view.t0) / app.columns() as i64
    };
    // The boundary nearest 19 s is the shared one at 20 s: both segments follow.
    cursor_at(&mut app, 19.0);
    press(&mut app, ".");
    let d = app.doc().unwrap();
    let t = &d.annotation.track(SURGEME_TRACK).unwrap().segments;
    assert_eq!(t[0].end_ns - d.start, 20 * S + col);
    assert_eq!(t[1].start_ns, t[0].end_ns);
    assert_eq!(
        d.view.cursor, t[0].end_ns,
        "the cursor follows the boundary"
    );
    press(&mut app, "<");
    let d = app.doc().unwrap();
    let t = &d.annotation.track(SURGEME_TRACK).unwrap().segments;
    assert_eq!(t[0].end_ns - d.start, 20 * S + col - 10 * col);
    // Jumps.
    press(&mut app, "<Home>");
    press(&mut app, "n");
    assert_eq!(cursor_s(&app), 10.0);
    press(&mut app, "w");
    assert_eq!(cursor_s(&app), segments(&app, SURGEME_TRACK)[1].0);
    press(&mut app, "n n");
    assert_eq!(cursor_s(&app), 30.0);
    press(&mut app, "n");
    assert!(message(&app).contains("no boundary"), "{}", message(&app));
    press(&mut app, "b b");
    assert_eq!(cursor_s(&app), 10.0);
    press(&mut app, "N");
    assert!(message(&app).contains("no boundary"));
}

#[test]
fn zoom_pan_and_cursor_keys() {
    let mut app = suturing_app();
    let (s, e) = {
        let d = app.doc().unwrap();
        (d.start, d.end)
    };
    cursor_at(&mut app, 30.0);
    press(&mut app, "+");
    let d = app.doc().unwrap();
    assert_eq!(d.view.t1 - d.view.t0, (e - s) / 2);
    assert!(d.view.t0 <= d.view.cursor && d.view.cursor < d.view.t1);
    press(&mut app, "+ + +");
    let span = {
        let d = app.doc().unwrap();
        d.view.t1 - d.view.t0
    };
    assert_eq!(span, (e - s) / 16);
    press(&mut app, "<PageDown>");
    let d = app.doc().unwrap();
    assert_eq!(d.view.t1 - d.view.t0, span, "panning keeps the zoom");
    // Moving the cursor right by one column moves it by span / columns.
    let c0 = d.view.cursor;
    press(&mut app, "<Right>");
    let d = app.doc().unwrap();
    assert_eq!(d.view.cursor - c0, span / app.columns() as i64);
    press(&mut app, "<S-Right>");
    let d = app.doc().unwrap();
    assert_eq!(d.view.cursor - c0, 11 * (span / app.columns() as i64));
    press(&mut app, "<End>");
    let d = app.doc().unwrap();
    assert_eq!(d.view.cursor, e - 1);
    assert!(d.view.t1 == e, "the view followed the cursor to the end");
    press(&mut app, "g g");
    let d = app.doc().unwrap();
    assert_eq!((d.view.t0, d.view.t1), (s, e));
    press(&mut app, "- -");
    let d = app.doc().unwrap();
    assert_eq!(
        (d.view.t0, d.view.t1),
        (s, e),
        "cannot zoom out past the session"
    );
}

#[test]
fn playback_marking_with_reaction_offset_and_a_fake_clock() {
    let mut app = suturing_app();
    let clock = Instant::now();
    let at = |secs: f64| clock + Duration::from_secs_f64(secs);
    cursor_at(&mut app, 5.0);
    press(&mut app, "t"); // template labels during playback
    let fx = press(&mut app, "p");
    assert_eq!(fx, vec![Effect::SetTicking(true)]);
    assert_eq!(app.mode(), Mode::Playback);
    app.update(Event::Tick(at(0.0))); // anchors at 5 s
    app.update(Event::Tick(at(1.0)));
    let d = app.doc().unwrap();
    assert_eq!(d.rel_s(d.view.cursor), 6.0);
    press(&mut app, "<Enter>"); // boundary at 6.0 - 0.25
    app.update(Event::Tick(at(3.0)));
    press(&mut app, "<Enter>"); // 8.0 - 0.25 → G2
    // Twice as fast: one more second of clock is two of session.
    press(&mut app, "]");
    assert!(message(&app).contains("1.5×"), "{}", message(&app));
    press(&mut app, "]");
    app.update(Event::Tick(at(4.0)));
    let d = app.doc().unwrap();
    assert_eq!(d.rel_s(d.view.cursor), 10.0);
    // A longer reaction offset.
    press(&mut app, ")");
    press(&mut app, ")");
    assert_eq!(app.config.reaction_ns, 350_000_000);
    press(&mut app, "m"); // 10.0 - 0.35 → G3
    // Pause: ticks do not move the cursor.
    let fx = press(&mut app, "<Space>");
    assert_eq!(fx, vec![Effect::SetTicking(false)]);
    app.update(Event::Tick(at(9.0)));
    let d = app.doc().unwrap();
    assert_eq!(d.rel_s(d.view.cursor), 10.0);
    assert_eq!(
        segments(&app, SURGEME_TRACK),
        vec![
            (5.75, 7.75, "G2".to_string()),
            (7.75, 9.65, "G3".to_string())
        ]
    );
    // Esc leaves playback (template marking stays on), Esc again leaves the template.
    press(&mut app, "<Esc>");
    assert_eq!(app.mode(), Mode::Template);
    press(&mut app, "<Esc>");
    assert_eq!(app.mode(), Mode::Normal);
}

#[test]
fn playback_free_marking_uses_the_chosen_label_and_stops_at_the_end() {
    let mut app = suturing_app();
    let clock = Instant::now();
    let at = |secs: f64| clock + Duration::from_secs_f64(secs);
    cursor_at(&mut app, 50.0);
    press(&mut app, "p");
    app.update(Event::Tick(at(0.0)));
    press(&mut app, "<Enter>"); // opens at 49.75
    app.update(Event::Tick(at(2.0)));
    press(&mut app, "<Enter>");
    assert!(
        message(&app).contains("choose the label"),
        "{}",
        message(&app)
    );
    press(&mut app, "1");
    press(&mut app, "<Enter>"); // 52 - 0.25
    assert_eq!(
        segments(&app, SURGEME_TRACK),
        vec![(49.75, 51.75, "G1".to_string())]
    );
    let fx = app.update(Event::Tick(at(20.0)));
    assert_eq!(fx, vec![Effect::SetTicking(false)]);
    let d = app.doc().unwrap();
    assert_eq!(d.view.cursor, d.end - 1);
    assert!(message(&app).contains("end of the session"));
    press(&mut app, "<Esc>");
    assert_eq!(app.mode(), Mode::Normal);
    assert!(app.doc().unwrap().marker.is_none());
}

#[test]
fn fuzzy_label_picker_relabels_the_segment_under_the_cursor() {
    let mut app = suturing_app();
    cursor_at(&mut app, 10.0);
    press(&mut app, "[ 2");
    cursor_at(&mut app, 20.0);
    press(&mut app, "]");
    cursor_at(&mut app, 15.0);
    press(&mut app, "l");
    match &app.popup {
        Some(Popup::Picker { picker, .. }) => {
            assert_eq!(picker.items.len(), 15);
            assert!(picker.title.contains("relabel"));
        }
        other => panic!("{other:?}"),
    }
    type_text(&mut app, "pull");
    // G6 (left hand), G7 (right hand), G15 (both hands) match; move to the second and back.
    press(&mut app, "<Down>");
    press(&mut app, "<C-p>");
    press(&mut app, "<BS>");
    type_text(&mut app, "l left");
    press(&mut app, "<Enter>");
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G6"]);
    assert!(app.popup.is_none());
    // Esc closes without change; no match refuses.
    press(&mut app, "l");
    type_text(&mut app, "zzzz");
    press(&mut app, "<Enter>");
    assert!(
        message(&app).contains("no label matches"),
        "{}",
        message(&app)
    );
    press(&mut app, "l");
    press(&mut app, "<Esc>");
    assert!(app.popup.is_none());
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G6"]);
}

#[test]
fn free_tiers_take_typed_labels() {
    let mut app = suturing_app();
    press(&mut app, "T");
    let d = app.doc().unwrap();
    assert_eq!(d.active_track().unwrap().name, "tier 1");
    cursor_at(&mut app, 1.0);
    press(&mut app, "[");
    cursor_at(&mut app, 3.0);
    press(&mut app, "]");
    type_text(&mut app, "needle drop");
    press(&mut app, "<Enter>");
    assert_eq!(
        segments(&app, "tier 1"),
        vec![(1.0, 3.0, "needle drop".to_string())]
    );
    press(&mut app, "1");
    assert!(message(&app).contains("no vocabulary"), "{}", message(&app));
}

#[test]
fn channel_picker_adds_and_overlays_plots() {
    let mut app = suturing_app();
    assert_eq!(app.doc().unwrap().view.plots.len(), 2);
    press(&mut app, "c");
    type_text(&mut app, "PSM2 measured_cp z");
    press(&mut app, "<Enter>");
    let d = app.doc().unwrap();
    assert_eq!(d.view.plots.len(), 3);
    assert_eq!(d.view.plots[2].title, "/PSM2/measured_cp/pose.position.z");
    assert_eq!(d.view.focus, 2);
    // Overlay two marked channels on the focused plot.
    press(&mut app, "c");
    type_text(&mut app, "PSM1 position.x");
    press(&mut app, "<Tab>");
    press(&mut app, "<C-u>");
    type_text(&mut app, "PSM1 position.y");
    press(&mut app, "<Tab>");
    press(&mut app, "<C-o>");
    let d = app.doc().unwrap();
    assert_eq!(d.view.plots.len(), 3);
    assert_eq!(d.view.plots[2].channels.len(), 3);
    press(&mut app, "X");
    assert_eq!(app.doc().unwrap().view.plots.len(), 2);
}

#[test]
fn help_quit_sessions_and_unbound_keys() {
    let mut app = suturing_app();
    press(&mut app, "?");
    assert_eq!(app.mode(), Mode::Help);
    assert!(matches!(
        app.popup,
        Some(Popup::Help {
            mode: Mode::Normal,
            ..
        })
    ));
    // In help, q closes the help rather than quitting.
    assert!(press(&mut app, "q").is_empty());
    assert!(app.popup.is_none());
    press(&mut app, "F");
    assert!(
        message(&app).contains("F is not bound in normal mode"),
        "{}",
        message(&app)
    );
    press(&mut app, "S");
    assert_eq!(app.mode(), Mode::Sessions);
    press(&mut app, "<Esc>");
    assert_eq!(app.mode(), Mode::Normal);
    // Keys but no edit: q quits without writing an annotation file.
    assert_eq!(press(&mut app, "q"), vec![Effect::Quit]);
}

#[test]
fn a_session_list_loads_on_demand_and_shows_load_failures() {
    let km = surgemark::keymap::Keymap::default_keymap();
    let mut app = surgemark::tui::App::new(
        km,
        Theme::colored(),
        surgemark::annotate::vocab::Vocabularies::builtin(),
        Default::default(),
        vec!["a.mcap".into(), "b.mcap".into()],
    );
    assert!(
        app.start().is_empty(),
        "several sessions: nothing loads until chosen"
    );
    assert_eq!(app.mode(), Mode::Sessions);
    // Actions that need a session say so.
    let fx = press(&mut app, "j <Enter>");
    assert!(
        matches!(fx.as_slice(), [Effect::Load { session: 1, path }] if path.to_str() == Some("b.mcap"))
    );
    press(&mut app, "s");
    assert!(message(&app).contains("still loading"), "{}", message(&app));
    app.update(Event::LoadProgress {
        session: 1,
        fraction: 0.5,
    });
    app.update(Event::Loaded {
        session: 1,
        result: Err("truncated file".into()),
    });
    assert!(message(&app).contains("truncated file"));
    // Choosing it again retries.
    press(&mut app, "S");
    let fx = press(&mut app, "<Enter>");
    assert!(matches!(fx.as_slice(), [Effect::Load { session: 1, .. }]));
}

#[test]
fn journal_recovery_is_announced_and_background_errors_do_not_stop_the_ui() {
    let km = surgemark::keymap::Keymap::default_keymap();
    let mut app = surgemark::tui::App::new(
        km,
        Theme::colored(),
        surgemark::annotate::vocab::Vocabularies::builtin(),
        Default::default(),
        vec!["Suturing_T001.mcap".into()],
    );
    app.start();
    let mut o = Opened::new(
        session("Suturing_T001", Some("suturing"), 10.0, 30.0, false),
        "tester",
    );
    o.restored = 3;
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(o)),
    });
    assert!(
        message(&app).contains("restored 3 edits from the journal"),
        "{}",
        message(&app)
    );
    assert!(
        !app.doc().unwrap().save.is_saved(),
        "recovered edits are not in the file yet"
    );
    app.update(Event::BackgroundError(
        "thread load-3 panicked: boom".into(),
    ));
    assert!(message(&app).contains("boom"));
    cursor_at(&mut app, 1.0);
    press(&mut app, "[ 2");
    cursor_at(&mut app, 2.0);
    press(&mut app, "]");
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G2"]);
}

#[test]
fn template_mode_needs_a_task_template() {
    let mut app = app_with(
        session("Free_T001", None, 10.0, 30.0, false),
        80,
        24,
        Theme::colored(),
    );
    press(&mut app, "t");
    assert_eq!(app.mode(), Mode::Normal);
    assert!(
        message(&app).contains("has no template"),
        "{}",
        message(&app)
    );
}

/// A long recording's first minutes (`Event::FirstLook`) are shown while the rest loads: the view can move,
/// the loaded fraction shows, edits and undo are refused with a message; when the whole recording arrives the
/// view (cursor, window) carries over and editing works.
#[test]
fn a_first_look_is_shown_while_loading_refuses_edits_and_hands_its_view_over() {
    let km = surgemark::keymap::Keymap::default_keymap();
    let config = surgemark::tui::app::Config {
        annotator: "tester".into(),
        ..Default::default()
    };
    let mut app = surgemark::tui::App::new(
        km,
        Theme::colored(),
        surgemark::annotate::vocab::Vocabularies::builtin(),
        config,
        vec!["Long_T001.mcap".into()],
    );
    app.update(Event::Resize(120, 40));
    assert!(matches!(
        app.start().as_slice(),
        [Effect::Load { session: 0, .. }]
    ));
    let first = session("Long_T001", Some("suturing"), 20.0, 30.0, false);
    app.update(Event::FirstLook {
        session: 0,
        opened: Box::new(Opened::new(first, "tester")),
    });
    assert!(
        message(&app).contains("showing the first 20 s while the rest loads"),
        "{}",
        message(&app)
    );
    assert_eq!(app.doc().unwrap().loading, Some(0.0));
    app.update(Event::LoadProgress {
        session: 0,
        fraction: 0.4,
    });
    assert_eq!(app.doc().unwrap().loading, Some(0.4));
    let area = ratatui::layout::Rect::new(0, 0, 120, 40);
    let mut buf = ratatui::buffer::Buffer::empty(area);
    surgemark::tui::view::render(&app, area, &mut buf);
    let screen: String = (0..40)
        .map(|y| {
            (0..120)
                .map(|x| buf[(x, y)].symbol().to_string())
                .collect::<String>()
                + "\n"
        })
        .collect();
    assert!(screen.contains("loading 40% │"), "{screen}");

    cursor_at(&mut app, 5.0);
    press(&mut app, "[ 2");
    cursor_at(&mut app, 6.0);
    let fx = press(&mut app, "]");
    assert!(
        message(&app).contains("still loading (40%)"),
        "{}",
        message(&app)
    );
    assert!(labels(&app, SURGEME_TRACK).is_empty());
    assert!(
        !fx.iter()
            .any(|e| matches!(e, Effect::Journal { .. } | Effect::Save { .. })),
        "{fx:?}"
    );
    press(&mut app, "u");
    assert!(message(&app).contains("still loading"), "{}", message(&app));

    let full = session("Long_T001", Some("suturing"), 120.0, 30.0, false);
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(Opened::new(full, "tester"))),
    });
    let d = app.doc().unwrap();
    assert_eq!(d.loading, None);
    assert!(
        d.rel_s(d.end) > 119.0,
        "the whole recording: {}",
        d.rel_s(d.end)
    );
    assert_eq!(cursor_s(&app), 6.0, "the cursor stays where it was");
    assert!(
        d.rel_s(d.view.t1) <= 20.1,
        "the window stays the first look's"
    );
    cursor_at(&mut app, 5.0);
    press(&mut app, "[ 2");
    cursor_at(&mut app, 6.0);
    press(&mut app, "]");
    assert_eq!(labels(&app, SURGEME_TRACK), vec!["G2"]);
}
