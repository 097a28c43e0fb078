//! Channel maps: which topics and fields of a lab's recordings are the models' feature groups
//! ("PSM1 position", "PSM2 jaw", ...). A TOML file, one table per arm, one key per group:
//!
//! ```toml
//! [meta]
//! builtin = true     # optional, default true: the built-in dVRK / CRTK names still apply to what is not listed
//!
//! [PSM1]
//! position = "/lab/left/tool_pose pose.position"     # "TOPIC FIELD": FIELD.x, FIELD.y, FIELD.z
//! orientation = "/lab/left/tool_pose pose.orientation"
//! linear_velocity = "/lab/left/tool_twist twist.linear"
//! jaw = "/lab/left/grip data"                        # one channel, by its name
//!
//! [PSM2]
//! position = { topic = "/lab/right/tip", channels = ["px", "py", "pz"] }
//! ```
//!
//! - Tables are arms (`PSM1`…`PSM3`, `MTML`, `MTMR`, `ECM`, any case) or `[meta]`; keys are group names
//!   (`position`, `orientation`, `linear_velocity`, `angular_velocity`, `jaw`, `force`, `torque`,
//!   `joint_position`; a space may stand for the `_`).
//! - A value is `"TOPIC FIELD"` (the topic, a space, the field) or `{ topic = "...", field = "..." }` or
//!   `{ topic = "...", channels = [...] }` naming the channels in axis order. A FIELD is read as: for position,
//!   velocities, force, torque the three channels `FIELD.x`, `FIELD.y`, `FIELD.z`; for orientation
//!   `FIELD.{x,y,z,w}` or the nine `FIELD[0]`…`FIELD[8]` of a row-major matrix; for the jaw the channel named
//!   FIELD (or `FIELD[0]`, or the first `FIELD <joint>`); for joint positions `FIELD[i]` or `FIELD <joint>` in
//!   message order. Channel names are surgemark's (`surgemark info FILE` lists them).
//! - Entries of a map win over the built-in names; a group a map does not list is found by the built-in names
//!   unless `[meta] builtin = false`.
//!
//! The built-in map ([`ChannelMap::builtin`], [`BUILTIN_TOPICS`]) is the dVRK's: the arm is the first topic
//! component naming one (`/PSM1/measured_cp`, `/dvrk/PSM1/position_cartesian_current`), and the rest of the topic
//! picks the message kind, CRTK names (dVRK ≥ 2) before dVRK 1.x names before any other topic; see
//! [`crate::session::groups`] for the field names of each kind.
//!
//! Loading collects every problem in one pass ([`MapErrors`]), each naming file and line: a bad TOML, an unknown
//! arm or group, a bad value or field syntax. [`ChannelMap::check_topics`] adds the topics no recording has.

use super::{Arm, Group, Stream};
use crate::lines::line_of;
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// The kind of message a built-in topic carries, which decides the groups looked for in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A pose: position and orientation.
    Pose,
    /// A twist: linear and angular velocity.
    Twist,
    /// A wrench: force and torque.
    Wrench,
    /// A joint state of the arm's joints.
    Joints,
    /// A joint state of the jaw or gripper.
    Jaw,
    /// Any other topic under an arm: every group by its generic channel names.
    Other,
}

/// One rule of the built-in map: topics whose part after the arm is `suffix` carry `source`; a lower `rank`
/// wins when two topics give the same group of an arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicRule {
    pub suffix: &'static str,
    pub rank: u8,
    pub source: Source,
}

/// The built-in topic names: CRTK (dVRK ≥ 2, rank 0) and dVRK 1.x (rank 1). Any other topic under an arm
/// ranks 2 ([`Source::Other`]); command topics ([`is_command_topic`]) are never read.
pub const BUILTIN_TOPICS: &[TopicRule] = &[
    TopicRule {
        suffix: "measured_cp",
        rank: 0,
        source: Source::Pose,
    },
    TopicRule {
        suffix: "measured_cv",
        rank: 0,
        source: Source::Twist,
    },
    TopicRule {
        suffix: "body/measured_cf",
        rank: 0,
        source: Source::Wrench,
    },
    TopicRule {
        suffix: "measured_js",
        rank: 0,
        source: Source::Joints,
    },
    TopicRule {
        suffix: "jaw/measured_js",
        rank: 0,
        source: Source::Jaw,
    },
    TopicRule {
        suffix: "gripper/measured_js",
        rank: 0,
        source: Source::Jaw,
    },
    TopicRule {
        suffix: "position_cartesian_current",
        rank: 1,
        source: Source::Pose,
    },
    TopicRule {
        suffix: "twist_body_current",
        rank: 1,
        source: Source::Twist,
    },
    TopicRule {
        suffix: "wrench_body_current",
        rank: 1,
        source: Source::Wrench,
    },
    TopicRule {
        suffix: "state_joint_current",
        rank: 1,
        source: Source::Joints,
    },
    TopicRule {
        suffix: "state_jaw_current",
        rank: 1,
        source: Source::Jaw,
    },
    TopicRule {
        suffix: "state_gripper_current",
        rank: 1,
        source: Source::Jaw,
    },
];

/// Rank of topics under an arm that no built-in rule names.
pub const OTHER_RANK: u8 = 2;

/// Command topics (`setpoint_*`, `servo_*`, `move_*`, `goal`): what the arm was told, not what it did.
pub fn is_command_topic(suffix: &str) -> bool {
    suffix.split('/').any(|p| {
        p.starts_with("setpoint") || p.starts_with("servo") || p.starts_with("move") || p == "goal"
    })
}

/// Where a mapped group's channels are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FieldSpec {
    /// A field prefix, read as the module documentation says per group.
    Field(String),
    /// The channels by name, in axis order.
    Channels(Vec<String>),
}

/// One entry of a channel map: `[arm] group = "topic field"`, with its line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapEntry {
    pub arm: Arm,
    pub group: Group,
    pub topic: String,
    pub fields: FieldSpec,
    /// 1-based line in the file.
    pub line: usize,
}

/// A channel map: a lab's entries, then (with `builtin`) the built-in dVRK / CRTK names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelMap {
    /// The file it was read from; `None` for the built-in map.
    pub file: Option<PathBuf>,
    pub entries: Vec<MapEntry>,
    /// Whether the built-in names apply to the groups the entries leave out.
    pub builtin: bool,
}

impl Default for ChannelMap {
    fn default() -> Self {
        Self::builtin()
    }
}

/// One problem of a channel map file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapError {
    pub file: PathBuf,
    /// 1-based; `None` when the problem is the whole file (unreadable).
    pub line: Option<usize>,
    pub message: String,
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Every problem found in a channel map, in line order.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct MapErrors(pub Vec<MapError>);

impl fmt::Display for MapErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str("\n")?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

/// A group name as written in a map (`linear_velocity`, `linear velocity`, `Jaw`).
pub fn parse_group(s: &str) -> Option<Group> {
    let norm = s.trim().to_ascii_lowercase().replace(['_', '-'], " ");
    let norm = norm.split_whitespace().collect::<Vec<_>>().join(" ");
    Group::ALL.into_iter().find(|g| g.name() == norm)
}

/// The name a map writes for a group (`linear_velocity`).
pub fn group_key(g: Group) -> String {
    g.name().replace(' ', "_")
}

/// Is `s` a field or channel name as surgemark names channels: dot-separated identifiers, each optionally
/// indexed (`pose.position`, `rotation[3]`), optionally followed by one space and a joint name
/// (`position outer_yaw`)?
fn field_syntax_ok(s: &str) -> bool {
    let (path, joint) = match s.split_once(' ') {
        Some((p, j)) => (p, Some(j)),
        None => (s, None),
    };
    let ident = |t: &str| {
        let mut c = t.chars();
        c.next()
            .is_some_and(|f| f.is_ascii_alphabetic() || f == '_')
            && c.all(|x| x.is_ascii_alphanumeric() || x == '_')
    };
    let part_ok = |p: &str| match p.split_once('[') {
        None => ident(p),
        Some((name, rest)) => {
            ident(name)
                && rest
                    .strip_suffix(']')
                    .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
        }
    };
    !path.is_empty()
        && path.split('.').all(part_ok)
        && joint.is_none_or(|j| !j.is_empty() && !j.contains(char::is_whitespace))
}

fn topic_syntax_ok(t: &str) -> bool {
    t.starts_with('/') && t.len() > 1 && !t.contains(char::is_whitespace) && !t.ends_with('/')
}

/// How many channels a group takes (orientation: 4 or 9; joint positions: any).
fn widths(g: Group) -> &'static [usize] {
    match g {
        Group::Position
        | Group::LinearVelocity
        | Group::AngularVelocity
        | Group::Force
        | Group::Torque => &[3],
        Group::Orientation => &[4, 9],
        Group::Jaw => &[1],
        Group::JointPosition => &[],
    }
}

const VALUE_HELP: &str = "write \"TOPIC FIELD\" (e.g. \"/lab/left/pose pose.position\"), { topic = \"...\", field = \"...\" } or { topic = \"...\", channels = [\"...\"] }";

type RawMap = BTreeMap<Spanned<String>, BTreeMap<Spanned<String>, Spanned<toml::Value>>>;

impl ChannelMap {
    /// The built-in map: no entries, the dVRK / CRTK names.
    pub fn builtin() -> Self {
        ChannelMap {
            file: None,
            entries: Vec::new(),
            builtin: true,
        }
    }

    /// Read and check a channel map file.
    pub fn load(path: &Path) -> Result<ChannelMap, MapErrors> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            MapErrors(vec![MapError {
                file: path.to_path_buf(),
                line: None,
                message: format!("cannot read the channel map: {e}"),
            }])
        })?;
        Self::parse(&text, path)
    }

    /// Parse the text of a channel map (`file` names it in errors).
    pub fn parse(text: &str, file: &Path) -> Result<ChannelMap, MapErrors> {
        let err = |line: Option<usize>, message: String| MapError {
            file: file.to_path_buf(),
            line,
            message,
        };
        let raw: RawMap = toml::from_str(text).map_err(|e| {
            MapErrors(vec![err(
                e.span().map(|s| line_of(text, s.start)),
                format!(
                    "not a valid channel map: {}; every table is an arm ([PSM1], [PSM2], ...) or [meta] holding group = \"TOPIC FIELD\" pairs",
                    e.message().trim().replace('\n', " ")
                ),
            )])
        })?;
        let mut errors = Vec::new();
        let mut map = ChannelMap {
            file: Some(file.to_path_buf()),
            entries: Vec::new(),
            builtin: true,
        };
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
                        ("builtin", toml::Value::Boolean(b)) => map.builtin = *b,
                        ("builtin", _) => errors.push(err(
                            line,
                            "[meta] builtin must be true or false".to_string(),
                        )),
                        (other, _) => errors.push(err(
                            line,
                            format!(
                                "[meta] {other:?}: unknown setting (the one setting is `builtin`)"
                            ),
                        )),
                    }
                }
                continue;
            }
            let Some(arm) = Arm::parse(section.get_ref()) else {
                errors.push(err(
                    Some(sline),
                    format!(
                        "unknown arm [{}] (PSM1, PSM2, PSM3, MTML, MTMR, ECM, or [meta])",
                        section.get_ref()
                    ),
                ));
                continue;
            };
            for (k, v) in entries {
                let line = line_of(text, k.span().start);
                let e = |m: String| err(Some(line), format!("[{arm}] {:?}: {m}", k.get_ref()));
                let Some(group) = parse_group(k.get_ref()) else {
                    let names: Vec<String> = Group::ALL.iter().map(|g| group_key(*g)).collect();
                    errors.push(e(format!("unknown group ({})", names.join(", "))));
                    continue;
                };
                match parse_value(v.get_ref()) {
                    Ok((topic, fields)) => {
                        if !topic_syntax_ok(&topic) {
                            errors.push(e(format!(
                                "bad topic {topic:?}: a topic starts with / and has no spaces"
                            )));
                            continue;
                        }
                        let names: Vec<&String> = match &fields {
                            FieldSpec::Field(f) => vec![f],
                            FieldSpec::Channels(c) => c.iter().collect(),
                        };
                        if let Some(bad) = names.iter().find(|n| !field_syntax_ok(n)) {
                            errors.push(e(format!(
                                "bad field syntax {bad:?}: fields are dot-separated names, each optionally indexed, as `surgemark info FILE` lists channels (pose.position, twist.linear, position[0], position jaw)"
                            )));
                            continue;
                        }
                        if let FieldSpec::Channels(c) = &fields {
                            let w = widths(group);
                            if !w.is_empty() && !w.contains(&c.len()) {
                                errors.push(e(format!(
                                    "{} channels given, a {} takes {}",
                                    c.len(),
                                    group.name(),
                                    w.iter()
                                        .map(|n| n.to_string())
                                        .collect::<Vec<_>>()
                                        .join(" or ")
                                )));
                                continue;
                            }
                        }
                        map.entries.push(MapEntry {
                            arm,
                            group,
                            topic,
                            fields,
                            line,
                        });
                    }
                    Err(m) => errors.push(e(m)),
                }
            }
        }
        if errors.is_empty() {
            Ok(map)
        } else {
            errors.sort_by_key(|e| e.line.unwrap_or(0));
            Err(MapErrors(errors))
        }
    }

    /// The entry for an arm's group, if the map names one.
    pub fn entry(&self, arm: Arm, group: Group) -> Option<&MapEntry> {
        self.entries
            .iter()
            .find(|e| e.arm == arm && e.group == group)
    }

    /// The problems of this map against the recordings of a folder, each with its line: a topic that no
    /// recording has, and a topic that some have but whose fields none of them has. `recordings` are
    /// (name, streams) of every recording.
    pub fn check_topics(&self, recordings: &[(String, &[Stream])]) -> Vec<MapError> {
        let file = self.file.clone().unwrap_or_default();
        let mut out = Vec::new();
        for e in &self.entries {
            let with_topic: Vec<&Stream> = recordings
                .iter()
                .filter_map(|(_, streams)| streams.iter().find(|s| s.topic == e.topic))
                .collect();
            let what = format!("[{}] {}", e.arm, group_key(e.group));
            if with_topic.is_empty() {
                let mut topics: Vec<&str> = recordings
                    .iter()
                    .flat_map(|(_, s)| s.iter().map(|s| s.topic.as_str()))
                    .collect();
                topics.sort();
                topics.dedup();
                let shown: Vec<&str> = topics.iter().take(12).copied().collect();
                out.push(MapError {
                    file: file.clone(),
                    line: Some(e.line),
                    message: format!(
                        "{what}: no recording in the folder has the topic {} (their topics: {}{})",
                        e.topic,
                        shown.join(", "),
                        if topics.len() > shown.len() {
                            ", …"
                        } else {
                            ""
                        }
                    ),
                });
                continue;
            }
            let found = with_topic.iter().any(|s| {
                let names: Vec<&str> = s.channels.iter().map(|c| c.name.as_str()).collect();
                super::groups::entry_channels(e, &names).is_some()
            });
            if !found {
                let s = with_topic[0];
                let names: Vec<&str> = s
                    .channels
                    .iter()
                    .take(12)
                    .map(|c| c.name.as_str())
                    .collect();
                out.push(MapError {
                    file: file.clone(),
                    line: Some(e.line),
                    message: format!(
                        "{what}: {} has no {} channels {} (its channels: {}{})",
                        e.topic,
                        e.group.name(),
                        match &e.fields {
                            FieldSpec::Field(f) => f.clone(),
                            FieldSpec::Channels(c) => c.join(", "),
                        },
                        names.join(", "),
                        if s.channels.len() > names.len() {
                            ", …"
                        } else {
                            ""
                        }
                    ),
                });
            }
        }
        out
    }
}

/// A map value: `"TOPIC FIELD"`, `{ topic, field }` or `{ topic, channels }`.
fn parse_value(v: &toml::Value) -> Result<(String, FieldSpec), String> {
    match v {
        toml::Value::String(s) => {
            let s = s.trim();
            match s.split_once(char::is_whitespace) {
                Some((t, f)) if !f.trim().is_empty() => {
                    Ok((t.to_string(), FieldSpec::Field(f.trim().to_string())))
                }
                _ => Err(format!(
                    "bad field syntax {s:?}: no field after the topic; {VALUE_HELP}"
                )),
            }
        }
        toml::Value::Table(t) => {
            if let Some(k) = t
                .keys()
                .find(|k| !["topic", "field", "channels"].contains(&k.as_str()))
            {
                return Err(format!("unknown key {k:?}; {VALUE_HELP}"));
            }
            let topic = t
                .get("topic")
                .and_then(|v| v.as_str())
                .ok_or_else(|| format!("no `topic` string; {VALUE_HELP}"))?
                .to_string();
            match (t.get("field"), t.get("channels")) {
                (Some(toml::Value::String(f)), None) => {
                    Ok((topic, FieldSpec::Field(f.trim().to_string())))
                }
                (None, Some(toml::Value::Array(a))) if !a.is_empty() => {
                    let names: Option<Vec<String>> =
                        a.iter().map(|x| x.as_str().map(str::to_string)).collect();
                    names
                        .map(|n| (topic, FieldSpec::Channels(n)))
                        .ok_or_else(|| format!("`channels` must be strings; {VALUE_HELP}"))
                }
                (Some(_), Some(_)) => Err(format!("both `field` and `channels`; {VALUE_HELP}")),
                _ => Err(format!(
                    "`field` must be a string or `channels` a non-empty list of strings; {VALUE_HELP}"
                )),
            }
        }
        _ => Err(format!("bad field syntax: {VALUE_HELP}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_syntax() {
        for ok in [
            "pose.position",
            "position[0]",
            "position jaw",
            "data",
            "rotation",
            "a_b.c1[12]",
        ] {
            assert!(field_syntax_ok(ok), "{ok}");
        }
        for bad in [
            "",
            "pose..position",
            "pose.",
            ".x",
            "x[",
            "x[a]",
            "x[]",
            "1x",
            "p  q",
            "p q r",
        ] {
            assert!(!field_syntax_ok(bad), "{bad}");
        }
    }

    #[test]
    fn groups_parse_in_either_spelling() {
        assert_eq!(parse_group("linear_velocity"), Some(Group::LinearVelocity));
        assert_eq!(parse_group("Joint Position"), Some(Group::JointPosition));
        assert_eq!(parse_group("velocity"), None);
        assert_eq!(group_key(Group::AngularVelocity), "angular_velocity");
    }
}
