//! The session model: metadata plus streams, each stream with its own timestamps (ns) and named numeric
//! channels stored by column.
//!
//! Naming: a stream's `topic` is the ROS topic (`/PSM1/measured_cp`) or, for JIGSAWS, a pseudo-topic
//! (`/jigsaws/PSM1`); a channel's `name` is the flattened field path inside a message
//! (`pose.position.x`, `twist.linear.y`, `position[2]`). The full channel name is `topic/name`, e.g.
//! `/PSM1/measured_cp/pose.position.x`.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::PathBuf;

/// Skill level of the operator, when known (JIGSAWS self-proclaimed levels N / I / E).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Skill {
    Expert,
    Intermediate,
    Novice,
}

impl Skill {
    pub const ALL: [Skill; 3] = [Skill::Expert, Skill::Intermediate, Skill::Novice];

    pub fn name(self) -> &'static str {
        match self {
            Skill::Expert => "expert",
            Skill::Intermediate => "intermediate",
            Skill::Novice => "novice",
        }
    }

    /// Parse `E`/`I`/`N` (JIGSAWS meta files) or the full name, case-insensitively.
    pub fn parse(s: &str) -> Option<Skill> {
        match s.trim().to_ascii_lowercase().as_str() {
            "e" | "expert" => Some(Skill::Expert),
            "i" | "intermediate" => Some(Skill::Intermediate),
            "n" | "novice" => Some(Skill::Novice),
            _ => None,
        }
    }
}

impl fmt::Display for Skill {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Metadata of one recorded session.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SessionMeta {
    /// Stable identifier, e.g. the file stem (`Suturing_B001`).
    pub id: String,
    /// Task name (`suturing`, `knot_tying`, `needle_passing`, `reconstructive_suturing`), when known.
    pub task: Option<String>,
    /// Operator identifier, when known (JIGSAWS user letter, simulated surgeon id).
    pub surgeon: Option<String>,
    pub skill: Option<Skill>,
    /// Where the session was loaded from.
    pub source: PathBuf,
    /// Hex SHA-256 of the source file's bytes (annotation files refer to it).
    pub content_hash: String,
    /// Non-fatal problems found while loading (truncation, clock jumps, skipped messages, ...).
    pub warnings: Vec<String>,
    /// The session was made by surgemark's simulator (MCAP metadata `surgemark.session`, key `simulated`), not
    /// recorded on a robot.
    #[serde(default)]
    pub simulated: bool,
}

/// One numeric channel of a stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Channel {
    /// Flattened field path inside the message, e.g. `pose.position.x`.
    pub name: String,
    /// One value per stream timestamp; NaN where a message did not carry the field.
    pub values: Vec<f64>,
}

/// One stream: a topic (or source) with its own time base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stream {
    pub topic: String,
    /// Message type / schema name (`geometry_msgs/msg/PoseStamped`), empty when unknown.
    pub schema: String,
    /// Timestamps in ns, one per message, non-decreasing after loading.
    pub timestamps: Vec<i64>,
    pub channels: Vec<Channel>,
}

impl Stream {
    pub fn new(topic: impl Into<String>, schema: impl Into<String>) -> Self {
        Stream {
            topic: topic.into(),
            schema: schema.into(),
            timestamps: Vec::new(),
            channels: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.timestamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.timestamps.is_empty()
    }

    pub fn channel(&self, name: &str) -> Option<&Channel> {
        self.channels.iter().find(|c| c.name == name)
    }

    /// Full channel name `topic/name`.
    pub fn full_name(&self, channel: &Channel) -> String {
        format!("{}/{}", self.topic, channel.name)
    }

    /// Mean sampling rate in Hz from the first and last timestamps (0 when fewer than two).
    pub fn rate_hz(&self) -> f64 {
        match (self.timestamps.first(), self.timestamps.last()) {
            (Some(&a), Some(&b)) if b > a && self.len() > 1 => {
                (self.len() - 1) as f64 / ((b - a) as f64 * 1e-9)
            }
            _ => 0.0,
        }
    }
}

/// Arms of a da Vinci / dVRK.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Arm {
    PSM1,
    PSM2,
    PSM3,
    MTML,
    MTMR,
    ECM,
}

impl Arm {
    pub const ALL: [Arm; 6] = [
        Arm::PSM1,
        Arm::PSM2,
        Arm::PSM3,
        Arm::MTML,
        Arm::MTMR,
        Arm::ECM,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Arm::PSM1 => "PSM1",
            Arm::PSM2 => "PSM2",
            Arm::PSM3 => "PSM3",
            Arm::MTML => "MTML",
            Arm::MTMR => "MTMR",
            Arm::ECM => "ECM",
        }
    }

    pub fn parse(s: &str) -> Option<Arm> {
        Arm::ALL
            .into_iter()
            .find(|a| a.name().eq_ignore_ascii_case(s))
    }
}

impl fmt::Display for Arm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Semantic channel groups, so later code asks for "PSM1 position" whatever the source format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Group {
    /// x, y, z in metres.
    Position,
    /// Quaternion x, y, z, w (MCAP) or the 9 rotation-matrix entries row-major (JIGSAWS).
    Orientation,
    /// vx, vy, vz in m/s.
    LinearVelocity,
    /// wx, wy, wz in rad/s.
    AngularVelocity,
    /// Gripper (MTM) or jaw (PSM) angle, one channel, rad.
    Jaw,
    /// fx, fy, fz in N.
    Force,
    /// tx, ty, tz in N m.
    Torque,
    /// Joint positions (measured_js), one channel per joint.
    JointPosition,
}

impl Group {
    pub const ALL: [Group; 8] = [
        Group::Position,
        Group::Orientation,
        Group::LinearVelocity,
        Group::AngularVelocity,
        Group::Jaw,
        Group::Force,
        Group::Torque,
        Group::JointPosition,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Group::Position => "position",
            Group::Orientation => "orientation",
            Group::LinearVelocity => "linear velocity",
            Group::AngularVelocity => "angular velocity",
            Group::Jaw => "jaw",
            Group::Force => "force",
            Group::Torque => "torque",
            Group::JointPosition => "joint position",
        }
    }
}

/// A reference to one channel: index of the stream in `Session::streams` and of the channel in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ChannelRef {
    pub stream: usize,
    pub channel: usize,
}

/// A semantic group of one arm, resolved to concrete channels of a session (in axis order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupChannels {
    pub arm: Arm,
    pub group: Group,
    pub channels: Vec<ChannelRef>,
}

impl GroupChannels {
    /// Label for pickers and legends: "PSM1 position".
    pub fn label(&self) -> String {
        format!("{} {}", self.arm, self.group.name())
    }
}

/// A recorded session: metadata plus streams.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Session {
    pub meta: SessionMeta,
    pub streams: Vec<Stream>,
    /// Semantic groups found in this session (filled by the loaders, see `session::groups`).
    pub groups: Vec<GroupChannels>,
    /// Annotations carried inside the session file (an MCAP written by `surgemark export mcap`; see
    /// `annotate::embedded`). Annotation files next to the session take precedence over these.
    #[serde(skip)]
    pub embedded_annotations: Vec<crate::annotate::embedded::EmbeddedAnnotation>,
    /// Image streams (endoscope cameras), indexed only: `crate::video` decodes their frames.
    #[serde(skip)]
    pub images: Vec<crate::session::images::ImageStream>,
}

impl Session {
    pub fn stream(&self, topic: &str) -> Option<&Stream> {
        self.streams.iter().find(|s| s.topic == topic)
    }

    /// Look a channel up by its full name `topic/name`.
    pub fn find_channel(&self, full_name: &str) -> Option<ChannelRef> {
        for (si, s) in self.streams.iter().enumerate() {
            if let Some(rest) = full_name.strip_prefix(s.topic.as_str())
                && let Some(name) = rest.strip_prefix('/')
                && let Some(ci) = s.channels.iter().position(|c| c.name == name)
            {
                return Some(ChannelRef {
                    stream: si,
                    channel: ci,
                });
            }
        }
        None
    }

    pub fn channel(&self, r: ChannelRef) -> (&Stream, &Channel) {
        let s = &self.streams[r.stream];
        (s, &s.channels[r.channel])
    }

    pub fn group(&self, arm: Arm, group: Group) -> Option<&GroupChannels> {
        self.groups
            .iter()
            .find(|g| g.arm == arm && g.group == group)
    }

    /// Earliest and latest timestamp over all streams, in ns.
    pub fn time_range(&self) -> Option<(i64, i64)> {
        let mut lo = i64::MAX;
        let mut hi = i64::MIN;
        for s in &self.streams {
            if let (Some(&a), Some(&b)) = (s.timestamps.first(), s.timestamps.last()) {
                lo = lo.min(a);
                hi = hi.max(b);
            }
        }
        (lo <= hi).then_some((lo, hi))
    }

    /// First timestamp and end of the session: the end is the latest over streams of the last timestamp plus
    /// that stream's median sample interval (the duration of its last sample). Annotation segments must lie
    /// within it.
    pub fn span(&self) -> Option<(i64, i64)> {
        let (start, _) = self.time_range()?;
        let end = self
            .streams
            .iter()
            .filter_map(|s| {
                let last = *s.timestamps.last()?;
                let mut d: Vec<i64> = s.timestamps.windows(2).map(|w| w[1] - w[0]).collect();
                d.sort_unstable();
                Some(last.saturating_add(d.get(d.len() / 2).copied().unwrap_or(0).max(0)))
            })
            .max()?;
        Some((start, end))
    }

    /// Whether the recording has tool-tip force channels (its annotations get a force-state track).
    pub fn has_force(&self) -> bool {
        self.groups.iter().any(|g| g.group == Group::Force)
    }

    pub fn duration_s(&self) -> f64 {
        self.time_range()
            .map(|(a, b)| (b - a) as f64 * 1e-9)
            .unwrap_or(0.0)
    }

    pub fn message_count(&self) -> usize {
        self.streams.iter().map(|s| s.len()).sum()
    }
}
