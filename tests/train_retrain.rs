//! `train::retrain`: the orchestration the CLI and the TUI share — quick retrain refits only the
//! parts whose training data changed, saved models reload fresh or stale, cancel stops it.
//! Data: the simulated sample protocol (seed 1), knot tying and the force-state task.
use crate::sim_items;

use std::ops::ControlFlow;
use surgemark::annotate::{SURGEME_TRACK, Track};
use surgemark::core::progress::Progress;
use surgemark::pipeline::protocol::Role;
use surgemark::simulate::Task;
use surgemark::train::retrain::*;

use sim_items::items;

/// Move the boundary between segments `k` and `k + 1` of the first training trial's surgeme track
/// by `shift_ns`.
fn move_boundary(items: &mut [TrainItem], task: &str, k: usize, shift_ns: i64) -> (String, String) {
    let item = items
        .iter_mut()
        .find(|i| i.task == task && i.info.role == Some(Role::Train))
        .expect("a training trial");
    let t: &mut Track = item
        .truth
        .as_mut()
        .and_then(|a| a.track_mut(SURGEME_TRACK))
        .expect("surgeme track");
    t.segments[k].end_ns += shift_ns;
    t.segments[k + 1].start_ns += shift_ns;
    (t.segments[k].label.clone(), t.segments[k + 1].label.clone())
}

#[test]
fn quick_retrain_refits_only_the_changed_gestures_and_matches_a_full_retrain() {
    let mut its = items(1, &[Task::KnotTying]);
    let mut r = Retrainer::new(None, RetrainParams::default());
    let full = r
        .retrain(&its, RetrainMode::Full, &mut Quiet)
        .expect("full");
    assert_eq!(full.tasks.len(), 1);
    let all = full.parts_fitted();
    assert!(all > 20, "every sub-state emission is fitted: {all}");
    assert_eq!(full.parts_reused(), 0);

    // Nothing changed: the task is skipped.
    let same = r
        .retrain(&its, RetrainMode::Quick, &mut Quiet)
        .expect("quick");
    assert!(!same.tasks[0].refitted);
    assert_eq!(same.parts_fitted(), 0);
    assert!(r.is_current(&its));

    // One boundary moved by 1 s: only the sub-states of the two gestures next to it change.
    let (a, b) = move_boundary(&mut its, "knot_tying", 1, 1_000_000_000);
    assert!(!r.is_current(&its));
    let quick = r
        .retrain(&its, RetrainMode::Quick, &mut Quiet)
        .expect("quick");
    let q = &quick.tasks[0];
    assert!(q.refitted);
    assert!(
        q.parts_fitted > 0,
        "the edited gestures {a}, {b} are refitted"
    );
    assert!(
        q.parts_fitted * 3 <= all,
        "quick retrain fitted {} of {all} parts",
        q.parts_fitted
    );
    assert!(q.parts_reused > q.parts_fitted, "{q:?}");
    eprintln!("full: {all} parts fitted; quick after one edit: {q:?}");
    let quick_model = match &r.model("knot_tying").expect("model").model {
        TaskModel::Segmenter(m) => serde_json::to_string(m.as_ref()).expect("json"),
        _ => panic!("a segmenter"),
    };

    // The same model as a full retrain on the edited data.
    let mut fresh = Retrainer::new(None, RetrainParams::default());
    let f2 = fresh
        .retrain(&its, RetrainMode::Full, &mut Quiet)
        .expect("full");
    assert_eq!(f2.parts_fitted(), all);
    let full_model = match &fresh.model("knot_tying").expect("model").model {
        TaskModel::Segmenter(m) => serde_json::to_string(m.as_ref()).expect("json"),
        _ => panic!("a segmenter"),
    };
    assert_eq!(quick_model, full_model);
}

#[test]
fn saved_models_reload_fresh_then_stale_after_an_edit_and_auto_tracks_cover_the_session() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut its = items(2, &[Task::KnotTying, Task::ReconstructiveSuturing]);
    let mut r = Retrainer::new(Some(dir.path().to_path_buf()), RetrainParams::default());
    let rep = r
        .retrain(&its, RetrainMode::Full, &mut Quiet)
        .expect("full");
    assert_eq!(rep.tasks.len(), 2);
    for t in &rep.tasks {
        let p = t.saved_to.as_ref().expect("saved");
        assert!(p.starts_with(dir.path().join(".surgemark/models")), "{p:?}");
    }
    let kinds: Vec<ModelKind> = rep.tasks.iter().map(|t| t.kind).collect();
    assert_eq!(kinds, [ModelKind::Segmentation, ModelKind::ForceStates]);

    let mut back = Retrainer::new(Some(dir.path().to_path_buf()), RetrainParams::default());
    let states = back.load_saved(&its);
    assert_eq!(states.len(), 2);
    assert!(
        states.iter().all(|(_, s)| matches!(s, SavedState::Fresh)),
        "{states:?}"
    );
    assert!(back.is_current(&its));

    // Automatic tracks from the reloaded models: one surgeme track spanning the trial; one
    // force-state track per PSM.
    let kt = its.iter().find(|i| i.task == "knot_tying").expect("kt");
    let tracks =
        auto_tracks(&back.model("knot_tying").expect("m").model, &kt.session).expect("tracks");
    assert_eq!(tracks.len(), 1);
    assert_eq!(tracks[0].name, AUTO_SURGEME_TRACK);
    assert!(tracks[0].read_only);
    assert!(
        tracks[0].segments.len() >= 3,
        "{:?}",
        tracks[0].segments.len()
    );
    let rs = its
        .iter()
        .find(|i| i.task == "reconstructive_suturing")
        .expect("rs");
    let ft = auto_tracks(
        &back.model("reconstructive_suturing").expect("m").model,
        &rs.session,
    )
    .expect("force tracks");
    assert_eq!(ft.len(), 2);
    assert!(ft.iter().all(|t| t.read_only && !t.segments.is_empty()));

    move_boundary(&mut its, "knot_tying", 0, 500_000_000);
    let mut again = Retrainer::new(Some(dir.path().to_path_buf()), RetrainParams::default());
    let states = again.load_saved(&its);
    let kt_state = states
        .iter()
        .find(|(t, _)| t == "knot_tying")
        .map(|(_, s)| s.clone());
    assert!(matches!(kt_state, Some(SavedState::Stale)), "{kt_state:?}");
    assert!(!again.is_current(&its));
}

#[test]
fn a_break_from_the_report_cancels_the_retrain() {
    struct StopAtFit(usize);
    impl Report for StopAtFit {
        fn stage(&mut self, _: &str) -> ControlFlow<()> {
            ControlFlow::Continue(())
        }
        fn part(&mut self, _: usize, _: usize) -> ControlFlow<()> {
            ControlFlow::Continue(())
        }
        fn fit(&mut self, _: Progress) -> ControlFlow<()> {
            self.0 += 1;
            if self.0 > 2 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        }
    }
    let its = items(3, &[Task::KnotTying]);
    let mut r = Retrainer::new(None, RetrainParams::default());
    let e = r
        .retrain(&its, RetrainMode::Full, &mut StopAtFit(0))
        .unwrap_err();
    assert!(matches!(e, RetrainError::Cancelled), "{e}");
    assert!(r.model("knot_tying").is_none());
}

#[test]
fn manual_tracks_replace_only_the_tracks_the_annotator_filled() {
    let its = items(1, &[Task::KnotTying]);
    let truth = its[0].truth.clone().expect("truth");
    let mut manual = truth.clone();
    for t in &mut manual.tracks {
        t.segments.clear();
    }
    // Empty manual annotation: the ground truth stays.
    assert_eq!(with_manual_tracks(Some(&truth), &manual), truth);
    let t = manual.track_mut(SURGEME_TRACK).expect("track");
    t.segments = truth.track(SURGEME_TRACK).expect("t").segments[..2].to_vec();
    let merged = with_manual_tracks(Some(&truth), &manual);
    assert_eq!(merged.track(SURGEME_TRACK).expect("t").segments.len(), 2);
}

#[test]
fn the_task_span_is_the_surgeme_labels_span_and_follows_an_edit() {
    let mut its = items(3, &[Task::KnotTying]);
    let i = &its[0];
    let track = i
        .truth
        .as_ref()
        .and_then(|a| a.track(SURGEME_TRACK))
        .expect("surgemes");
    let (first, last) = track
        .segments
        .iter()
        .fold((i64::MAX, i64::MIN), |(a, b), s| {
            (a.min(s.start_ns), b.max(s.end_ns))
        });
    assert!(first < last, "labels");
    let span = task_span_s(i).expect("a span");
    assert!((span - (last - first) as f64 * 1e-9).abs() < 1e-9);
    // The simulated recording runs on before and after the labels (tasks.rs pre_roll, post_roll).
    let times = &i.session.streams[0].timestamps;
    let recording = (times[times.len() - 1] - times[0]) as f64 * 1e-9;
    assert!(span > 1.0 && span < recording, "{span} of {recording}");
    // Moving the first label's start 1 s later shortens the span by 1 s.
    let id = its[0].info.id.clone();
    let t = its[0]
        .truth
        .as_mut()
        .and_then(|a| a.track_mut(SURGEME_TRACK))
        .expect("surgemes");
    let k = (0..t.segments.len())
        .min_by_key(|&k| t.segments[k].start_ns)
        .expect("labels");
    t.segments[k].start_ns += 1_000_000_000;
    let moved = task_span_s(&its[0]).expect("a span");
    assert!((span - moved - 1.0).abs() < 1e-9, "{id}: {span} → {moved}");
    its[0].truth = None;
    assert_eq!(task_span_s(&its[0]), None);
}

#[test]
fn the_skill_hmms_see_a_trial_from_its_first_label_to_its_last() {
    use surgemark::pipeline::features::{extract, gmr_groups};
    let mut its = items(4, &[Task::KnotTying]);
    let groups = gmr_groups();
    let whole = extract(&its[0].session, &groups).expect("features");
    // Like the real release, the simulator labels some trials from their first frames to their last
    // (simulator version 2: this one has 6 unlabelled frames in all). Make the unlabelled ends here: the
    // first label starts a second later and the last ends a second earlier.
    {
        let t = its[0]
            .truth
            .as_mut()
            .and_then(|x| x.track_mut(SURGEME_TRACK))
            .expect("surgemes");
        let first = (0..t.segments.len())
            .min_by_key(|&k| t.segments[k].start_ns)
            .expect("labels");
        t.segments[first].start_ns += 1_000_000_000;
        let last = (0..t.segments.len())
            .max_by_key(|&k| t.segments[k].end_ns)
            .expect("labels");
        t.segments[last].end_ns -= 1_000_000_000;
        assert!(t.segments.iter().all(|s| s.start_ns < s.end_ns));
    }
    let (a, b) = task_span_ns(&its[0]).expect("labels");
    let task = skill_frames(&its[0], &groups).expect("features");
    // The recording runs on at both ends, by more than 10 frames each.
    let before = whole.times_ns.partition_point(|&t| t < a);
    let after = whole.times_ns.len() - whole.times_ns.partition_point(|&t| t < b);
    assert!(before > 10 && after > 10, "{before} before, {after} after");
    // Every frame of the span [a, b) and no other.
    let inside = whole.times_ns.iter().filter(|&&t| a <= t && t < b).count();
    assert_eq!(inside + before + after, whole.times_ns.len());
    assert_eq!(task.times_ns.len(), inside);
    assert!(task.times_ns.iter().all(|&t| a <= t && t < b));
    assert_eq!(task.data.row(0), whole.data.row(before));
    assert_eq!(
        (task.names.clone(), task.rate_hz),
        (whole.names.clone(), whole.rate_hz)
    );
    // Without labels, or with labels the recording does not reach, the whole recording.
    let t = its[0]
        .truth
        .as_mut()
        .and_then(|x| x.track_mut(SURGEME_TRACK))
        .expect("surgemes");
    for s in &mut t.segments {
        s.start_ns += 3_600_000_000_000;
        s.end_ns += 3_600_000_000_000;
    }
    assert_eq!(skill_frames(&its[0], &groups).expect("features"), whole);
    its[0].truth = None;
    assert_eq!(skill_frames(&its[0], &groups).expect("features"), whole);
}
