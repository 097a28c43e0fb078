//! The one list of things a key can do. Keymaps, the help overlay, the hint bar and `surgemark keys` all read it.

use serde::{Deserialize, Serialize};

/// `has_arg!()` is false, `has_arg!(T)` is true: whether an action variant carries an argument.
macro_rules! has_arg {
    () => {
        false
    };
    ($t:ty) => {
        true
    };
}

/// Declares [`Action`] with, for every variant, its snake_case name (as written in keymaps), a short hint for the
/// hint bar and a one-line description (`{arg}` stands for the argument).
macro_rules! actions {
    ($( $v:ident $( ($t:ty) )? = $name:literal, $hint:literal, $desc:literal; )*) => {
        /// Something a key binding does. Serialised in snake_case: `"quit"`, `{ set_label = "G2" }`.
        #[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        pub enum Action {
            $( #[doc = $desc] $v $( ($t) )?, )*
        }

        impl Action {
            /// Every action name, in declaration order (the order of the help and of `surgemark keys`).
            pub const NAMES: &'static [&'static str] = &[$($name),*];

            /// The name as written in keymap files.
            pub fn name(&self) -> &'static str {
                match self { $( Action::$v { .. } => $name, )* }
            }

            /// A word or two for the hint bar.
            pub fn hint(&self) -> &'static str {
                match self { $( Action::$v { .. } => $hint, )* }
            }

            fn description_template(&self) -> &'static str {
                match self { $( Action::$v { .. } => $desc, )* }
            }

            /// Whether the action named `name` needs an argument (`{ name = value }`); `None` if no such action.
            pub fn takes_argument(name: &str) -> Option<bool> {
                match name { $( $name => Some(has_arg!($($t)?)), )* _ => None }
            }

            /// Position in [`Action::NAMES`], used to order listings.
            pub fn order(&self) -> usize {
                let n = self.name();
                Action::NAMES.iter().position(|x| *x == n).expect("every action is in NAMES")
            }
        }
    };
}

actions! {
    // Everywhere.
    Quit = "quit", "quit", "Quit; every edit is already saved";
    ToggleHelp = "toggle_help", "help", "Show or hide the help listing every binding of this mode";
    SaveNow = "save_now", "save", "Write the annotation file now (it is also saved after every edit)";
    ShowSessions = "show_sessions", "sessions", "Show the list of sessions";
    Cancel = "cancel", "cancel", "Close the popup, drop the begin mark, or leave template / playback mode";
    // Moving around.
    CursorLeft = "cursor_left", "left", "Move the cursor one column left";
    CursorRight = "cursor_right", "right", "Move the cursor one column right";
    CursorLeftCoarse = "cursor_left_coarse", "left×10", "Move the cursor ten columns left";
    CursorRightCoarse = "cursor_right_coarse", "right×10", "Move the cursor ten columns right";
    CursorStart = "cursor_start", "start", "Move the cursor to the start of the session";
    CursorEnd = "cursor_end", "end", "Move the cursor to the end of the session";
    ZoomIn = "zoom_in", "zoom+", "Zoom in (half the time span), around the cursor";
    ZoomOut = "zoom_out", "zoom-", "Zoom out (twice the time span), around the cursor";
    ZoomReset = "zoom_reset", "all", "Show the whole session";
    PanLeft = "pan_left", "pan←", "Scroll the view half a screen earlier";
    PanRight = "pan_right", "pan→", "Scroll the view half a screen later";
    CenterView = "center_view", "centre", "Centre the view on the cursor";
    NextBoundary = "next_boundary", "next bnd", "Jump to the next segment boundary of the active track";
    PrevBoundary = "prev_boundary", "prev bnd", "Jump to the previous segment boundary of the active track";
    NextSegment = "next_segment", "next seg", "Jump to the start of the next segment of the active track";
    PrevSegment = "prev_segment", "prev seg", "Jump to the start of the previous segment (or of this one)";
    TrackNext = "track_next", "track↓", "Make the next track the active one";
    TrackPrev = "track_prev", "track↑", "Make the previous track the active one";
    AddTier = "add_tier", "new tier", "Add a free tier (any labels) and make it active";
    PlotNext = "plot_next", "plot↓", "Focus the next plot";
    PlotPrev = "plot_prev", "plot↑", "Focus the previous plot";
    PlotRemove = "plot_remove", "rm plot", "Remove the focused plot";
    OpenChannelPicker = "open_channel_picker", "channels", "Pick channels or groups to plot";
    OpenLabelPicker = "open_label_picker", "label…", "Pick a label by fuzzy search: relabels the segment at the cursor, or labels the next one";
    // Editing the active track.
    SegmentBegin = "segment_begin", "begin", "Set the begin mark of a new segment at the cursor";
    SegmentEnd = "segment_end", "end", "End the new segment at the cursor (from the begin mark), with the chosen label";
    Split = "split", "split", "Split the segment at the cursor into two";
    MergeNext = "merge_next", "merge→", "Merge the segment at the cursor with the next one (keeps this label)";
    MergePrev = "merge_prev", "merge←", "Merge the segment at the cursor with the previous one (keeps this label)";
    DeleteSegment = "delete_segment", "delete", "Delete the segment at the cursor";
    BoundaryEarlier = "boundary_earlier", "bnd←", "Move the boundary nearest the cursor one column earlier";
    BoundaryLater = "boundary_later", "bnd→", "Move the boundary nearest the cursor one column later";
    BoundaryEarlierCoarse = "boundary_earlier_coarse", "bnd←×10", "Move the boundary nearest the cursor ten columns earlier";
    BoundaryLaterCoarse = "boundary_later_coarse", "bnd→×10", "Move the boundary nearest the cursor ten columns later";
    SetLabel(String) = "set_label", "label", "Label {arg}: relabel the segment at the cursor, or use it for the next segment";
    SetLabelNumber(u32) = "set_label_number", "label n", "Label number {arg} of the active vocabulary (G{arg}, or force state {arg})";
    Undo = "undo", "undo", "Undo the last edit";
    Redo = "redo", "redo", "Redo the edit undone last";
    // Template mode.
    TemplateMode = "template_mode", "template", "Template mode: each mark places the next boundary, labels from the task template";
    TemplateMark = "template_mark", "mark", "Place the next boundary at the cursor; the label comes from the template";
    TemplateSkip = "template_skip", "skip", "Skip the next surgeme of the template";
    TemplateInsert = "template_insert", "insert", "Insert an out-of-template surgeme (pick its label); the template waits";
    // Playback marking.
    PlaybackMode = "playback_mode", "playback", "Playback marking: the cursor runs in real time and a key marks boundaries";
    PlaybackToggle = "playback_toggle", "pause", "Pause or resume playback";
    PlaybackMark = "playback_mark", "mark", "Mark a boundary where the cursor was one reaction time ago";
    SpeedUp = "speed_up", "faster", "Play faster (0.25× … 4×)";
    SpeedDown = "speed_down", "slower", "Play slower (0.25× … 4×)";
    ReactionMore = "reaction_more", "react+", "Lengthen the reaction-time offset by 50 ms";
    ReactionLess = "reaction_less", "react-", "Shorten the reaction-time offset by 50 ms";
    // Models and review (issue #5).
    RetrainAll = "retrain_all", "retrain", "Retrain every model from scratch in the background (force states, segmentation, surgeme GMR)";
    RetrainQuick = "retrain_quick", "quick retrain", "Retrain only what the annotation edits changed (cached per-gesture parts are reused)";
    CreateDataset = "create_dataset", "make dataset", "Write manifest.json for the open folder of recordings, as `surgemark dataset init` does, so that R can retrain";
    CancelJob = "cancel_job", "cancel job", "Cancel the running training job";
    ToggleAutoRetrain = "toggle_auto_retrain", "auto retrain", "Turn automatic quick retraining after edits on or off (debounced)";
    AcceptSegment = "accept_segment", "accept", "Copy the automatic segment under the cursor into the manual track (undoable)";
    AcceptAll = "accept_all", "accept all", "Replace the manual track by all automatic segments (undoable)";
    ToggleReview = "toggle_review", "review", "Show or hide the review panel (agreement scores, confusion matrix)";
    NextDisagreement = "next_disagreement", "next diff", "Jump to the next span where the automatic and the manual track disagree";
    PrevDisagreement = "prev_disagreement", "prev diff", "Jump to the previous span where the automatic and the manual track disagree";
    TapMode = "tap_mode", "tap mode", "Tap mode: a gesture's key once anywhere inside each gesture; the model places the edges (forced alignment)";
    TapDelete = "tap_delete", "del tap", "Delete the tap nearest the cursor";
    TapEarlier = "tap_earlier", "tap←", "Move the tap nearest the cursor one column earlier";
    TapLater = "tap_later", "tap→", "Move the tap nearest the cursor one column later";
    NextUnsure = "next_unsure", "unsure", "Jump to the next least-confident automatic segment (least first; confidence is the posterior margin, in %)";
    ToggleOverlay = "toggle_overlay", "GMR", "Cycle the GMR reproduction overlay: DTW-GMR, no-DTW GMR, off";
    // Video (issue #16).
    ToggleVideo = "toggle_video", "video", "Show or hide the video pane: the camera frame at the cursor, beside or above the plots";
    VideoNextStream = "video_next_stream", "next camera", "Show the next image stream (camera) in the video pane";
    OpenVideoPicker = "open_video_picker", "cameras", "Pick the image stream (camera) the video pane shows";
    // Lists (pickers, session list, help).
    ListUp = "list_up", "up", "Move the selection up";
    ListDown = "list_down", "down", "Move the selection down";
    SortSessions = "sort_sessions", "sort", "Sort the session list by name or by most useful to annotate next (least confident first, surgeons in turn)";
    ListAccept = "list_accept", "ok", "Accept the selection (a picked channel set becomes a new plot)";
    PickerAcceptOverlay = "picker_accept_overlay", "overlay", "Add the picked channels to the focused plot instead of a new plot";
    PickerToggle = "picker_toggle", "toggle", "Mark or unmark the selected item (accept takes all marked items)";
    DeleteChar = "delete_char", "⌫", "Delete the last character of the search";
    ClearQuery = "clear_query", "clear", "Clear the search";
}

impl Action {
    /// The one-line description, with the argument filled in.
    pub fn description(&self) -> String {
        let t = self.description_template();
        match self {
            Action::SetLabel(s) => t.replace("{arg}", s),
            Action::SetLabelNumber(n) => t.replace("{arg}", &n.to_string()),
            _ => t.to_string(),
        }
    }

    /// How the action is written in a keymap file: `quit`, `set_label = "G2"`.
    pub fn to_keymap_value(&self) -> String {
        match self {
            Action::SetLabel(s) => format!("{{ set_label = {s:?} }}"),
            Action::SetLabelNumber(n) => format!("{{ set_label_number = {n} }}"),
            a => format!("{:?}", a.name()),
        }
    }

    /// Short display for listings: the name and the argument.
    pub fn display(&self) -> String {
        match self {
            Action::SetLabel(s) => format!("set_label {s}"),
            Action::SetLabelNumber(n) => format!("set_label_number {n}"),
            a => a.name().to_string(),
        }
    }

    /// The action name closest to `name` (for "did you mean" in keymap errors).
    pub fn suggest(name: &str) -> Option<&'static str> {
        Action::NAMES
            .iter()
            .map(|n| (levenshtein(name, n), *n))
            .filter(|(d, n)| *d <= 3.max(n.len() / 4))
            .min_by_key(|(d, _)| *d)
            .map(|(_, n)| n)
    }
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(ca != *cb))
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names in NAMES are exactly serde's names, so keymap files and listings agree.
    #[test]
    fn names_match_serde() {
        for name in Action::NAMES {
            let value: toml::Value = match Action::takes_argument(name) {
                Some(false) => toml::Value::String(name.to_string()),
                Some(true) => {
                    let arg = if *name == "set_label" {
                        toml::Value::String("G2".into())
                    } else {
                        toml::Value::Integer(2)
                    };
                    let mut t = toml::Table::new();
                    t.insert(name.to_string(), arg);
                    toml::Value::Table(t)
                }
                None => panic!("{name} unknown"),
            };
            let a: Action = value.try_into().unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(a.name(), *name);
            assert!(!a.description().is_empty());
            assert!(!a.description().contains("{arg}"));
        }
    }

    #[test]
    fn suggestions() {
        assert_eq!(Action::suggest("quitt"), Some("quit"));
        assert_eq!(Action::suggest("zoom_inn"), Some("zoom_in"));
        assert_eq!(Action::suggest("xyzzy_frobnicate_all"), None);
        assert_eq!(
            Action::SetLabel("G2".into())
                .description()
                .split(':')
                .next(),
            Some("Label G2")
        );
    }
}
