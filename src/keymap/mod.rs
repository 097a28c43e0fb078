//! Keymaps: keys and chords ([`key`]), the [`Action`] enum ([`action`]), and loading and validating
//! `keymaps/*.toml`.
//!
//! A keymap file has one table per mode; keys are chords in the syntax of [`key::Key::parse`], values are action
//! names or `{ action = argument }`:
//! ```toml
//! [meta]
//! extends = "default"        # optional: start from a shipped keymap and override it
//! [global]
//! "q" = "quit"
//! [normal]
//! "g g" = "zoom_reset"       # a chord
//! "2" = { set_label_number = 2 }
//! "x" = "none"               # only with extends: remove the inherited binding
//! ```
//! A key is looked up in its mode, then in the modes it falls back to ([`Mode::fallbacks`]). Loading collects every
//! problem in one pass ([`KeymapErrors`]), each naming file, line, mode and key.

pub mod action;
pub mod key;

pub use action::Action;
pub use key::{Chord, Key};

use crate::lines::line_of;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// The shipped keymaps, embedded so the binary works from any folder.
pub const SHIPPED: &[(&str, &str)] = &[
    ("default", include_str!("../../keymaps/default.toml")),
    ("vim", include_str!("../../keymaps/vim.toml")),
];

/// The text of a shipped keymap.
pub fn shipped(name: &str) -> Option<&'static str> {
    SHIPPED.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Where key bindings apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Mode {
    /// Everywhere except in text input (pickers) and the help.
    Global,
    /// Looking at plots and editing the active track.
    Normal,
    /// Marking the surgemes of a task template; falls back to normal.
    Template,
    /// Playback marking; falls back to normal.
    Playback,
    /// A fuzzy picker (labels, channels). Unbound printable keys type into the search.
    Picker,
    /// The help overlay.
    Help,
    /// The session list.
    Sessions,
    /// The review panel is open (scrolls it; normal keys still apply).
    Review,
}

impl Mode {
    pub const ALL: [Mode; 8] = [
        Mode::Global,
        Mode::Normal,
        Mode::Template,
        Mode::Playback,
        Mode::Picker,
        Mode::Help,
        Mode::Sessions,
        Mode::Review,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Global => "global",
            Mode::Normal => "normal",
            Mode::Template => "template",
            Mode::Playback => "playback",
            Mode::Picker => "picker",
            Mode::Help => "help",
            Mode::Sessions => "sessions",
            Mode::Review => "review",
        }
    }

    pub fn parse(s: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == s)
    }

    /// Modes whose bindings also apply here, most specific first.
    pub fn fallbacks(self) -> &'static [Mode] {
        match self {
            Mode::Global | Mode::Picker | Mode::Help => &[],
            Mode::Normal | Mode::Sessions => &[Mode::Global],
            Mode::Template | Mode::Playback | Mode::Review => &[Mode::Normal, Mode::Global],
        }
    }

    /// This mode and its fallbacks, in lookup order.
    pub fn chain(self) -> impl Iterator<Item = Mode> {
        std::iter::once(self).chain(self.fallbacks().iter().copied())
    }
}

/// Where a binding was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Origin {
    pub file: String,
    pub line: usize,
}

/// One key binding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Binding {
    pub chord: Chord,
    pub action: Action,
    pub origin: Origin,
}

/// One problem found in a keymap file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeymapError {
    pub file: String,
    pub line: Option<usize>,
    pub mode: Option<String>,
    pub key: Option<String>,
    pub message: String,
}

impl fmt::Display for KeymapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.file)?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        if let Some(m) = &self.mode {
            write!(f, ": [{m}]")?;
        }
        if let Some(k) = &self.key {
            write!(f, "{}{k:?}", if self.mode.is_some() { " " } else { ": " })?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Every problem found while loading a keymap, in file order.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct KeymapErrors(pub Vec<KeymapError>);

impl fmt::Display for KeymapErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.0.len();
        writeln!(
            f,
            "the keymap has {n} problem{}; fix {} and start again:",
            if n == 1 { "" } else { "s" },
            if n == 1 { "it" } else { "them" }
        )?;
        for e in &self.0 {
            writeln!(f, "  {e}")?;
        }
        Ok(())
    }
}

/// What a key press (with the keys pending before it) means in a mode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Lookup<'a> {
    /// A complete binding.
    Action(&'a Action),
    /// The keys so far start a chord: wait for more.
    Prefix,
    /// Nothing is bound to these keys.
    Unbound,
}

/// A validated keymap.
#[derive(Debug, Clone)]
pub struct Keymap {
    /// File or shipped name it came from (`default`, `/home/a/.config/surgemark/keymap.toml`).
    pub source: String,
    modes: BTreeMap<Mode, Vec<Binding>>,
    exact: HashMap<(Mode, Chord), usize>,
    prefixes: HashSet<(Mode, Vec<Key>)>,
}

impl Keymap {
    /// The default keymap (shipped; validated by a test, so this cannot fail in a released binary).
    pub fn default_keymap() -> Keymap {
        Keymap::from_str(
            shipped("default").expect("default keymap is shipped"),
            "default",
        )
        .expect("the shipped default keymap is valid (tested)")
    }

    /// Parse and validate keymap text; `file` names it in messages.
    #[allow(clippy::should_implement_trait)] // the file name is needed for messages
    pub fn from_str(text: &str, file: &str) -> Result<Keymap, KeymapErrors> {
        parse(text, file, 0)
    }

    /// Read and validate a keymap file. A name of a shipped keymap (`default`, `vim`) that is not an existing path
    /// loads the shipped one.
    pub fn from_file(path: &Path) -> Result<Keymap, KeymapErrors> {
        if !path.exists()
            && let Some(t) = path.to_str().and_then(shipped)
        {
            return Keymap::from_str(t, path.to_str().unwrap_or("keymap"));
        }
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| {
            KeymapErrors(vec![KeymapError {
                file: file.clone(),
                line: None,
                mode: None,
                key: None,
                message: format!("cannot read the keymap: {e}"),
            }])
        })?;
        Keymap::from_str(&text, &file)
    }

    /// The keymap to use: `--keymap FILE` if given, else the user keymap in the config folder if it exists, else
    /// the shipped default.
    pub fn resolve(cli: Option<&Path>) -> Result<Keymap, KeymapErrors> {
        if let Some(p) = cli {
            return Keymap::from_file(p);
        }
        if let Some(p) = user_keymap_path().filter(|p| p.is_file()) {
            return Keymap::from_file(&p);
        }
        Ok(Keymap::default_keymap())
    }

    /// Bindings of one mode (not including fallbacks), in listing order.
    pub fn bindings(&self, mode: Mode) -> &[Binding] {
        self.modes.get(&mode).map(Vec::as_slice).unwrap_or(&[])
    }

    /// Look up `keys` (the pending chord plus the new key) in `mode` and its fallbacks.
    pub fn lookup(&self, mode: Mode, keys: &[Key]) -> Lookup<'_> {
        for m in mode.chain() {
            if let Some(&i) = self.exact.get(&(m, Chord(keys.to_vec()))) {
                return Lookup::Action(&self.modes[&m][i].action);
            }
            if self.prefixes.contains(&(m, keys.to_vec())) {
                return Lookup::Prefix;
            }
        }
        Lookup::Unbound
    }

    /// The shortest chord bound to `action` in `mode` or its fallbacks (for hints): `q` rather than `<C-c>`.
    pub fn chord_for(&self, mode: Mode, action: &Action) -> Option<&Chord> {
        mode.chain().find_map(|m| {
            self.bindings(m)
                .iter()
                .filter(|b| &b.action == action)
                .min_by_key(|b| b.chord.to_string().chars().count())
                .map(|b| &b.chord)
        })
    }

    /// The listing `surgemark keys` prints: per mode, key, action and description.
    pub fn listing(&self) -> String {
        let mut out = format!("keymap: {}\n", self.source);
        for mode in Mode::ALL {
            let b = self.bindings(mode);
            if b.is_empty() {
                continue;
            }
            let falls = mode.fallbacks();
            if falls.is_empty() {
                out.push_str(&format!("\n[{}]\n", mode.name()));
            } else {
                let names: Vec<&str> = falls.iter().map(|m| m.name()).collect();
                out.push_str(&format!(
                    "\n[{}]  (then {})\n",
                    mode.name(),
                    names.join(", ")
                ));
            }
            let kw = b
                .iter()
                .map(|b| b.chord.to_string().chars().count())
                .max()
                .unwrap_or(0);
            let aw = b
                .iter()
                .map(|b| b.action.display().chars().count())
                .max()
                .unwrap_or(0);
            for b in b {
                out.push_str(&format!(
                    "  {:kw$}  {:aw$}  {}\n",
                    b.chord.to_string(),
                    b.action.display(),
                    b.action.description()
                ));
            }
        }
        out
    }
}

/// `dirs::config_dir()/surgemark/keymap.toml`.
pub fn user_keymap_path() -> Option<PathBuf> {
    dirs::config_dir().map(|d| d.join("surgemark").join("keymap.toml"))
}

/// One `"key" = action` pair with its positions in the file.
type RawEntry = (Spanned<String>, Spanned<toml::Value>);

type RawKeymap = BTreeMap<Spanned<String>, BTreeMap<Spanned<String>, Spanned<toml::Value>>>;

fn parse(text: &str, file: &str, depth: usize) -> Result<Keymap, KeymapErrors> {
    let err =
        |line: Option<usize>, mode: Option<&str>, key: Option<&str>, message: String| KeymapError {
            file: file.to_string(),
            line,
            mode: mode.map(str::to_string),
            key: key.map(str::to_string),
            message,
        };
    let raw: RawKeymap = toml::from_str(text).map_err(|e| {
        let line = e.span().map(|s| line_of(text, s.start));
        KeymapErrors(vec![err(
            line,
            None,
            None,
            format!(
                "not a valid keymap file: {}; every table is a mode (or [meta]) holding \"key\" = \"action\" pairs",
                e.message().trim().replace('\n', " ")
            ),
        )])
    })?;

    let mut errors = Vec::new();
    let mut base: Option<Keymap> = None;
    let mut sections: Vec<(Mode, Vec<RawEntry>)> = Vec::new();

    // Sections in file order.
    let mut raw: Vec<_> = raw.into_iter().collect();
    raw.sort_by_key(|(k, _)| k.span().start);
    for (section, entries) in raw {
        let sline = line_of(text, section.span().start);
        let mut entries: Vec<_> = entries.into_iter().collect();
        entries.sort_by_key(|(k, _)| k.span().start);
        if section.get_ref() == "meta" {
            for (k, v) in entries {
                let line = Some(line_of(text, k.span().start));
                match (k.get_ref().as_str(), v.get_ref()) {
                    ("extends", toml::Value::String(name)) => {
                        if depth > 0 {
                            errors.push(err(
                                line,
                                Some("meta"),
                                Some("extends"),
                                "a shipped keymap cannot extend another".into(),
                            ));
                        } else if let Some(t) = shipped(name) {
                            base = Some(parse(t, name, depth + 1)?);
                        } else {
                            let names: Vec<&str> = SHIPPED.iter().map(|(n, _)| *n).collect();
                            errors.push(err(
                                line,
                                Some("meta"),
                                Some("extends"),
                                format!(
                                    "unknown keymap `{name}`: extend one of {}",
                                    names.join(", ")
                                ),
                            ));
                        }
                    }
                    ("extends", _) => errors.push(err(
                        line,
                        Some("meta"),
                        Some("extends"),
                        "`extends` takes the name of a shipped keymap, e.g. \"default\"".into(),
                    )),
                    (other, _) => errors.push(err(
                        line,
                        Some("meta"),
                        Some(other),
                        "unknown setting: [meta] only has `extends`".into(),
                    )),
                }
            }
            continue;
        }
        match Mode::parse(section.get_ref()) {
            Some(m) => sections.push((m, entries)),
            None => {
                let names: Vec<&str> = Mode::ALL.iter().map(|m| m.name()).collect();
                errors.push(err(
                    Some(sline),
                    Some(section.get_ref()),
                    None,
                    format!(
                        "unknown mode; the modes are {} (and [meta])",
                        names.join(", ")
                    ),
                ));
            }
        }
    }

    let mut modes: BTreeMap<Mode, Vec<Binding>> = base.map(|b| b.modes).unwrap_or_default();
    let inherited: HashSet<(Mode, Chord)> = modes
        .iter()
        .flat_map(|(m, bs)| bs.iter().map(move |b| (*m, b.chord.clone())))
        .collect();
    for (mode, entries) in sections {
        let mut seen: HashMap<Chord, (String, usize)> = HashMap::new();
        for (k, v) in entries {
            let line = line_of(text, k.span().start);
            let key_text = k.get_ref().as_str();
            let e = |message: String| err(Some(line), Some(mode.name()), Some(key_text), message);
            let chord = match Chord::parse(key_text) {
                Ok(c) => Some(c),
                Err(m) => {
                    errors.push(e(format!("bad key: {m}")));
                    None
                }
            };
            let action = match parse_action(v.get_ref()) {
                Ok(a) => Some(a),
                Err(m) => {
                    errors.push(e(m));
                    None
                }
            };
            let Some(chord) = chord else { continue };
            if let Some((first, first_line)) = seen.get(&chord) {
                errors.push(e(format!(
                    "`{key_text}` is the same key as {first:?} on line {first_line}; bind each key once per mode"
                )));
                continue;
            }
            seen.insert(chord.clone(), (key_text.to_string(), line));
            let list = modes.entry(mode).or_default();
            let was_inherited = inherited.contains(&(mode, chord.clone()));
            list.retain(|b| b.chord != chord);
            match action {
                Some(None) if !was_inherited => {
                    errors.push(e(
                        "`none` removes an inherited binding, but this key is not bound in the keymap this one extends"
                            .into(),
                    ));
                }
                Some(None) => {}
                Some(Some(action)) => list.push(Binding {
                    chord,
                    action,
                    origin: Origin {
                        file: file.to_string(),
                        line,
                    },
                }),
                None => {}
            }
        }
    }

    // A chord that is a prefix of another in the same lookup chain could never complete.
    for mode in Mode::ALL {
        for other in mode.chain() {
            for a in modes.get(&mode).into_iter().flatten() {
                for b in modes.get(&other).into_iter().flatten() {
                    let a_short = a.chord.is_strict_prefix_of(&b.chord);
                    // Within one mode each pair is seen twice; keep the order where `a` is the short one.
                    if !(a_short || (other != mode && b.chord.is_strict_prefix_of(&a.chord))) {
                        continue;
                    }
                    let (short, short_mode, long, long_mode) = if a_short {
                        (a, mode, b, other)
                    } else {
                        (b, other, a, mode)
                    };
                    // Report at the binding this file wrote (the later one if it wrote both).
                    let at_long = match (short.origin.file == file, long.origin.file == file) {
                        (false, false) => continue,
                        (true, false) => false,
                        (false, true) => true,
                        (true, true) => long.origin.line >= short.origin.line,
                    };
                    let in_mode = |m: Mode, here: Mode| {
                        if m == here {
                            String::new()
                        } else {
                            format!(" in [{}]", m.name())
                        }
                    };
                    let (at, at_mode, message) = if at_long {
                        let w = in_mode(short_mode, long_mode);
                        (
                            long,
                            long_mode,
                            format!(
                                "the chord `{}` starts with `{}`{w} (line {}), which is bound by itself, so the chord could never be typed; rebind one of them",
                                long.chord, short.chord, short.origin.line
                            ),
                        )
                    } else {
                        let w = in_mode(long_mode, short_mode);
                        (
                            short,
                            short_mode,
                            format!(
                                "`{}` is a prefix of the chord `{}`{w} (line {}), which could then never be typed; rebind one of them",
                                short.chord, long.chord, long.origin.line
                            ),
                        )
                    };
                    let e = KeymapError {
                        file: file.to_string(),
                        line: Some(at.origin.line),
                        mode: Some(at_mode.name().to_string()),
                        key: Some(at.chord.to_string()),
                        message,
                    };
                    if !errors.contains(&e) {
                        errors.push(e);
                    }
                }
            }
        }
    }

    if !errors.is_empty() {
        errors.sort_by_key(|e| e.line.unwrap_or(0));
        return Err(KeymapErrors(errors));
    }

    for list in modes.values_mut() {
        list.sort_by(|a, b| {
            a.action
                .order()
                .cmp(&b.action.order())
                .then_with(|| a.chord.cmp(&b.chord))
        });
    }
    let mut exact = HashMap::new();
    let mut prefixes = HashSet::new();
    for (m, list) in &modes {
        for (i, b) in list.iter().enumerate() {
            exact.insert((*m, b.chord.clone()), i);
            for n in 1..b.chord.0.len() {
                prefixes.insert((*m, b.chord.0[..n].to_vec()));
            }
        }
    }
    Ok(Keymap {
        source: file.to_string(),
        modes,
        exact,
        prefixes,
    })
}

/// An action value: `"quit"`, `{ set_label = "G2" }`, or `"none"` (returns `Ok(None)`).
fn parse_action(v: &toml::Value) -> Result<Option<Action>, String> {
    let unknown = |name: &str| match Action::suggest(name) {
        Some(s) => format!(
            "unknown action `{name}` (did you mean `{s}`?); `surgemark keys` lists the actions"
        ),
        None => format!("unknown action `{name}`; `surgemark keys` lists the actions"),
    };
    match v {
        toml::Value::String(name) => {
            if name == "none" {
                return Ok(None);
            }
            match Action::takes_argument(name) {
                None => Err(unknown(name)),
                Some(true) => Err(format!(
                    "action `{name}` needs an argument: write {{ {name} = ... }}"
                )),
                Some(false) => v
                    .clone()
                    .try_into()
                    .map(Some)
                    .map_err(|e| format!("bad action: {}", e.message())),
            }
        }
        toml::Value::Table(t) if t.len() == 1 => {
            let (name, arg) = t.iter().next().expect("one entry");
            match Action::takes_argument(name) {
                None => Err(unknown(name)),
                Some(false) => Err(format!(
                    "action `{name}` takes no argument: write \"{name}\""
                )),
                Some(true) => v
                    .clone()
                    .try_into()
                    .map(Some)
                    .map_err(|e| format!("bad argument {arg} for `{name}`: {}", e.message())),
            }
        }
        _ => Err(
            "an action is a name (\"quit\") or a table with one entry ({ set_label = \"G2\" })"
                .into(),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lookup_with_chords_and_fallbacks() {
        let km = Keymap::from_str(
            "[global]\n\"q\" = \"quit\"\n[normal]\n\"g g\" = \"zoom_reset\"\n\"2\" = { set_label_number = 2 }\n[template]\n\"<Enter>\" = \"template_mark\"\n",
            "t.toml",
        )
        .unwrap();
        let g = Key::char('g');
        assert_eq!(km.lookup(Mode::Normal, &[g]), Lookup::Prefix);
        assert_eq!(
            km.lookup(Mode::Normal, &[g, g]),
            Lookup::Action(&Action::ZoomReset)
        );
        assert_eq!(
            km.lookup(Mode::Template, &[Key::char('q')]),
            Lookup::Action(&Action::Quit)
        );
        assert_eq!(
            km.lookup(Mode::Normal, &[Key::char('2')]),
            Lookup::Action(&Action::SetLabelNumber(2))
        );
        assert_eq!(km.lookup(Mode::Picker, &[Key::char('q')]), Lookup::Unbound);
        assert_eq!(km.lookup(Mode::Normal, &[Key::char('x')]), Lookup::Unbound);
    }

    #[test]
    fn collects_every_error() {
        let text = "[normal]\n\"<C-s>\" = \"save_now\"\n\"<c-s>\" = \"undo\"\n\"k\" = \"frobnicate\"\n\"<Nope>\" = \"quit\"\n\"g\" = \"redo\"\n\"g g\" = \"zoom_reset\"\n[nonsense]\n\"a\" = \"quit\"\n";
        let e = Keymap::from_str(text, "bad.toml").unwrap_err();
        assert_eq!(e.0.len(), 5, "{e}");
        let s = e.to_string();
        assert!(
            s.contains(
                "bad.toml:3: [normal] \"<c-s>\": `<c-s>` is the same key as \"<C-s>\" on line 2"
            ),
            "{s}"
        );
        assert!(s.contains("unknown action `frobnicate`"), "{s}");
        assert!(s.contains("bad key"), "{s}");
        assert!(
            s.contains("bad.toml:7: [normal] \"g g\": the chord `g g` starts with `g` (line 6)"),
            "{s}"
        );
        assert!(s.contains("[nonsense]"), "{s}");
    }

    #[test]
    fn extends_overrides_and_removes() {
        let km = Keymap::from_str(
            "[meta]\nextends = \"default\"\n[global]\n\"q\" = \"none\"\n\"Q\" = \"quit\"\n",
            "u.toml",
        )
        .unwrap();
        assert_eq!(km.lookup(Mode::Normal, &[Key::char('q')]), Lookup::Unbound);
        assert_eq!(
            km.lookup(Mode::Normal, &[Key::char('Q')]),
            Lookup::Action(&Action::Quit)
        );
        assert_eq!(
            km.lookup(Mode::Normal, &[Key::char('?')]),
            Lookup::Action(&Action::ToggleHelp)
        );
    }
}
