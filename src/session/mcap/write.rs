//! Writing sessions as ROS 2 MCAP (CDR) with dVRK topic names and standard message types.
//!
//! Each stream becomes one channel (profile `ros2`, schema encoding `ros2msg`, message encoding `cdr`, little
//! endian), with the schema text rosbag2 writes: the message definition followed by one `MSG:` section per
//! dependency. The message type is chosen from the stream's channel names:
//!
//! | channels                                                     | type                               |
//! |--------------------------------------------------------------|------------------------------------|
//! | `pose.position.{x,y,z}`, `pose.orientation.{x,y,z,w}`         | `geometry_msgs/msg/PoseStamped`    |
//! | `transform.translation.{x,y,z}`, `transform.rotation.{x,y,z,w}` | `geometry_msgs/msg/TransformStamped` |
//! | `twist.linear.{x,y,z}`, `twist.angular.{x,y,z}`               | `geometry_msgs/msg/TwistStamped`   |
//! | `wrench.force.{x,y,z}`, `wrench.torque.{x,y,z}`               | `geometry_msgs/msg/WrenchStamped`  |
//! | `position[0..n]`, `velocity[0..m]`, `effort[0..k]` (any may be absent) | `sensor_msgs/msg/JointState` |
//! | `position <joint>`, `velocity <joint>`, `effort <joint>` (named joints, as the readers name them) | `sensor_msgs/msg/JointState` |
//!
//! (dVRK topics: `measured_cp`, `measured_cv`, `body/measured_cf`, `measured_js`, `jaw/measured_js`,
//! `gripper/measured_js`.) JointState joint names are the channels' joint names when they have them, else the
//! dVRK names for the arm when the topic and the joint count match (`outer_yaw`, …, `jaw`, `gripper`), else
//! `joint_<i>`; in that last case [`super::read::CHANNEL_NAMES_KEY`] keeps the indexed names (`position[0]`), which
//! the reader would otherwise replace by the joint names. Any other stream gets a generated type
//! `surgemark_msgs/msg/<Topic>` with a `std_msgs/Header header` and one `float64` per channel, nested messages
//! generated from the dotted paths; path components are made valid ROS field names (lower case, `[a-z0-9_]`),
//! and when that changes a name the channel metadata key [`super::read::CHANNEL_NAMES_KEY`] maps the generated
//! path to the original name, so reading the file gives the session's channel names back. Channels come back in
//! the order of the message definition (standard types: the definition's order; generated types: grouped by
//! path prefix, in the order the prefixes first appear).
//!
//! Every message carries `header.stamp` = its timestamp and log time = publish time = its timestamp, so a
//! written session reads back with the same timestamps and bit-identical f64 values (NaN included).
//!
//! Image streams (`Session::images`) held in memory (every frame `FrameLoc::Inline`, the serialised
//! `sensor_msgs/msg/CompressedImage` in CDR, as the simulator makes them) are written as they are, one message
//! per frame on a channel named after the stream, log time = publish time = the frame's time. Image streams
//! whose frames are in another file (a loaded recording, a video) are not copied.
//! Messages of all streams are written in time order, as a recorder would. The file is written to a temporary
//! file next to `path` and renamed into place when complete.

use super::read::{CHANNEL_NAMES_KEY, SESSION_METADATA, VIDEO_METADATA, VIDEO_TOPIC_KEY};
use crate::session::images::{FrameLoc, ImageKind, ImageSource, ImageStream, MessageEncoding};
use crate::session::{Arm, Session, Stream};
use anyhow::{Context, bail};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashMap};
use std::io::{BufWriter, Write};
use std::path::Path;

/// How to write an MCAP file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    None,
    Zstd,
    Lz4,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    pub compression: Compression,
    /// Chunked (with summary and index) or unchunked.
    pub chunked: bool,
    /// Write a message index per chunk and channel (optional in MCAP; viewers use them to seek within a chunk by
    /// topic, surgemark's reader does not need them). They take about half of a file of small dVRK messages.
    pub message_indexes: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            compression: Compression::Zstd,
            chunked: true,
            message_indexes: true,
        }
    }
}

const SEP: &str =
    "================================================================================\n";

const TIME_MSG: &str = "# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component.
# e.g.
# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}
# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}
uint32 nanosec
";

const HEADER_MSG: &str = "# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
";

const POINT_MSG: &str = "# This contains the position of a point in free space
float64 x
float64 y
float64 z
";

const QUATERNION_MSG: &str = "# This represents an orientation in free space in quaternion form.

float64 x 0
float64 y 0
float64 z 0
float64 w 1
";

const VECTOR3_MSG: &str = "# This represents a vector in free space.

# This is semantically different than a point.
# A vector is always anchored at the origin.
# When a transform is applied to a vector, only the rotational component is applied.

float64 x
float64 y
float64 z
";

const POSE_MSG: &str =
    "# A representation of pose in free space, composed of position and orientation.

Point position
Quaternion orientation
";

const TWIST_MSG: &str =
    "# This expresses velocity in free space broken into its linear and angular parts.

Vector3  linear
Vector3  angular
";

const WRENCH_MSG: &str = "# This represents force in free space, separated into
# its linear and angular parts.

Vector3  force
Vector3  torque
";

const TRANSFORM_MSG: &str =
    "# This represents the transform between two coordinate frames in free space.

Vector3 translation
Quaternion rotation
";

const POSE_STAMPED_MSG: &str = "# A Pose with reference coordinate frame and timestamp

std_msgs/Header header
Pose pose
";

const TWIST_STAMPED_MSG: &str = "# A twist with reference coordinate frame and timestamp

std_msgs/Header header
Twist twist
";

const WRENCH_STAMPED_MSG: &str = "# A wrench with reference coordinate frame and timestamp
std_msgs/Header header
Wrench wrench
";

const TRANSFORM_STAMPED_MSG: &str =
    "# This expresses a transform from coordinate frame header.frame_id
# to the coordinate frame child_frame_id at the time of header.stamp
#
# This message is mostly used by the
# <a href=\"https://docs.ros.org/en/rolling/p/tf2/\">tf2</a> package.
# See its documentation for more information.
#
# The child_frame_id is necessary in addition to the frame_id
# in the Header to communicate the full reference for the transform
# in a self contained message.

# The frame id in the header is used as the reference frame of this transform.
std_msgs/Header header

# The frame id of the child frame to which this transform points.
string child_frame_id

# Translation and rotation in 3-dimensions of child_frame_id from header.frame_id.
Transform transform
";

const JOINT_STATE_MSG: &str =
    "# This is a message that holds data to describe the state of a set of torque controlled joints.
#
# The state of each joint (revolute or prismatic) is defined by:
#  * the position of the joint (rad or m),
#  * the velocity of the joint (rad/s or m/s) and
#  * the effort that is applied in the joint (Nm or N).
#
# Each joint is uniquely identified by its name
# The header specifies the time at which the joint states were recorded. All the joint states
# in one message have to be recorded at the same time.
#
# This message consists of a multiple arrays, one for each part of the joint state.
# The goal is to make each of the fields optional. When e.g. your joints have no
# effort associated with them, you can leave the effort array empty.
#
# All arrays in this message should have the same size, or be empty.
# This is the only way to uniquely associate the joint name with the correct
# states.

std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
";

const COMPRESSED_IMAGE_MSG: &str = "# This message contains a compressed image.

std_msgs/Header header # Header timestamp should be acquisition time of image
                             # Header frame_id should be optical frame of camera
                             # origin of frame should be optical center of cameara
                             # +x should point to the right in the image
                             # +y should point down in the image
                             # +z should point into to plane of the image

string format                # Specifies the format of the data
                             #   Acceptable values:
                             #     jpeg, png, tiff

uint8[] data                 # Compressed image buffer
";

fn with_deps(root: &str, deps: &[(&str, &str)]) -> String {
    let mut s = root.to_string();
    for (name, text) in deps {
        s.push_str(SEP);
        s.push_str("MSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(text);
    }
    s
}

const HEADER_DEPS: [(&str, &str); 2] = [
    ("std_msgs/Header", HEADER_MSG),
    ("builtin_interfaces/Time", TIME_MSG),
];

/// The schema text rosbag2 writes for `geometry_msgs/msg/PoseStamped`.
pub fn pose_stamped_schema() -> String {
    with_deps(
        POSE_STAMPED_MSG,
        &[
            ("geometry_msgs/Pose", POSE_MSG),
            ("geometry_msgs/Point", POINT_MSG),
            ("geometry_msgs/Quaternion", QUATERNION_MSG),
            HEADER_DEPS[0],
            HEADER_DEPS[1],
        ],
    )
}

/// The schema text rosbag2 writes for `geometry_msgs/msg/TransformStamped`.
pub fn transform_stamped_schema() -> String {
    with_deps(
        TRANSFORM_STAMPED_MSG,
        &[
            ("geometry_msgs/Transform", TRANSFORM_MSG),
            ("geometry_msgs/Quaternion", QUATERNION_MSG),
            ("geometry_msgs/Vector3", VECTOR3_MSG),
            HEADER_DEPS[0],
            HEADER_DEPS[1],
        ],
    )
}

/// The schema text rosbag2 writes for `geometry_msgs/msg/TwistStamped`.
pub fn twist_stamped_schema() -> String {
    with_deps(
        TWIST_STAMPED_MSG,
        &[
            ("geometry_msgs/Twist", TWIST_MSG),
            ("geometry_msgs/Vector3", VECTOR3_MSG),
            HEADER_DEPS[0],
            HEADER_DEPS[1],
        ],
    )
}

/// The schema text rosbag2 writes for `geometry_msgs/msg/WrenchStamped`.
pub fn wrench_stamped_schema() -> String {
    with_deps(
        WRENCH_STAMPED_MSG,
        &[
            ("geometry_msgs/Wrench", WRENCH_MSG),
            ("geometry_msgs/Vector3", VECTOR3_MSG),
            HEADER_DEPS[0],
            HEADER_DEPS[1],
        ],
    )
}

/// The schema text rosbag2 writes for `sensor_msgs/msg/JointState`.
pub fn joint_state_schema() -> String {
    with_deps(JOINT_STATE_MSG, &HEADER_DEPS)
}

/// The schema text rosbag2 writes for `sensor_msgs/msg/CompressedImage` (ros2/common_interfaces, humble, as
/// in tests/fixtures/images).
pub fn compressed_image_schema() -> String {
    with_deps(COMPRESSED_IMAGE_MSG, &HEADER_DEPS)
}

/// A `sensor_msgs/msg/CompressedImage` serialised as CDR (little endian): header (stamp = `stamp_ns`,
/// `frame_id`), `format` (e.g. `jpeg`) and the compressed bytes.
pub fn compressed_image_message(
    stamp_ns: i64,
    frame_id: &str,
    format: &str,
    data: &[u8],
) -> Vec<u8> {
    let mut c = Cdr::new(data.len() + 64 + frame_id.len() + format.len());
    c.header(stamp_ns, frame_id);
    c.string(format);
    c.u32(data.len() as u32);
    c.buf.extend_from_slice(data);
    c.buf
}

/// Little-endian CDR writer; alignment counts from after the 4-byte encapsulation header.
struct Cdr {
    buf: Vec<u8>,
}

impl Cdr {
    fn new(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + 4);
        buf.extend_from_slice(&[0, 1, 0, 0]);
        Cdr { buf }
    }
    fn clear(&mut self) {
        self.buf.truncate(4);
    }
    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    fn header(&mut self, t: i64, frame: &str) {
        self.i32(t.div_euclid(1_000_000_000) as i32);
        self.u32(t.rem_euclid(1_000_000_000) as u32);
        self.string(frame);
    }
}

/// How one stream is serialized.
enum Layout {
    /// A fixed list of f64 fields after the header (and `child_frame_id` for TransformStamped).
    Fixed {
        type_name: &'static str,
        schema: String,
        /// Channel index per serialized f64, in definition order.
        cols: Vec<usize>,
        child_frame: bool,
    },
    JointState {
        names: Vec<String>,
        position: Vec<usize>,
        velocity: Vec<usize>,
        effort: Vec<usize>,
        /// The channels are indexed (`position[0]`): the file maps the indexed names to themselves.
        indexed: bool,
    },
    /// A generated message type: f64 fields in `cols` order.
    Generated {
        type_name: String,
        schema: String,
        cols: Vec<usize>,
        rename: BTreeMap<String, String>,
    },
}

fn find_exact(stream: &Stream, names: &[&str]) -> Option<Vec<usize>> {
    if stream.channels.len() != names.len() {
        return None;
    }
    names
        .iter()
        .map(|n| stream.channels.iter().position(|c| c.name == *n))
        .collect()
}

fn xyz(prefix: &str) -> [String; 3] {
    ["x", "y", "z"].map(|a| format!("{prefix}.{a}"))
}

fn xyzw(prefix: &str) -> [String; 4] {
    ["x", "y", "z", "w"].map(|a| format!("{prefix}.{a}"))
}

fn fixed_layout(stream: &Stream) -> Option<Layout> {
    // (type, schema text, channels in definition order, has child_frame_id)
    type Candidate = (&'static str, fn() -> String, Vec<String>, bool);
    let candidates: [Candidate; 4] = [
        (
            "geometry_msgs/msg/PoseStamped",
            pose_stamped_schema,
            [
                xyz("pose.position").to_vec(),
                xyzw("pose.orientation").to_vec(),
            ]
            .concat(),
            false,
        ),
        (
            "geometry_msgs/msg/TransformStamped",
            transform_stamped_schema,
            [
                xyz("transform.translation").to_vec(),
                xyzw("transform.rotation").to_vec(),
            ]
            .concat(),
            true,
        ),
        (
            "geometry_msgs/msg/TwistStamped",
            twist_stamped_schema,
            [xyz("twist.linear").to_vec(), xyz("twist.angular").to_vec()].concat(),
            false,
        ),
        (
            "geometry_msgs/msg/WrenchStamped",
            wrench_stamped_schema,
            [xyz("wrench.force").to_vec(), xyz("wrench.torque").to_vec()].concat(),
            false,
        ),
    ];
    for (type_name, schema, names, child_frame) in candidates {
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        if let Some(cols) = find_exact(stream, &refs) {
            return Some(Layout::Fixed {
                type_name,
                schema: schema(),
                cols,
                child_frame,
            });
        }
    }
    None
}

/// The arm named by a topic component (`/PSM1/measured_js` → PSM1).
fn arm_of(topic: &str) -> Option<Arm> {
    topic.split('/').find_map(Arm::parse)
}

fn dvrk_joint_names(topic: &str, n: usize) -> Option<Vec<String>> {
    let arm = arm_of(topic)?;
    let names: &[&str] = if topic.ends_with("/jaw/measured_js") {
        &["jaw"]
    } else if topic.ends_with("/gripper/measured_js") {
        &["gripper"]
    } else if topic.ends_with("/measured_js") {
        match arm {
            Arm::PSM1 | Arm::PSM2 | Arm::PSM3 => &[
                "outer_yaw",
                "outer_pitch",
                "outer_insertion",
                "outer_roll",
                "outer_wrist_pitch",
                "outer_wrist_yaw",
            ],
            Arm::MTML | Arm::MTMR => &[
                "outer_yaw",
                "shoulder_pitch",
                "elbow_pitch",
                "wrist_platform",
                "wrist_pitch",
                "wrist_yaw",
                "wrist_roll",
            ],
            Arm::ECM => &["yaw", "pitch", "insertion", "roll"],
        }
    } else {
        return None;
    };
    (names.len() == n).then(|| names.iter().map(|s| s.to_string()).collect())
}

/// A JointState layout for channels named `position <joint>` (and `velocity`, `effort`): joints in the order
/// they first appear; every field present has every joint.
fn named_joint_state_layout(stream: &Stream) -> Option<Layout> {
    let mut names: Vec<String> = Vec::new();
    let mut arrays: [Vec<(usize, usize)>; 3] = Default::default();
    for (ci, ch) in stream.channels.iter().enumerate() {
        let (field, joint) = ch.name.split_once(' ')?;
        if joint.is_empty() || joint.trim() != joint {
            return None;
        }
        let slot = match field {
            "position" => 0,
            "velocity" => 1,
            "effort" => 2,
            _ => return None,
        };
        let j = match names.iter().position(|n| n == joint) {
            Some(j) => j,
            None => {
                names.push(joint.to_string());
                names.len() - 1
            }
        };
        if arrays[slot].iter().any(|&(k, _)| k == j) {
            return None;
        }
        arrays[slot].push((j, ci));
    }
    if stream.channels.is_empty() {
        return None;
    }
    let n = names.len();
    let mut out: [Vec<usize>; 3] = Default::default();
    for (a, o) in arrays.iter_mut().zip(out.iter_mut()) {
        if a.is_empty() {
            continue;
        }
        if a.len() != n {
            return None;
        }
        a.sort();
        *o = a.iter().map(|&(_, ci)| ci).collect();
    }
    let [position, velocity, effort] = out;
    Some(Layout::JointState {
        names,
        position,
        velocity,
        effort,
        indexed: false,
    })
}

fn joint_state_layout(stream: &Stream) -> Option<Layout> {
    if let Some(l) = named_joint_state_layout(stream) {
        return Some(l);
    }
    let mut arrays: [Vec<Option<usize>>; 3] = Default::default();
    for (ci, ch) in stream.channels.iter().enumerate() {
        let (field, rest) = ch.name.split_once('[')?;
        let idx: usize = rest.strip_suffix(']')?.parse().ok()?;
        if rest.starts_with('+') || rest.starts_with('0') && rest.len() > 2 {
            return None; // `position[01]` would not read back as the same name
        }
        let slot = match field {
            "position" => 0,
            "velocity" => 1,
            "effort" => 2,
            _ => return None,
        };
        let a = &mut arrays[slot];
        if a.len() <= idx {
            a.resize(idx + 1, None);
        }
        if a[idx].replace(ci).is_some() {
            return None;
        }
    }
    if stream.channels.is_empty() {
        return None;
    }
    let [p, v, e] = arrays.map(|a| a.into_iter().collect::<Option<Vec<usize>>>());
    let (position, velocity, effort) = (p?, v?, e?);
    let n = position.len().max(velocity.len()).max(effort.len());
    let names = dvrk_joint_names(&stream.topic, n)
        .unwrap_or_else(|| (0..n).map(|i| format!("joint_{i}")).collect());
    Some(Layout::JointState {
        names,
        position,
        velocity,
        effort,
        indexed: true,
    })
}

/// A valid ROS 2 field name from any text: `[a-z][a-z0-9_]*`, no double or trailing underscore.
fn field_name(s: &str) -> String {
    let mut out = String::new();
    for c in s.chars() {
        let c = c.to_ascii_lowercase();
        let c = if c.is_ascii_lowercase() || c.is_ascii_digit() {
            c
        } else {
            '_'
        };
        if c == '_' && (out.is_empty() || out.ends_with('_')) {
            continue;
        }
        out.push(c);
    }
    while out.ends_with('_') {
        out.pop();
    }
    if out.is_empty() {
        out.push('f');
    }
    if out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert(0, 'f');
    }
    out
}

fn camel(s: &str) -> String {
    s.split(|c: char| !c.is_ascii_alphanumeric())
        .filter(|p| !p.is_empty())
        .map(|p| {
            let mut cs = p.chars();
            match cs.next() {
                Some(f) => f.to_ascii_uppercase().to_string() + cs.as_str(),
                None => String::new(),
            }
        })
        .collect()
}

#[derive(Default)]
struct Node {
    children: Vec<(String, Node)>,
    leaf: Option<usize>,
}

impl Node {
    fn child(&mut self, name: &str, want_leaf: bool) -> &mut Node {
        // A leaf and a message cannot share a name; a second leaf of the same name gets a suffix.
        let mut candidate = name.to_string();
        let mut k = 2;
        loop {
            match self.children.iter().position(|(n, _)| *n == candidate) {
                Some(i) => {
                    let is_leaf = self.children[i].1.leaf.is_some();
                    if !want_leaf && !is_leaf {
                        return &mut self.children[i].1;
                    }
                    candidate = format!("{name}_{k}");
                    k += 1;
                }
                None => {
                    self.children.push((candidate, Node::default()));
                    let last = self.children.len() - 1;
                    return &mut self.children[last].1;
                }
            }
        }
    }
}

fn generated_layout(stream: &Stream) -> Layout {
    let base = {
        let c = camel(&stream.topic);
        if c.is_empty() || c.starts_with(|c: char| c.is_ascii_digit()) {
            format!("Stream{c}")
        } else {
            c
        }
    };
    let mut root = Node::default();
    for (ci, ch) in stream.channels.iter().enumerate() {
        let parts: Vec<&str> = ch.name.split('.').collect();
        let mut node = &mut root;
        for (pi, part) in parts.iter().enumerate() {
            let mut name = field_name(part);
            if pi == 0 && name == "header" {
                name = "header_field".into();
            }
            let last = pi + 1 == parts.len();
            node = node.child(&name, last);
            if last {
                node.leaf = Some(ci);
            }
        }
    }
    // Emit definitions depth-first; nested types are named after their path.
    let mut defs: Vec<(String, String)> = Vec::new();
    let mut used: HashMap<String, usize> = HashMap::new();
    let mut cols = Vec::new();
    let mut rename = BTreeMap::new();
    #[allow(clippy::too_many_arguments)] // a recursive walk threading its accumulators
    fn emit(
        node: &Node,
        type_name: &str,
        path: &str,
        stream: &Stream,
        defs: &mut Vec<(String, String)>,
        used: &mut HashMap<String, usize>,
        cols: &mut Vec<usize>,
        rename: &mut BTreeMap<String, String>,
        is_root: bool,
    ) {
        let mut text = String::new();
        if is_root {
            text.push_str(
                "# Generated by surgemark: one float64 per channel of the stream.\nstd_msgs/Header header\n",
            );
        }
        let slot = defs.len();
        defs.push((type_name.to_string(), String::new()));
        for (name, child) in &node.children {
            let full = if path.is_empty() {
                name.clone()
            } else {
                format!("{path}.{name}")
            };
            if let Some(ci) = child.leaf {
                text.push_str(&format!("float64 {name}\n"));
                cols.push(ci);
                if stream.channels[ci].name != full {
                    rename.insert(full, stream.channels[ci].name.clone());
                }
            } else {
                let short = type_name.rsplit('/').next().unwrap_or(type_name);
                let mut sub = format!("{short}{}", camel(name));
                let n = used.entry(sub.clone()).or_insert(0);
                *n += 1;
                if *n > 1 {
                    sub = format!("{sub}{n}");
                }
                let sub_full = format!("surgemark_msgs/msg/{sub}");
                text.push_str(&format!("{sub} {name}\n"));
                emit(
                    child, &sub_full, &full, stream, defs, used, cols, rename, false,
                );
            }
        }
        defs[slot].1 = text;
    }
    let type_name = format!("surgemark_msgs/msg/{base}");
    used.insert(base.clone(), 1);
    emit(
        &root,
        &type_name,
        "",
        stream,
        &mut defs,
        &mut used,
        &mut cols,
        &mut rename,
        true,
    );
    let mut schema = defs[0].1.clone();
    for (name, text) in &defs[1..] {
        schema.push_str(SEP);
        schema.push_str(&format!("MSG: {}\n", name.replacen("/msg/", "/", 1)));
        schema.push_str(text);
    }
    for (name, text) in HEADER_DEPS {
        schema.push_str(SEP);
        schema.push_str(&format!("MSG: {name}\n"));
        schema.push_str(text);
    }
    Layout::Generated {
        type_name,
        schema,
        cols,
        rename,
    }
}

fn layout(stream: &Stream) -> Layout {
    fixed_layout(stream)
        .or_else(|| joint_state_layout(stream))
        .unwrap_or_else(|| generated_layout(stream))
}

fn check_stream(stream: &Stream) -> anyhow::Result<()> {
    for ch in &stream.channels {
        if ch.values.len() != stream.timestamps.len() {
            bail!(
                "stream {}: channel {} has {} values for {} timestamps",
                stream.topic,
                ch.name,
                ch.values.len(),
                stream.timestamps.len()
            );
        }
    }
    let max = MAX_TIME_NS;
    if let Some((i, &t)) = stream
        .timestamps
        .iter()
        .enumerate()
        .find(|&(_, &t)| !(0..=max).contains(&t))
    {
        bail!(
            "stream {}: message {i} has timestamp {t} ns, outside what MCAP and ROS 2 time can hold \
             (0 ..= {max} ns)",
            stream.topic
        );
    }
    Ok(())
}

/// The highest time MCAP and ROS 2 time can both hold (ns).
const MAX_TIME_NS: i64 = (i32::MAX as i64 + 1) * 1_000_000_000 - 1;

/// The image streams to write: those whose frames are all in memory. Their frames must be CDR
/// `sensor_msgs/msg/CompressedImage` messages at times MCAP can hold.
fn inline_images(session: &Session) -> anyhow::Result<Vec<&ImageStream>> {
    let mut out = Vec::new();
    for im in &session.images {
        if im.frames.is_empty()
            || !im
                .frames
                .iter()
                .all(|f| matches!(f.loc, FrameLoc::Inline(_)))
        {
            continue;
        }
        match &im.source {
            ImageSource::Mcap {
                kind: ImageKind::RosCompressed,
                encoding: MessageEncoding::Cdr,
                ..
            } => {}
            other => bail!(
                "image stream {}: frames in memory are written as CDR sensor_msgs/msg/CompressedImage only, \
                 this stream is {other:?}",
                im.name
            ),
        }
        if let Some((i, f)) = im
            .frames
            .iter()
            .enumerate()
            .find(|(_, f)| !(0..=MAX_TIME_NS).contains(&f.time_ns))
        {
            bail!(
                "image stream {}: frame {i} has time {} ns, outside what MCAP and ROS 2 time can hold \
                 (0 ..= {MAX_TIME_NS} ns)",
                im.name,
                f.time_ns
            );
        }
        if let Some(i) = im
            .frames
            .windows(2)
            .position(|w| w[1].time_ns < w[0].time_ns)
        {
            bail!(
                "image stream {}: frame {} is earlier than frame {i} (frames must be in time order)",
                im.name,
                i + 1
            );
        }
        out.push(im);
    }
    Ok(out)
}

fn encode(stream: &Stream, layout: &Layout, row: usize, frame: &str, cdr: &mut Cdr) {
    cdr.clear();
    let t = stream.timestamps[row];
    cdr.header(t, frame);
    let value = |ci: usize| stream.channels[ci].values[row];
    match layout {
        Layout::Fixed {
            cols, child_frame, ..
        } => {
            if *child_frame {
                cdr.string(arm_of(&stream.topic).map(|a| a.name()).unwrap_or(""));
            }
            for &ci in cols {
                cdr.f64(value(ci));
            }
        }
        Layout::JointState {
            names,
            position,
            velocity,
            effort,
            ..
        } => {
            cdr.u32(names.len() as u32);
            for n in names {
                cdr.string(n);
            }
            for arr in [position, velocity, effort] {
                cdr.u32(arr.len() as u32);
                for &ci in arr.iter() {
                    cdr.f64(value(ci));
                }
            }
        }
        Layout::Generated { cols, .. } => {
            for &ci in cols {
                cdr.f64(value(ci));
            }
        }
    }
}

/// Write `session` to `path` as a ROS 2 MCAP file. Streams whose topic follows dVRK conventions are written with
/// their standard message types (PoseStamped, TwistStamped, WrenchStamped, JointState) so that reading the file
/// back gives the same streams, channel names and values.
pub fn write_session(session: &Session, path: &Path, opts: WriteOptions) -> anyhow::Result<()> {
    for s in &session.streams {
        check_stream(s)?;
    }
    let videos = video_metadata(session)?;
    let images = inline_images(session)?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("cannot create a temporary file in {}", dir.display()))?;
    let compression = match opts.compression {
        Compression::None => None,
        Compression::Zstd => Some(mcap::Compression::Zstd),
        Compression::Lz4 => Some(mcap::Compression::Lz4),
    };
    let mut writer = mcap::WriteOptions::new()
        .profile("ros2")
        .library(concat!("surgemark ", env!("CARGO_PKG_VERSION")))
        .compression(compression)
        .use_chunks(opts.chunked)
        .emit_message_indexes(opts.chunked && opts.message_indexes)
        .chunk_size(Some(1 << 20))
        .create(BufWriter::with_capacity(1 << 20, tmp.as_file()))
        .with_context(|| format!("cannot start writing {}", path.display()))?;
    let layouts: Vec<Layout> = session.streams.iter().map(layout).collect();
    let mut channel_ids = Vec::with_capacity(layouts.len());
    let mut schema_ids: HashMap<String, u16> = HashMap::new();
    for (stream, layout) in session.streams.iter().zip(&layouts) {
        let (type_name, schema, meta) = match layout {
            Layout::Fixed {
                type_name, schema, ..
            } => (type_name.to_string(), schema.clone(), BTreeMap::new()),
            Layout::JointState {
                indexed,
                position,
                velocity,
                effort,
                ..
            } => {
                let mut meta = BTreeMap::new();
                if *indexed {
                    let keep: BTreeMap<String, String> = [position, velocity, effort]
                        .iter()
                        .flat_map(|a| a.iter())
                        .map(|&ci| {
                            (
                                stream.channels[ci].name.clone(),
                                stream.channels[ci].name.clone(),
                            )
                        })
                        .collect();
                    meta.insert(
                        CHANNEL_NAMES_KEY.to_string(),
                        serde_json::to_string(&keep).context("channel name map")?,
                    );
                }
                (
                    "sensor_msgs/msg/JointState".to_string(),
                    joint_state_schema(),
                    meta,
                )
            }
            Layout::Generated {
                type_name,
                schema,
                rename,
                ..
            } => {
                let mut meta = BTreeMap::new();
                if !rename.is_empty() {
                    meta.insert(
                        CHANNEL_NAMES_KEY.to_string(),
                        serde_json::to_string(rename).context("channel name map")?,
                    );
                }
                (type_name.clone(), schema.clone(), meta)
            }
        };
        let key = format!("{type_name}\n{schema}");
        let schema_id = match schema_ids.get(&key) {
            Some(&id) => id,
            None => {
                let id = writer
                    .add_schema(&type_name, "ros2msg", schema.as_bytes())
                    .with_context(|| format!("cannot add schema {type_name}"))?;
                schema_ids.insert(key, id);
                id
            }
        };
        let id = writer
            .add_channel(schema_id, &stream.topic, "cdr", &meta)
            .with_context(|| format!("cannot add channel {}", stream.topic))?;
        channel_ids.push(id);
    }
    let mut image_channels = Vec::with_capacity(images.len());
    if !images.is_empty() {
        let schema = compressed_image_schema();
        let key = format!("sensor_msgs/msg/CompressedImage\n{schema}");
        let schema_id = match schema_ids.get(&key) {
            Some(&id) => id,
            None => {
                let id = writer
                    .add_schema(
                        "sensor_msgs/msg/CompressedImage",
                        "ros2msg",
                        schema.as_bytes(),
                    )
                    .context("cannot add schema sensor_msgs/msg/CompressedImage")?;
                schema_ids.insert(key, id);
                id
            }
        };
        for im in &images {
            let id = writer
                .add_channel(schema_id, &im.name, "cdr", &BTreeMap::new())
                .with_context(|| format!("cannot add channel {}", im.name))?;
            image_channels.push(id);
        }
    }
    let frames: Vec<String> = session
        .streams
        .iter()
        .map(|s| {
            arm_of(&s.topic)
                .map(|a| format!("{a}_base"))
                .unwrap_or_default()
        })
        .collect();
    // Messages of all streams in time order (ties by stream order, data streams before image streams), as a
    // recorder writes them. Source `si` < the number of data streams is a data stream, the rest image streams.
    let n_data = session.streams.len();
    let mut heap: BinaryHeap<Reverse<(i64, usize, usize)>> = session
        .streams
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.timestamps.is_empty())
        .map(|(i, s)| Reverse((s.timestamps[0], i, 0)))
        .chain(
            images
                .iter()
                .enumerate()
                .map(|(i, im)| Reverse((im.frames[0].time_ns, n_data + i, 0))),
        )
        .collect();
    let mut cdr = Cdr::new(512);
    let mut seq = vec![0u32; n_data + images.len()];
    while let Some(Reverse((t, si, row))) = heap.pop() {
        let (channel_id, data, next) = if si < n_data {
            let stream = &session.streams[si];
            encode(stream, &layouts[si], row, &frames[si], &mut cdr);
            (
                channel_ids[si],
                cdr.buf.as_slice(),
                stream.timestamps.get(row + 1).copied(),
            )
        } else {
            let im = images[si - n_data];
            let FrameLoc::Inline(msg) = &im.frames[row].loc else {
                bail!(
                    "image stream {}: frame {row} is not held in memory",
                    im.name
                );
            };
            (
                image_channels[si - n_data],
                &msg[..],
                im.frames.get(row + 1).map(|f| f.time_ns),
            )
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: seq[si],
            log_time: t as u64,
            publish_time: t as u64,
        };
        seq[si] = seq[si].wrapping_add(1);
        writer
            .write_to_known_channel(&header, data)
            .with_context(|| format!("cannot write to {}", path.display()))?;
        if let Some(t_next) = next {
            heap.push(Reverse((t_next, si, row + 1)));
        }
    }
    let meta = session_metadata(&session.meta);
    if !meta.is_empty() {
        writer
            .write_metadata(&mcap::records::Metadata {
                name: SESSION_METADATA.to_string(),
                metadata: meta,
            })
            .with_context(|| format!("cannot write the session metadata of {}", path.display()))?;
    }
    if let Some(videos) = videos {
        writer
            .write_metadata(&mcap::records::Metadata {
                name: VIDEO_METADATA.to_string(),
                metadata: videos,
            })
            .with_context(|| format!("cannot write the video metadata of {}", path.display()))?;
    }
    writer
        .finish()
        .with_context(|| format!("cannot finish {}", path.display()))?;
    let mut buffered = writer.into_inner();
    buffered
        .flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    drop(buffered);
    tmp.as_file()
        .sync_all()
        .with_context(|| format!("cannot sync {}", path.display()))?;
    // A temporary file is created private (0600); a recording is an ordinary file (0644 before the umask).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = 0o666 & !current_umask();
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(mode))
            .with_context(|| format!("cannot set the permissions of {}", path.display()))?;
    }
    tmp.persist(path)
        .with_context(|| format!("cannot rename the temporary file to {}", path.display()))?;
    Ok(())
}

/// The process umask, read from `/proc/self/status` (Linux); 0o022 when it cannot be read.
#[cfg(unix)]
fn current_umask() -> u32 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Umask:"))
                .and_then(|v| u32::from_str_radix(v.trim(), 8).ok())
        })
        .unwrap_or(0o022)
}

/// The `surgemark.video` metadata record of the session's video streams (`ImageSource::Video`), `None` without
/// any: stream name → absolute path of the video, and the topic whose timestamps are the frame times (the first
/// stream whose timestamps are exactly those of the videos' frames, frame k ↔ message k). The frames of MCAP image
/// topics are not written by `write_session` at all. An error when a video's frames are not a stream's timestamps
/// (they could not be recovered from the file), a video stream is named like the topic key or its path is not
/// UTF-8 (metadata values are strings). A video stream without frames is not recorded.
fn video_metadata(session: &Session) -> anyhow::Result<Option<BTreeMap<String, String>>> {
    let videos: Vec<_> = session
        .images
        .iter()
        .filter_map(|im| match &im.source {
            ImageSource::Video { path } if !im.frames.is_empty() => Some((im, path)),
            _ => None,
        })
        .collect();
    let Some((first, _)) = videos.first() else {
        return Ok(None);
    };
    let times: Vec<i64> = first.frames.iter().map(|f| f.time_ns).collect();
    let Some(topic) = session
        .streams
        .iter()
        .find(|s| s.timestamps == times)
        .map(|s| s.topic.clone())
    else {
        bail!(
            "cannot record video stream {}: its {} frame times are not the timestamps of any stream",
            first.name,
            times.len()
        );
    };
    let mut m = BTreeMap::new();
    for (im, path) in &videos {
        if im.name == VIDEO_TOPIC_KEY {
            bail!(
                "cannot record a video stream named {VIDEO_TOPIC_KEY}: the name is the topic key"
            );
        }
        let in_order = im
            .frames
            .iter()
            .enumerate()
            .all(|(k, f)| f.loc == FrameLoc::VideoFrame(k as u64));
        if !in_order
            || !im
                .frames
                .iter()
                .map(|f| f.time_ns)
                .eq(times.iter().copied())
        {
            bail!(
                "cannot record video stream {}: its frames are not frame k at message k of {topic}",
                im.name
            );
        }
        let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        let Some(text) = abs.to_str() else {
            bail!(
                "cannot record video stream {}: its path {} is not UTF-8",
                im.name,
                abs.display()
            );
        };
        m.insert(im.name.clone(), text.to_string());
    }
    m.insert(VIDEO_TOPIC_KEY.to_string(), topic);
    Ok(Some(m))
}

/// The `surgemark.session` metadata record: what the session's metadata knows (task, surgeon, skill, and
/// `simulated = "true"` for the simulator's sessions), so the file alone says what it is.
fn session_metadata(meta: &crate::session::SessionMeta) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    if !meta.id.is_empty() {
        m.insert("id".to_string(), meta.id.clone());
    }
    if let Some(t) = &meta.task {
        m.insert("task".to_string(), t.clone());
    }
    if let Some(s) = &meta.surgeon {
        m.insert("surgeon".to_string(), s.clone());
    }
    if let Some(k) = meta.skill {
        m.insert("skill".to_string(), k.name().to_string());
    }
    if meta.simulated {
        m.insert("simulated".to_string(), "true".to_string());
        m.insert(
            "generator".to_string(),
            concat!("surgemark ", env!("CARGO_PKG_VERSION"), " simulator").to_string(),
        );
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A JIGSAWS-like session of `n` rows with a `left` video stream of frames at `times`.
    fn with_video(n: usize, times: &[i64], name: &str) -> Session {
        use crate::session::images::{FrameLoc, FrameRef, ImageSource, ImageStream};
        let rows = vec![[0.5; crate::session::jigsaws::COLUMNS]; n];
        let mut s = crate::session::jigsaws::session_from_rows(
            "T_B001",
            &rows,
            crate::session::jigsaws::Sides::RightIsSecond,
        );
        s.images.push(ImageStream {
            name: name.into(),
            schema: "video".into(),
            source: ImageSource::Video {
                path: "/videos/T_B001_capture1.avi".into(),
            },
            frames: times
                .iter()
                .enumerate()
                .map(|(k, &t)| FrameRef {
                    time_ns: t,
                    loc: FrameLoc::VideoFrame(k as u64),
                })
                .collect(),
        });
        s
    }

    #[test]
    fn video_record_names_the_files_and_the_topic_of_the_frame_times() {
        let times = crate::session::jigsaws::frame_times(5);
        let m = video_metadata(&with_video(5, &times, "left"))
            .unwrap()
            .unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m["left"], "/videos/T_B001_capture1.avi");
        assert_eq!(m[VIDEO_TOPIC_KEY], "/MTML/measured_cp");
        // No video stream: no record.
        let mut none = with_video(5, &times, "left");
        none.images.clear();
        assert_eq!(video_metadata(&none).unwrap(), None);
        // Frame times that are no stream's timestamps cannot be recorded.
        let e = video_metadata(&with_video(5, &times[..4], "left"))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "cannot record video stream left: its 4 frame times are not the timestamps of any stream"
        );
        let e = video_metadata(&with_video(5, &times, VIDEO_TOPIC_KEY))
            .unwrap_err()
            .to_string();
        assert!(e.contains("named kinematics_topic"), "{e}");
    }

    #[test]
    fn field_names_are_valid_ros_names() {
        assert_eq!(field_name("Pose X"), "pose_x");
        assert_eq!(field_name("3d"), "f3d");
        assert_eq!(field_name("__a__b__"), "a_b");
        assert_eq!(field_name("°"), "f");
        assert_eq!(field_name("q[2]"), "q_2");
    }

    #[test]
    fn standard_schemas_parse() {
        use super::super::ros2msg::parse_schema;
        for (name, text) in [
            ("geometry_msgs/msg/PoseStamped", pose_stamped_schema()),
            (
                "geometry_msgs/msg/TransformStamped",
                transform_stamped_schema(),
            ),
            ("geometry_msgs/msg/TwistStamped", twist_stamped_schema()),
            ("geometry_msgs/msg/WrenchStamped", wrench_stamped_schema()),
            ("sensor_msgs/msg/JointState", joint_state_schema()),
            ("sensor_msgs/msg/CompressedImage", compressed_image_schema()),
        ] {
            parse_schema(name, &text).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }
}
