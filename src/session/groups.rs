//! dVRK / da Vinci conventions → semantic channel groups ("PSM1 position"), whatever the source format.
//!
//! Works purely from a stream's topic and channel names, so every loader (MCAP, ROS 1 bags, JIGSAWS import, the
//! simulator) gets the same groups. A lab's channel map ([`super::channel_map`], [`find_groups_with`]) names its
//! own topics first; the built-in map ([`super::channel_map::BUILTIN_TOPICS`]) is the dVRK's:
//!
//! - The arm is the first topic component naming one (`PSM1`…`PSM3`, `MTML`, `MTMR`, `ECM`, any case):
//!   `/PSM1/measured_cp`, `/dvrk/MTML/gripper/measured_js`, `/jigsaws/PSM1`.
//! - What follows the arm picks the source: dVRK ≥ 2 topics `measured_cp` (PoseStamped, or TransformStamped
//!   before dVRK 2.2), `measured_cv` (TwistStamped), `body/measured_cf` (WrenchStamped), `measured_js`,
//!   `jaw/measured_js`, `gripper/measured_js` (JointState) rank first; the dVRK 1.x names
//!   (`position_cartesian_current`, `twist_body_current`, `wrench_body_current`, `state_joint_current`,
//!   `state_jaw_current`, `state_gripper_current`) second; any other topic (e.g. a JIGSAWS pseudo-topic
//!   `/jigsaws/PSM1`, `local/measured_cp`) third. Command topics (`setpoint_*`, `servo_*`, `move_*`, `goal`)
//!   are never used. When two streams give the same group of an arm, the better-ranked one (then the first) wins.
//! - Channels by name: position `pose.position.{x,y,z}` / `transform.translation.*` / `position.*`;
//!   orientation `pose.orientation.{x,y,z,w}` / `transform.rotation.*` / `orientation.*`, or a rotation
//!   matrix `rotation[0..9]` (row-major); linear velocity `twist.linear.*` / `linear_velocity.*` /
//!   `velocity.linear.*`; angular velocity `twist.angular.*` / `angular_velocity.*` / `velocity.angular.*`;
//!   force `wrench.force.*` / `force.*`; torque `wrench.torque.*` / `torque.*`; jaw `position[0]` (or the
//!   first `position <joint>`, a joint state with names) of a `jaw/` or `gripper/` joint state, or a channel
//!   named `jaw`, `jaw_angle`, `gripper` or `gripper_angle`; joint positions `position[i]` of `measured_js`, or
//!   its `position <joint>` channels in message order.

use super::channel_map::{self, ChannelMap, FieldSpec, MapEntry, Source};
use super::{Arm, ChannelRef, Group, GroupChannels, Session, Stream};

const POSITION: &[&str] = &["pose.position", "transform.translation", "position"];
const ORIENTATION: &[&str] = &["pose.orientation", "transform.rotation", "orientation"];
const LINEAR: &[&str] = &["twist.linear", "linear_velocity", "velocity.linear"];
const ANGULAR: &[&str] = &["twist.angular", "angular_velocity", "velocity.angular"];
const FORCE: &[&str] = &["wrench.force", "force"];
const TORQUE: &[&str] = &["wrench.torque", "torque"];
const MATRIX: &[&str] = &["rotation", "rotation_matrix"];
const JAW_NAMES: &[&str] = &["jaw", "jaw_angle", "gripper", "gripper_angle"];

/// Rank (lower is better) and kind of a topic suffix after the arm under the built-in map
/// ([`channel_map::BUILTIN_TOPICS`]); `None` for command topics.
fn classify(suffix: &str) -> Option<(u8, Source)> {
    if let Some(r) = channel_map::BUILTIN_TOPICS
        .iter()
        .find(|r| r.suffix == suffix)
    {
        return Some((r.rank, r.source));
    }
    if channel_map::is_command_topic(suffix) {
        return None;
    }
    Some((channel_map::OTHER_RANK, Source::Other))
}

/// Split a topic into its arm and the suffix after the arm's component.
pub fn arm_and_suffix(topic: &str) -> Option<(Arm, String)> {
    let parts: Vec<&str> = topic.split('/').filter(|p| !p.is_empty()).collect();
    let i = parts.iter().position(|p| Arm::parse(p).is_some())?;
    let arm = Arm::parse(parts[i])?;
    Some((arm, parts[i + 1..].join("/")))
}

fn find_axes<P: AsRef<str>>(names: &[&str], prefixes: &[P], axes: &[&str]) -> Option<Vec<usize>> {
    prefixes.iter().find_map(|p| {
        let p = p.as_ref();
        axes.iter()
            .map(|a| {
                let want = format!("{p}.{a}");
                names.iter().position(|n| *n == want)
            })
            .collect::<Option<Vec<usize>>>()
    })
}

/// Joint-state channels named by joint (`position outer_yaw`), in message order.
fn named(names: &[&str], field: &str) -> Vec<usize> {
    names
        .iter()
        .enumerate()
        .filter(|(_, n)| {
            n.strip_prefix(field)
                .and_then(|r| r.strip_prefix(' '))
                .is_some_and(|j| !j.is_empty())
        })
        .map(|(i, _)| i)
        .collect()
}

fn find_indexed(names: &[&str], field: &str) -> Vec<usize> {
    let mut found: Vec<(usize, usize)> = names
        .iter()
        .enumerate()
        .filter_map(|(ci, n)| {
            let rest = n
                .strip_prefix(field)?
                .strip_prefix('[')?
                .strip_suffix(']')?;
            Some((rest.parse::<usize>().ok()?, ci))
        })
        .collect();
    found.sort();
    found.into_iter().map(|(_, ci)| ci).collect()
}

/// Groups one stream offers: (arm, group, rank, channel indices in axis order).
pub fn stream_groups(topic: &str, names: &[&str]) -> Vec<(Arm, Group, u8, Vec<usize>)> {
    let Some((arm, suffix)) = arm_and_suffix(topic) else {
        return Vec::new();
    };
    let Some((rank, source)) = classify(&suffix) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let xyz = ["x", "y", "z"];
    let mut add = |g: Group, chans: Option<Vec<usize>>| {
        if let Some(c) = chans
            && !c.is_empty()
        {
            out.push((arm, g, rank, c));
        }
    };
    let named = |field: &str| named(names, field);
    match source {
        Source::Joints => {
            let indexed = find_indexed(names, "position");
            add(
                Group::JointPosition,
                Some(if indexed.is_empty() {
                    named("position")
                } else {
                    indexed
                }),
            )
        }
        Source::Jaw => add(
            Group::Jaw,
            names
                .iter()
                .position(|n| *n == "position[0]")
                .or_else(|| named("position").first().copied())
                .map(|i| vec![i]),
        ),
        Source::Pose | Source::Twist | Source::Wrench | Source::Other => {}
    }
    if matches!(source, Source::Pose | Source::Other) {
        add(Group::Position, find_axes(names, POSITION, &xyz));
        let quat = find_axes(names, ORIENTATION, &["x", "y", "z", "w"]);
        let matrix = MATRIX.iter().find_map(|f| {
            let m = find_indexed(names, f);
            (m.len() == 9).then_some(m)
        });
        add(Group::Orientation, quat.or(matrix));
    }
    if matches!(source, Source::Twist | Source::Other) {
        add(Group::LinearVelocity, find_axes(names, LINEAR, &xyz));
        add(Group::AngularVelocity, find_axes(names, ANGULAR, &xyz));
    }
    if matches!(source, Source::Wrench | Source::Other) {
        add(Group::Force, find_axes(names, FORCE, &xyz));
        add(Group::Torque, find_axes(names, TORQUE, &xyz));
    }
    if source == Source::Other {
        add(
            Group::Jaw,
            JAW_NAMES
                .iter()
                .find_map(|j| names.iter().position(|n| n == j))
                .map(|i| vec![i]),
        );
    }
    out
}

/// The semantic groups of a session's streams under the built-in map, sorted by arm then group.
pub fn find_groups(streams: &[Stream]) -> Vec<GroupChannels> {
    find_groups_with(streams, &ChannelMap::builtin())
}

/// The channels of a channel-map entry among a stream's channel names, in axis order (see
/// [`channel_map`] for how a field is read per group); `None` when they are not all there.
pub fn entry_channels(e: &MapEntry, names: &[&str]) -> Option<Vec<usize>> {
    let exact = |n: &str| names.iter().position(|x| *x == n);
    let xyz = ["x", "y", "z"];
    let found = match &e.fields {
        FieldSpec::Channels(c) => c.iter().map(|n| exact(n)).collect::<Option<Vec<usize>>>(),
        FieldSpec::Field(f) => match e.group {
            Group::Position
            | Group::LinearVelocity
            | Group::AngularVelocity
            | Group::Force
            | Group::Torque => find_axes(names, &[f], &xyz),
            Group::Orientation => find_axes(names, &[f], &["x", "y", "z", "w"]).or_else(|| {
                let m = find_indexed(names, f);
                (m.len() == 9).then_some(m)
            }),
            Group::Jaw => exact(f)
                .or_else(|| exact(&format!("{f}[0]")))
                .or_else(|| named(names, f).first().copied())
                .map(|i| vec![i]),
            Group::JointPosition => {
                let indexed = find_indexed(names, f);
                Some(if indexed.is_empty() {
                    named(names, f)
                } else {
                    indexed
                })
            }
        },
    };
    found.filter(|c| !c.is_empty())
}

/// The semantic groups of a session's streams under a channel map, sorted by arm then group: the map's
/// entries first, then (unless the map turns them off) the built-in names for the groups it leaves out.
pub fn find_groups_with(streams: &[Stream], map: &ChannelMap) -> Vec<GroupChannels> {
    let mut best: Vec<(Arm, Group, u8, usize, Vec<usize>)> = Vec::new();
    for e in &map.entries {
        for (si, s) in streams.iter().enumerate() {
            if s.topic != e.topic {
                continue;
            }
            let names: Vec<&str> = s.channels.iter().map(|c| c.name.as_str()).collect();
            if let Some(chans) = entry_channels(e, &names) {
                best.push((e.arm, e.group, 0, si, chans));
                break;
            }
        }
    }
    if map.builtin {
        for (si, s) in streams.iter().enumerate() {
            let names: Vec<&str> = s.channels.iter().map(|c| c.name.as_str()).collect();
            for (arm, group, rank, chans) in stream_groups(&s.topic, &names) {
                // Built-in ranks come after every entry of the map.
                let rank = rank + 1;
                // An entry the recording resolved keeps its group; one whose topic or fields this
                // recording lacks leaves the group to the built-in names.
                match best.iter_mut().find(|b| b.0 == arm && b.1 == group) {
                    Some(b) if b.2 == 0 => {}
                    Some(b) if rank < b.2 => *b = (arm, group, rank, si, chans),
                    Some(_) => {}
                    None => best.push((arm, group, rank, si, chans)),
                }
            }
        }
    }
    best.sort_by_key(|b| (b.0, b.1));
    best.into_iter()
        .map(|(arm, group, _, si, chans)| GroupChannels {
            arm,
            group,
            channels: chans
                .into_iter()
                .map(|ci| ChannelRef {
                    stream: si,
                    channel: ci,
                })
                .collect(),
        })
        .collect()
}

/// Up to `max` plots of a session as (title, channels): the semantic groups in the order PSM
/// positions, forces, PSM1 velocity, jaws, MTM positions; for a session without any, the first three
/// channels of each stream. What the TUI opens with and `surgemark plot` draws by default.
pub fn default_panels(s: &Session, max: usize) -> Vec<(String, Vec<ChannelRef>)> {
    let prefs = [
        (Arm::PSM1, Group::Position),
        (Arm::PSM2, Group::Position),
        (Arm::PSM1, Group::Force),
        (Arm::PSM2, Group::Force),
        (Arm::PSM1, Group::LinearVelocity),
        (Arm::PSM1, Group::Jaw),
        (Arm::PSM2, Group::Jaw),
        (Arm::MTML, Group::Position),
        (Arm::MTMR, Group::Position),
    ];
    let mut plots: Vec<(String, Vec<ChannelRef>)> = prefs
        .iter()
        .filter_map(|(a, g)| s.group(*a, *g))
        .filter(|g| !g.channels.is_empty())
        .take(max)
        .map(|g| (g.label(), g.channels.clone()))
        .collect();
    if plots.is_empty() {
        for (si, st) in s.streams.iter().enumerate() {
            if st.channels.is_empty() {
                continue;
            }
            let channels: Vec<ChannelRef> = (0..st.channels.len().min(3))
                .map(|ci| ChannelRef {
                    stream: si,
                    channel: ci,
                })
                .collect();
            plots.push((st.topic.clone(), channels));
            if plots.len() >= max {
                break;
            }
        }
    }
    plots
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::Channel;

    fn stream(topic: &str, names: &[&str]) -> Stream {
        Stream {
            topic: topic.into(),
            schema: String::new(),
            timestamps: vec![0],
            channels: names
                .iter()
                .map(|n| Channel {
                    name: n.to_string(),
                    values: vec![0.0],
                })
                .collect(),
        }
    }

    #[test]
    fn dvrk_topics_map_to_groups() {
        let streams = vec![
            stream(
                "/PSM1/measured_cp",
                &[
                    "pose.position.x",
                    "pose.position.y",
                    "pose.position.z",
                    "pose.orientation.x",
                    "pose.orientation.y",
                    "pose.orientation.z",
                    "pose.orientation.w",
                ],
            ),
            stream(
                "/PSM1/body/measured_cf",
                &[
                    "wrench.force.x",
                    "wrench.force.y",
                    "wrench.force.z",
                    "wrench.torque.x",
                    "wrench.torque.y",
                    "wrench.torque.z",
                ],
            ),
            stream(
                "/PSM1/jaw/measured_js",
                &["position[0]", "velocity[0]", "effort[0]"],
            ),
            stream(
                "/MTML/measured_js",
                &["position[1]", "position[0]", "velocity[0]"],
            ),
            stream(
                "/MTMR/measured_cp",
                &[
                    "transform.translation.x",
                    "transform.translation.y",
                    "transform.translation.z",
                    "transform.rotation.x",
                    "transform.rotation.y",
                    "transform.rotation.z",
                    "transform.rotation.w",
                ],
            ),
            stream(
                "/PSM1/setpoint_cp",
                &["pose.position.x", "pose.position.y", "pose.position.z"],
            ),
        ];
        let g = find_groups(&streams);
        let labels: Vec<String> = g.iter().map(|g| g.label()).collect();
        assert_eq!(
            labels,
            vec![
                "PSM1 position",
                "PSM1 orientation",
                "PSM1 jaw",
                "PSM1 force",
                "PSM1 torque",
                "MTML joint position",
                "MTMR position",
                "MTMR orientation"
            ]
        );
        let jp = &g[5];
        assert_eq!(
            jp.channels,
            vec![
                ChannelRef {
                    stream: 3,
                    channel: 1
                },
                ChannelRef {
                    stream: 3,
                    channel: 0
                }
            ]
        );
        assert_eq!(
            g[2].channels,
            vec![ChannelRef {
                stream: 2,
                channel: 0
            }]
        );
    }

    #[test]
    fn generic_names_rank_below_dvrk_topics() {
        let streams = vec![
            stream(
                "/jigsaws/PSM2",
                &[
                    "position.x",
                    "position.y",
                    "position.z",
                    "linear_velocity.x",
                    "linear_velocity.y",
                    "linear_velocity.z",
                    "gripper_angle",
                    "rotation[0]",
                    "rotation[1]",
                    "rotation[2]",
                    "rotation[3]",
                    "rotation[4]",
                    "rotation[5]",
                    "rotation[6]",
                    "rotation[7]",
                    "rotation[8]",
                ],
            ),
            stream(
                "/PSM2/measured_cp",
                &["pose.position.x", "pose.position.y", "pose.position.z"],
            ),
        ];
        let g = find_groups(&streams);
        let pos = g.iter().find(|g| g.group == Group::Position).unwrap();
        assert_eq!(pos.channels[0].stream, 1);
        let ori = g.iter().find(|g| g.group == Group::Orientation).unwrap();
        assert_eq!(ori.channels.len(), 9);
        assert!(
            g.iter()
                .any(|g| g.group == Group::Jaw && g.channels[0].channel == 6)
        );
        assert!(g.iter().any(|g| g.group == Group::LinearVelocity));
    }
}
