//! Whole screens on ratatui's TestBackend at fixed sizes (insta snapshots), and the styles that matter checked
//! on buffer cells (snapshots do not show colour).

use crate::tui_support;

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use surgemark::tui::App;
use surgemark::tui::theme::Theme;
use surgemark::tui::view;
use tui_support::*;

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

/// A suturing trial with a few segments marked, cursor inside the second.
fn marked(w: u16, h: u16, theme: Theme) -> App {
    let mut app = app_with(
        session("Suturing_T001", Some("suturing"), 60.0, 30.0, false),
        w,
        h,
        theme,
    );
    for (a, b, k) in [
        (2.0, 9.0, "1"),
        (9.0, 15.0, "2"),
        (15.0, 24.0, "3"),
        (24.0, 30.0, "6"),
        (33.0, 40.0, "4"),
    ] {
        cursor_at(&mut app, a);
        press(&mut app, "[");
        press(&mut app, k);
        cursor_at(&mut app, b);
        press(&mut app, "]");
    }
    cursor_at(&mut app, 12.0);
    app.message = None;
    app
}

fn snap(name: &str, app: &App) {
    insta::assert_snapshot!(name, text(&draw(app)));
}

#[test]
fn annotate_screen_120x40() {
    snap("annotate_120x40", &marked(120, 40, Theme::colored()));
}

#[test]
fn annotate_screen_80x24() {
    snap("annotate_80x24", &marked(80, 24, Theme::colored()));
}

#[test]
fn zoomed_in_with_a_begin_mark_80x24() {
    let mut app = marked(80, 24, Theme::colored());
    press(&mut app, "+ + +");
    press(&mut app, "[");
    press(&mut app, "<S-Right> <S-Right>");
    snap("zoomed_begin_mark_80x24", &app);
}

#[test]
fn help_overlay_80x24() {
    let mut app = marked(80, 24, Theme::colored());
    press(&mut app, "?");
    snap("help_80x24", &app);
}

#[test]
fn label_picker_120x40() {
    let mut app = marked(120, 40, Theme::colored());
    press(&mut app, "l");
    type_text(&mut app, "pu");
    snap("label_picker_120x40", &app);
}

#[test]
fn template_mode_120x40() {
    let mut app = marked(120, 40, Theme::colored());
    cursor_at(&mut app, 41.0);
    press(&mut app, "t <Enter>");
    cursor_at(&mut app, 44.0);
    press(&mut app, "<Enter>");
    cursor_at(&mut app, 46.5);
    snap("template_120x40", &app);
}

#[test]
fn force_session_with_two_tracks_80x24() {
    let app = app_with(
        session(
            "Recon_T001",
            Some("reconstructive_suturing"),
            20.0,
            200.0,
            true,
        ),
        80,
        24,
        Theme::colored(),
    );
    snap("force_80x24", &app);
}

#[test]
fn session_list_and_loading_80x24() {
    let km = surgemark::keymap::Keymap::default_keymap();
    let mut app = App::new(
        km,
        Theme::colored(),
        surgemark::annotate::vocab::Vocabularies::builtin(),
        Default::default(),
        vec![
            "sample/Suturing_E001.mcap".into(),
            "sample/Suturing_N002.mcap".into(),
            "sample/Recon_001.mcap".into(),
        ],
    );
    app.update(surgemark::tui::Event::Resize(80, 24));
    app.start();
    press(&mut app, "j");
    snap("sessions_80x24", &app);
    press(&mut app, "<Enter>");
    app.update(surgemark::tui::Event::LoadProgress {
        session: 1,
        fraction: 0.42,
    });
    snap("loading_80x24", &app);
}

/// Column of the plot area where time `secs` is drawn.
fn column_of(app: &App, secs: f64) -> u16 {
    let d = app.doc().unwrap();
    let w = view::TimeWindow {
        t0: d.view.t0,
        t1: d.view.t1,
    };
    view::GUTTER
        + w.column(d.start + (secs * 1e9) as i64, app.columns())
            .unwrap() as u16
}

#[test]
fn cursor_column_and_segment_bands_have_their_theme_styles() {
    let app = marked(120, 40, Theme::colored());
    let buf = draw(&app);
    let t = Theme::colored();
    let x = column_of(&app, 12.0);
    // Every plot and track row carries the cursor style at the cursor column.
    let track_row = (0..40)
        .find(|&y| buf[(0, y)].symbol() == "s" && buf[(1, y)].symbol() == "u")
        .expect("surgemes row");
    for y in [3, 10, track_row] {
        assert_eq!(buf[(x, y)].bg, t.cursor().bg.unwrap(), "row {y}");
    }
    assert_ne!(buf[(x + 1, 3)].bg, t.cursor().bg.unwrap());
    // A G3 band (index 2 of the JIGSAWS vocabulary) has its palette colour; the gap after G6 has none.
    let g3 = column_of(&app, 20.0);
    assert_eq!(buf[(g3, track_row)].bg, t.band(2).bg.unwrap());
    assert_eq!(buf[(g3, track_row)].fg, t.band(2).fg.unwrap());
    let gap = column_of(&app, 31.5);
    assert_eq!(buf[(gap, track_row)].bg, ratatui::style::Color::Reset);
    // The segment start carries its boundary tick and label.
    let g2 = column_of(&app, 9.0);
    assert_eq!(buf[(g2, track_row)].symbol(), "▏");
    assert_eq!(buf[(g2 + 1, track_row)].symbol(), "G");
    // Plot lines are drawn in the series colours.
    let series: Vec<_> = (0..3).map(|k| t.series(k).fg.unwrap()).collect();
    let coloured = (2..20)
        .flat_map(|y| (10..120).map(move |x| (x, y)))
        .filter(|&(x, y)| series.contains(&buf[(x, y)].fg))
        .count();
    assert!(coloured > 300, "{coloured}");
}

#[test]
fn no_color_means_no_colour_in_any_cell() {
    for (w, h) in [(80, 24), (120, 40)] {
        let mut app = marked(w, h, Theme::monochrome());
        for keys in ["", "?", "?", "l", "<Esc>", "t"] {
            if !keys.is_empty() {
                press(&mut app, keys);
            }
            let buf = draw(&app);
            for c in buf.content() {
                assert_eq!(
                    (c.fg, c.bg),
                    (ratatui::style::Color::Reset, ratatui::style::Color::Reset),
                    "{w}x{h} after {keys:?}"
                );
            }
        }
        // The cursor and the bands stay visible without colour: reversed.
        let app = marked(w, h, Theme::monochrome());
        let buf = draw(&app);
        let x = column_of(&app, 12.0);
        assert!(
            buf[(x, 3)]
                .modifier
                .contains(ratatui::style::Modifier::REVERSED)
        );
    }
}

#[test]
fn draws_at_any_size_and_after_resizes() {
    let mut app = marked(120, 40, Theme::colored());
    press(&mut app, "c");
    press(&mut app, "<Enter>");
    for (w, h) in [
        (80, 24),
        (81, 25),
        (200, 60),
        (300, 100),
        (40, 10),
        (20, 5),
        (10, 3),
        (1, 1),
        (120, 40),
    ] {
        app.update(surgemark::tui::Event::Resize(w, h));
        let buf = draw(&app);
        assert_eq!(buf.area.width, w);
        for keys in ["+", "<Right>", "?", "?"] {
            press(&mut app, keys);
            draw(&app);
        }
    }
}
