//! The TUI never dead-ends on a folder without manifest.json: retrain says which key makes one, that key writes
//! the manifest as `dataset init` does, and the retrain that follows shows in the review panel that the held-out
//! tracks leave one session out because the manifest names no surgeons. App level: keys go through the real
//! keymap into `App::update`; the effects are carried out here as the runtime does.

use crate::tui_support;
use std::path::{Path, PathBuf};
use surgemark::annotate::vocab::Vocabularies;
use surgemark::keymap::{Action, Keymap, Mode};
use surgemark::session::dataset::{Dataset, MANIFEST_FILE};
use surgemark::session::dataset_init::init_folder;
use surgemark::tui::app::{App, Config, Effect, Event, Opened};
use surgemark::tui::ml::TrainerState;
use surgemark::tui::theme::Theme;
use tui_support::{message, press, run_jobs};

/// Three simulated suturing trials with their annotations, and no manifest.
fn folder_without_manifest(dir: &Path) -> Vec<PathBuf> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_sessions/suturing");
    let mut out = Vec::new();
    for id in ["suturing_E1_001", "suturing_E1_002", "suturing_I1_001"] {
        for ext in [".mcap", ".simulator.annotation.json"] {
            std::fs::copy(
                src.join(format!("{id}{ext}")),
                dir.join(format!("{id}{ext}")),
            )
            .unwrap_or_else(|e| panic!("{id}{ext}: {e}"));
        }
        out.push(dir.join(format!("{id}.mcap")));
    }
    // An ELAN file (a surgeme tier with one label outside the vocabulary) beside the third recording,
    // which has no annotation of annotator `elan` yet: `I` imports it on the way, as `dataset init` does.
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/eaf/unknown_label.eaf"),
        dir.join("suturing_I1_001.eaf"),
    )
    .expect("the ELAN fixture");
    out
}

#[test]
fn create_dataset_is_bound_in_every_shipped_keymap_and_in_the_help() {
    for (name, text) in surgemark::keymap::SHIPPED {
        let k = Keymap::from_str(text, name).expect("a shipped keymap");
        let bound = k
            .bindings(Mode::Global)
            .iter()
            .find(|b| b.action == Action::CreateDataset)
            .unwrap_or_else(|| panic!("{name}: create_dataset is bound in [global]"));
        assert_eq!(bound.chord.to_string(), "I", "{name}");
    }
    assert!(
        Action::CreateDataset
            .description()
            .contains("manifest.json")
    );
}

#[test]
fn a_folder_without_manifest_gets_one_by_key_and_retrains_leaving_one_session_out() {
    let dir = tempfile::tempdir().expect("tempdir");
    let files = folder_without_manifest(dir.path());
    let config = Config {
        annotator: "tester".into(),
        dataset: None,
        folder: Some(dir.path().to_path_buf()),
        ..Config::default()
    };
    let mut app = App::new(
        Keymap::default_keymap(),
        Theme::colored(),
        Vocabularies::builtin(),
        config,
        files.clone(),
    );
    app.update(Event::Resize(120, 40));
    // No dataset: nothing to load at start.
    assert!(
        !app.start()
            .iter()
            .any(|e| matches!(e, Effect::StartRetrain(_)))
    );
    let session = surgemark::session::load_session(&files[0]).expect("loads");
    app.open_session(0);
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(Opened::new(session, "tester"))),
    });

    // R without a manifest: no job, and the message names the folder and the key that makes one.
    let fx = press(&mut app, "R");
    assert!(
        !fx.iter().any(|e| matches!(e, Effect::StartRetrain(_))),
        "{fx:?}"
    );
    let m = message(&app);
    assert!(
        m.contains(
            "has no manifest.json; I writes one as `surgemark dataset init` does, then R retrains"
        ),
        "{m}"
    );
    assert!(m.contains(&dir.path().display().to_string()), "{m}");

    // I: the effect names the folder; carried out as the runtime does.
    let fx = press(&mut app, "I");
    let target = fx
        .iter()
        .find_map(|e| match e {
            Effect::CreateDataset { dir } => Some(dir.clone()),
            _ => None,
        })
        .expect("I asks for the manifest");
    assert_eq!(target, dir.path());
    assert!(
        !dir.path().join(MANIFEST_FILE).exists(),
        "written by the runtime, not by update"
    );
    let created = init_folder(&target);
    let (_, imported) = created.as_ref().expect("the manifest is written");
    // The import and its warning about the unknown label.
    assert_eq!(imported.len(), 2, "{imported:?}");
    assert!(imported[1].starts_with("  warning: "), "{imported:?}");
    assert!(
        imported[0].starts_with(&format!(
            "imported {}",
            dir.path().join("suturing_I1_001.eaf").display()
        )),
        "{imported:?}"
    );
    let elan = dir.path().join("suturing_I1_001.elan.annotation.json");
    assert!(elan.is_file(), "{} written", elan.display());
    app.update(Event::DatasetCreated(created));
    assert_eq!(app.config.dataset.as_deref(), Some(dir.path()));
    let m = message(&app);
    assert!(
        m.contains("3 sessions, 3 annotated; imported 1 ELAN / Label Studio file; no surgeons in the manifest, so held-out tracks leave one session out"),
        "{m}"
    );
    let ds = Dataset::load(dir.path()).expect("the manifest written is valid");
    assert_eq!(ds.manifest.sessions.len(), 3);
    assert!(ds.manifest.sessions.iter().all(|e| e.surgeon.is_none()));
    assert!(
        ds.manifest.sessions[0].annotations[0]
            .to_string_lossy()
            .ends_with(".simulator.annotation.json")
    );
    // A second I does not overwrite it.
    let fx = press(&mut app, "I");
    assert!(!fx.iter().any(|e| matches!(e, Effect::CreateDataset { .. })));
    assert!(message(&app).contains("already has a dataset manifest"));
    assert!(
        init_folder(dir.path())
            .unwrap_err()
            .contains("exists already")
    );

    // R now retrains; the held-out job follows; the review panel says how the tracks are held out and why.
    let req = press(&mut app, "R")
        .into_iter()
        .find_map(|e| match e {
            Effect::StartRetrain(r) => Some(r),
            _ => None,
        })
        .expect("R starts a retrain");
    let mut state = TrainerState::new(
        Some(dir.path().to_path_buf()),
        "tester",
        Vocabularies::builtin(),
    );
    let messages = run_jobs(&mut app, &mut state, req);
    let joined = messages.join(" | ");
    assert!(messages[0].contains("tasks refitted"), "{joined}");
    assert!(
        messages
            .iter()
            .any(|m| m.contains("unknown: 3 sessions leave-one-session-out")),
        "{joined}"
    );
    press(&mut app, "v");
    assert!(app.ml.review_open);
    let review = app.ml.review.join("\n");
    assert!(
        review.contains(
            "held out: leave-one-session-out (no surgeons in manifest) — unknown, 3 sessions"
        ),
        "{review}"
    );
    // The groups the model reads, stored with it, shown above.
    assert!(
        review.contains("model features (unknown): PSM1 position, PSM1 linear velocity, PSM1 jaw, PSM2 position, PSM2 linear velocity, PSM2 jaw"),
        "{review}"
    );
}
