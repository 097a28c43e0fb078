//! Parser of ROS 2 `ros2msg` schema text, as MCAP files carry it (the schema encoding `ros2msg`).
//!
//! The text holds the root message definition followed by the definitions of every type it depends on, each
//! dependency in a section that starts with a line of `=` characters and a `MSG: pkg/Type` line — the layout
//! rosbag2, `mcap-ros2-support` and `rosbags` write:
//!
//! ```text
//! std_msgs/Header header
//! geometry_msgs/Pose pose
//! ================================================================================
//! MSG: geometry_msgs/Pose
//! Point position
//! Quaternion orientation
//! ...
//! ```
//!
//! Supported: every ROS 2 primitive (`bool byte char int8 … uint64 float32 float64 string wstring`), the ROS 1
//! aliases `time` / `duration` (as `builtin_interfaces/Time` / `Duration`), nested types referred to as `Type`,
//! `pkg/Type` or `pkg/msg/Type` (a bare name resolves to the enclosing package, `Header` to `std_msgs`), fixed
//! (`T[3]`), bounded (`T[<=3]`) and unbounded (`T[]`) arrays, bounded strings (`string<=10`), constants
//! (`int8 FOO=1`, kept but not part of the data) and default values (`float64 x 1.0`, accepted and ignored: they
//! do not change the serialized form). `builtin_interfaces/Time` and `Duration` are known even when the text
//! omits their sections. Errors name the line (1-based, counted in the whole schema text).
//!
//! rosbag2 records service events (`/srv_name/_service_event`, type `pkg/srv/Name_Event`) with the service's
//! text as the schema — request fields, a `---` line, response fields — either as the root section (Iron) or in
//! an `SRV: pkg/srv/Name` section (2024 on). Such a schema is read as the message rosidl generates for the events:
//! `service_msgs/ServiceEventInfo info`, `Name_Request[<=1] request`, `Name_Response[<=1] response`. A type
//! section that repeats an earlier one word for word (older rosbag2 versions write one per use) is accepted.

use std::collections::HashMap;
use std::fmt;

/// A primitive ROS 2 type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Prim {
    Bool,
    Byte,
    Char,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    Float32,
    Float64,
}

impl Prim {
    /// Serialized size in bytes (also its CDR alignment, capped by the encoding's maximum alignment).
    pub fn size(self) -> usize {
        match self {
            Prim::Bool | Prim::Byte | Prim::Char | Prim::Int8 | Prim::UInt8 => 1,
            Prim::Int16 | Prim::UInt16 => 2,
            Prim::Int32 | Prim::UInt32 | Prim::Float32 => 4,
            Prim::Int64 | Prim::UInt64 | Prim::Float64 => 8,
        }
    }

    pub fn parse(s: &str) -> Option<Prim> {
        Some(match s {
            "bool" => Prim::Bool,
            "byte" => Prim::Byte,
            "char" => Prim::Char,
            "int8" => Prim::Int8,
            "uint8" => Prim::UInt8,
            "int16" => Prim::Int16,
            "uint16" => Prim::UInt16,
            "int32" => Prim::Int32,
            "uint32" => Prim::UInt32,
            "int64" => Prim::Int64,
            "uint64" => Prim::UInt64,
            "float32" => Prim::Float32,
            "float64" => Prim::Float64,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Prim::Bool => "bool",
            Prim::Byte => "byte",
            Prim::Char => "char",
            Prim::Int8 => "int8",
            Prim::UInt8 => "uint8",
            Prim::Int16 => "int16",
            Prim::UInt16 => "uint16",
            Prim::Int32 => "int32",
            Prim::UInt32 => "uint32",
            Prim::Int64 => "int64",
            Prim::UInt64 => "uint64",
            Prim::Float32 => "float32",
            Prim::Float64 => "float64",
        }
    }
}

/// The element type of a field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BaseType {
    Prim(Prim),
    /// `string` or `string<=N`.
    String {
        bound: Option<usize>,
    },
    /// `wstring` or `wstring<=N`.
    WString {
        bound: Option<usize>,
    },
    /// A nested message, by its full name `pkg/msg/Type`.
    Complex(String),
}

/// Array-ness of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArrayKind {
    Single,
    /// `T[N]`: exactly N elements, no length prefix.
    Fixed(usize),
    /// `T[<=N]`: a length-prefixed sequence of at most N elements.
    Bounded(usize),
    /// `T[]`: a length-prefixed sequence.
    Unbounded,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub name: String,
    pub base: BaseType,
    pub array: ArrayKind,
    /// Default value text, when the definition gives one (not part of the serialized data).
    pub default: Option<String>,
    /// Line of the definition in the schema text (1-based).
    pub line: usize,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Constant {
    pub name: String,
    pub base: BaseType,
    pub value: String,
    pub line: usize,
}

/// One message definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgDef {
    /// Full name `pkg/msg/Type`.
    pub name: String,
    pub fields: Vec<Field>,
    pub constants: Vec<Constant>,
}

/// A parsed schema: the root message and every definition it depends on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgSchema {
    pub root: String,
    pub defs: HashMap<String, MsgDef>,
}

impl MsgSchema {
    pub fn root_def(&self) -> &MsgDef {
        self.defs
            .get(&self.root)
            .expect("parse_schema always inserts the root definition")
    }

    pub fn def(&self, name: &str) -> Option<&MsgDef> {
        self.defs.get(name)
    }
}

/// A schema text that cannot be parsed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaError {
    /// 1-based line in the schema text (0 when the problem is not on one line).
    pub line: usize,
    pub message: String,
}

impl fmt::Display for SchemaError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(f, "line {}: {}", self.line, self.message)
        } else {
            f.write_str(&self.message)
        }
    }
}

impl std::error::Error for SchemaError {}

fn err(line: usize, message: impl Into<String>) -> SchemaError {
    SchemaError {
        line,
        message: message.into(),
    }
}

/// Normalise a type name to `pkg/msg/Type`. `context_pkg` is the package of the definition the name appears in.
pub fn normalize_type_name(name: &str, context_pkg: &str) -> String {
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [t] if *t == "Header" => "std_msgs/msg/Header".to_string(),
        [t] => format!("{context_pkg}/msg/{t}"),
        [p, t] => format!("{p}/msg/{t}"),
        _ => name.to_string(),
    }
}

fn package_of(full: &str) -> &str {
    full.split('/').next().unwrap_or("")
}

fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic())
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn is_type_name(s: &str) -> bool {
    !s.is_empty()
        && s.split('/').all(|part| {
            let mut chars = part.chars();
            matches!(chars.next(), Some(c) if c.is_ascii_alphabetic())
                && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
        && s.split('/').count() <= 3
}

/// Strip a `#` comment that is not inside a quoted string.
fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (None, '#') => return &line[..i],
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            _ => {}
        }
    }
    line
}

fn parse_bound(s: &str, line: usize, what: &str) -> Result<usize, SchemaError> {
    s.trim().parse::<usize>().map_err(|_| {
        err(
            line,
            format!("{what} bound `{s}` is not a non-negative integer"),
        )
    })
}

/// Parse a type token such as `float64[3]`, `string<=8[<=4]`, `geometry_msgs/Point[]`.
fn parse_type(
    tok: &str,
    context_pkg: &str,
    line: usize,
) -> Result<(BaseType, ArrayKind), SchemaError> {
    let (base_tok, array) = match tok.find('[') {
        Some(open) => {
            let Some(inner) = tok[open + 1..].strip_suffix(']') else {
                return Err(err(
                    line,
                    format!("array type `{tok}` has no closing `]` at its end"),
                ));
            };
            let array = if inner.is_empty() {
                ArrayKind::Unbounded
            } else if let Some(b) = inner.strip_prefix("<=") {
                ArrayKind::Bounded(parse_bound(b, line, "array")?)
            } else {
                ArrayKind::Fixed(parse_bound(inner, line, "array")?)
            };
            (&tok[..open], array)
        }
        None => (tok, ArrayKind::Single),
    };
    let (name, string_bound) = match base_tok.split_once("<=") {
        Some((n, b)) => (n, Some(parse_bound(b, line, "string")?)),
        None => (base_tok, None),
    };
    let base = match name {
        "string" => BaseType::String {
            bound: string_bound,
        },
        "wstring" => BaseType::WString {
            bound: string_bound,
        },
        _ if string_bound.is_some() => {
            return Err(err(
                line,
                format!("`<=` bound is only allowed on string and wstring, not on `{name}`"),
            ));
        }
        "time" => BaseType::Complex("builtin_interfaces/msg/Time".into()),
        "duration" => BaseType::Complex("builtin_interfaces/msg/Duration".into()),
        _ => match Prim::parse(name) {
            Some(p) => BaseType::Prim(p),
            None if is_type_name(name) => BaseType::Complex(normalize_type_name(name, context_pkg)),
            None => return Err(err(line, format!("`{name}` is not a valid type name"))),
        },
    };
    Ok((base, array))
}

fn builtin_def(name: &str) -> Option<MsgDef> {
    let sec = |ty: Prim, n: &str| Field {
        name: n.to_string(),
        base: BaseType::Prim(ty),
        array: ArrayKind::Single,
        default: None,
        line: 0,
    };
    match name {
        "builtin_interfaces/msg/Time" | "builtin_interfaces/msg/Duration" => Some(MsgDef {
            name: name.to_string(),
            fields: vec![sec(Prim::Int32, "sec"), sec(Prim::UInt32, "nanosec")],
            constants: Vec::new(),
        }),
        _ => None,
    }
}

fn is_separator(line: &str) -> bool {
    line.len() >= 3 && line.chars().all(|c| c == '=')
}

/// The same definition, wherever in the text it was written.
fn same_body(a: &MsgDef, b: &MsgDef) -> bool {
    let fields = |d: &MsgDef| -> Vec<(String, BaseType, ArrayKind, Option<String>)> {
        d.fields
            .iter()
            .map(|f| (f.name.clone(), f.base.clone(), f.array, f.default.clone()))
            .collect()
    };
    let constants = |d: &MsgDef| -> Vec<(String, BaseType, String)> {
        d.constants
            .iter()
            .map(|c| (c.name.clone(), c.base.clone(), c.value.clone()))
            .collect()
    };
    a.name == b.name && fields(a) == fields(b) && constants(a) == constants(b)
}

const SERVICE_EVENT_INFO: &str = "service_msgs/msg/ServiceEventInfo";

/// `pkg/srv/Name` for a service event type `pkg/srv/Name_Event`.
fn service_of_event(root: &str) -> Option<String> {
    match root.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "srv", name] => name
            .strip_suffix("_Event")
            .filter(|n| !n.is_empty())
            .map(|n| format!("{pkg}/srv/{n}")),
        _ => None,
    }
}

/// The message rosidl generates for the events of a service (ROS 2 Iron and later, `service_msgs`):
/// `service_msgs/ServiceEventInfo info`, `Name_Request[<=1] request`, `Name_Response[<=1] response`.
fn service_event_def(root: &str, request: String, response: String) -> MsgDef {
    let field = |name: &str, base: BaseType, array: ArrayKind| Field {
        name: name.to_string(),
        base,
        array,
        default: None,
        line: 0,
    };
    MsgDef {
        name: root.to_string(),
        fields: vec![
            field(
                "info",
                BaseType::Complex(SERVICE_EVENT_INFO.to_string()),
                ArrayKind::Single,
            ),
            field("request", BaseType::Complex(request), ArrayKind::Bounded(1)),
            field(
                "response",
                BaseType::Complex(response),
                ArrayKind::Bounded(1),
            ),
        ],
        constants: Vec::new(),
    }
}

/// `service_msgs/msg/ServiceEventInfo` (its constants, the event types 0–3, are not data).
fn service_event_info_def() -> MsgDef {
    let field = |name: &str, base: BaseType, array: ArrayKind| Field {
        name: name.to_string(),
        base,
        array,
        default: None,
        line: 0,
    };
    MsgDef {
        name: SERVICE_EVENT_INFO.to_string(),
        fields: vec![
            field("event_type", BaseType::Prim(Prim::UInt8), ArrayKind::Single),
            field(
                "stamp",
                BaseType::Complex("builtin_interfaces/msg/Time".to_string()),
                ArrayKind::Single,
            ),
            field(
                "client_gid",
                BaseType::Prim(Prim::Char),
                ArrayKind::Fixed(16),
            ),
            field(
                "sequence_number",
                BaseType::Prim(Prim::Int64),
                ArrayKind::Single,
            ),
        ],
        constants: Vec::new(),
    }
}

/// Parse a `ros2msg` schema text whose root type is `root_name` (e.g. `geometry_msgs/msg/PoseStamped`).
pub fn parse_schema(root_name: &str, text: &str) -> Result<MsgSchema, SchemaError> {
    let root = normalize_type_name(root_name.trim(), "");
    if !is_type_name(root_name.trim()) {
        return Err(err(
            0,
            format!("schema name `{root_name}` is not a ROS type name (`pkg/msg/Type`)"),
        ));
    }
    let mut defs: HashMap<String, MsgDef> = HashMap::new();
    // A service event (`pkg/srv/Name_Event`) whose schema is the service's text: rosbag2 writes the `.srv` file
    // (request, `---`, response) as the root section, or (since 2024) in an `SRV: pkg/srv/Name` section.
    let event_of = service_of_event(&root);
    let srv_root = event_of.is_some()
        && text
            .lines()
            .map(|l| strip_comment(l).trim())
            .take_while(|l| !is_separator(l))
            .any(|l| l == "---");
    let mut current = MsgDef {
        name: match (&event_of, srv_root) {
            (Some(srv), true) => format!("{srv}_Request"),
            _ => root.clone(),
        },
        fields: Vec::new(),
        constants: Vec::new(),
    };
    // Inside a service's text before its `---`: the service, whose response the `---` starts.
    let mut in_request: Option<String> = if srv_root { event_of.clone() } else { None };
    let mut expect_msg_line = false;
    let finish = |def: MsgDef, line: usize, defs: &mut HashMap<String, MsgDef>| {
        if let Some(old) = defs.get(&def.name) {
            // Older rosbag2 versions repeat the section of a type used by several others (the talker bag's
            // ParameterEvent has three identical `rcl_interfaces/Parameter` sections); only two different
            // bodies for one name make a broken schema.
            if !same_body(old, &def) {
                return Err(err(
                    line,
                    format!("type `{}` is defined twice, differently", def.name),
                ));
            }
            return Ok(());
        }
        defs.insert(def.name.clone(), def);
        Ok(())
    };
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx + 1;
        let line = strip_comment(raw).trim();
        if line.is_empty() {
            continue;
        }
        if line == "---" {
            let Some(srv) = in_request.take() else {
                return Err(err(
                    line_no,
                    "`---` separates a service's request from its response (or an action's parts); it \
                     cannot appear in a message definition",
                ));
            };
            let response = MsgDef {
                name: format!("{srv}_Response"),
                fields: Vec::new(),
                constants: Vec::new(),
            };
            finish(
                std::mem::replace(&mut current, response),
                line_no,
                &mut defs,
            )?;
            continue;
        }
        if is_separator(line) {
            in_request = None;
            let done = std::mem::replace(
                &mut current,
                MsgDef {
                    name: String::new(),
                    fields: Vec::new(),
                    constants: Vec::new(),
                },
            );
            if !done.name.is_empty() {
                finish(done, line_no, &mut defs)?;
            }
            expect_msg_line = true;
            continue;
        }
        if expect_msg_line {
            if let Some(name) = line.strip_prefix("MSG:") {
                let name = name.trim();
                if !is_type_name(name) {
                    return Err(err(
                        line_no,
                        format!("`{name}` after `MSG:` is not a type name"),
                    ));
                }
                current.name = normalize_type_name(name, "");
                expect_msg_line = false;
                continue;
            }
            if let Some(name) = line.strip_prefix("SRV:") {
                let name = name.trim();
                let srv = match name.split('/').collect::<Vec<_>>().as_slice() {
                    [p, t] if is_type_name(name) => format!("{p}/srv/{t}"),
                    [_, "srv", _] if is_type_name(name) => name.to_string(),
                    _ => {
                        return Err(err(
                            line_no,
                            format!("`{name}` after `SRV:` is not a service name (`pkg/srv/Name`)"),
                        ));
                    }
                };
                current.name = format!("{srv}_Request");
                in_request = Some(srv);
                expect_msg_line = false;
                continue;
            }
            if line.starts_with("IDL:") {
                return Err(err(
                    line_no,
                    "an `IDL:` section belongs to the ros2idl encoding, not ros2msg",
                ));
            }
            return Err(err(
                line_no,
                format!("expected `MSG: pkg/Type` after the `===` separator, found `{line}`"),
            ));
        }
        let pkg = package_of(&current.name).to_string();
        let (type_tok, rest) = match line.split_once(char::is_whitespace) {
            Some((t, r)) => (t, r.trim()),
            None => {
                return Err(err(
                    line_no,
                    format!("`{line}` has a type but no field name (expected `TYPE NAME`)"),
                ));
            }
        };
        // `int32 FOO=1`, `int32 FOO = 1`, `string S="a b"`, `float64 x 1.5`, `float64 x`
        let name_end = rest
            .find(|c: char| c.is_whitespace() || c == '=')
            .unwrap_or(rest.len());
        let name = &rest[..name_end];
        let after = rest[name_end..].trim();
        if !is_identifier(name) {
            return Err(err(
                line_no,
                format!("`{name}` is not a valid field or constant name"),
            ));
        }
        let (base, array) = parse_type(type_tok, &pkg, line_no)?;
        if let Some(value) = after.strip_prefix('=') {
            if array != ArrayKind::Single || matches!(base, BaseType::Complex(_)) {
                return Err(err(
                    line_no,
                    format!("constant `{name}` must have a primitive or string type"),
                ));
            }
            current.constants.push(Constant {
                name: name.to_string(),
                base,
                value: value.trim().to_string(),
                line: line_no,
            });
        } else {
            current.fields.push(Field {
                name: name.to_string(),
                base,
                array,
                default: (!after.is_empty()).then(|| after.to_string()),
                line: line_no,
            });
        }
    }
    if expect_msg_line {
        return Err(err(
            text.lines().count(),
            "the schema ends after a `===` separator without a `MSG:` line",
        ));
    }
    if !current.name.is_empty() {
        finish(current, text.lines().count(), &mut defs)?;
    }
    if let Some(srv) = &event_of {
        let (request, response) = (format!("{srv}_Request"), format!("{srv}_Response"));
        if defs.contains_key(&request)
            && defs.contains_key(&response)
            && defs.get(&root).is_none_or(|d| d.fields.is_empty())
        {
            defs.insert(root.clone(), service_event_def(&root, request, response));
            defs.entry(SERVICE_EVENT_INFO.to_string())
                .or_insert_with(service_event_info_def);
        }
    }
    if !defs.contains_key(&root) {
        // Only reachable when the root section was empty and is followed directly by a separator.
        defs.insert(
            root.clone(),
            MsgDef {
                name: root.clone(),
                fields: Vec::new(),
                constants: Vec::new(),
            },
        );
    }
    // Every referenced type must be defined (builtin_interfaces are known without their sections).
    let mut missing: Vec<(String, usize, String)> = Vec::new();
    for def in defs.values() {
        for f in &def.fields {
            if let BaseType::Complex(t) = &f.base
                && !defs.contains_key(t)
                && builtin_def(t).is_none()
            {
                missing.push((t.clone(), f.line, def.name.clone()));
            }
        }
    }
    missing.sort_by_key(|m| m.1);
    if let Some((t, line, owner)) = missing.into_iter().next() {
        return Err(err(
            line,
            format!(
                "type `{t}` used in `{owner}` is not defined in the schema (no `MSG: {t}` section)"
            ),
        ));
    }
    let builtins: Vec<String> = defs
        .values()
        .flat_map(|d| d.fields.iter())
        .filter_map(|f| match &f.base {
            BaseType::Complex(t) if !defs.contains_key(t) => Some(t.clone()),
            _ => None,
        })
        .collect();
    for b in builtins {
        if let Some(d) = builtin_def(&b) {
            defs.insert(b, d);
        }
    }
    let schema = MsgSchema { root, defs };
    check_recursion(&schema)?;
    Ok(schema)
}

/// A type that contains itself (directly or through other types) cannot be serialized finitely.
fn check_recursion(schema: &MsgSchema) -> Result<(), SchemaError> {
    fn visit<'a>(
        schema: &'a MsgSchema,
        name: &'a str,
        stack: &mut Vec<&'a str>,
    ) -> Result<(), SchemaError> {
        if stack.contains(&name) {
            return Err(err(
                0,
                format!(
                    "type `{name}` contains itself ({} → {name})",
                    stack.join(" → ")
                ),
            ));
        }
        let Some(def) = schema.def(name) else {
            return Ok(());
        };
        stack.push(name);
        for f in &def.fields {
            if let BaseType::Complex(t) = &f.base {
                visit(schema, t, stack)?;
            }
        }
        stack.pop();
        Ok(())
    }
    visit(schema, &schema.root, &mut Vec::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    const POSE_STAMPED: &str = "std_msgs/Header header\ngeometry_msgs/Pose pose\n\
================================================================================\n\
MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n\
================================================================================\n\
MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n\
================================================================================\n\
MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
================================================================================\n\
MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

    #[test]
    fn parses_pose_stamped_with_sections() {
        let s = parse_schema("geometry_msgs/msg/PoseStamped", POSE_STAMPED).unwrap();
        assert_eq!(s.root, "geometry_msgs/msg/PoseStamped");
        let root = s.root_def();
        assert_eq!(root.fields.len(), 2);
        assert_eq!(
            root.fields[1].base,
            BaseType::Complex("geometry_msgs/msg/Pose".into())
        );
        let pose = s.def("geometry_msgs/msg/Pose").unwrap();
        assert_eq!(
            pose.fields[0].base,
            BaseType::Complex("geometry_msgs/msg/Point".into())
        );
        let q = s.def("geometry_msgs/msg/Quaternion").unwrap();
        assert_eq!(q.fields[3].default.as_deref(), Some("1"));
        assert_eq!(q.fields[3].line, 25);
    }

    #[test]
    fn parses_arrays_bounds_constants() {
        let text = "int8 FOO=3\nstring BAR = \"a # b\" # comment\nfloat64[3] fixed\nint32[<=5] bounded\n\
                    uint8[] data\nstring<=10 name\nstring<=4[<=2] names\nwstring w\ntime t\n";
        let s = parse_schema("pkg/msg/T", text).unwrap();
        let d = s.root_def();
        assert_eq!(d.constants.len(), 2);
        assert_eq!(d.constants[1].value, "\"a # b\"");
        let kinds: Vec<_> = d.fields.iter().map(|f| f.array).collect();
        assert_eq!(
            kinds,
            vec![
                ArrayKind::Fixed(3),
                ArrayKind::Bounded(5),
                ArrayKind::Unbounded,
                ArrayKind::Single,
                ArrayKind::Bounded(2),
                ArrayKind::Single,
                ArrayKind::Single
            ]
        );
        assert_eq!(d.fields[3].base, BaseType::String { bound: Some(10) });
        assert_eq!(
            d.fields[6].base,
            BaseType::Complex("builtin_interfaces/msg/Time".into())
        );
        assert!(s.def("builtin_interfaces/msg/Time").is_some());
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse_schema("pkg/msg/T", "float64 x\nfloat64[abc y\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.to_string().starts_with("line 2: "), "{e}");
        let e = parse_schema("pkg/msg/T", "float64 x\nfloat64\n").unwrap_err();
        assert_eq!(e.line, 2);
        let e = parse_schema("pkg/msg/T", "float64 x\nfoo/Bar y\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("foo/msg/Bar"), "{e}");
        let e = parse_schema("pkg/msg/T", "float64 x\n=====\nfloat64 y\n").unwrap_err();
        assert_eq!(e.line, 3);
        let e = parse_schema("pkg/msg/T", "float64 9x\n").unwrap_err();
        assert_eq!(e.line, 1);
    }

    #[test]
    fn a_repeated_identical_section_is_accepted_and_a_different_one_is_an_error() {
        // Older rosbag2 versions repeat a type's section once per type that uses it (talker.mcap).
        let text = "pkg/P a\npkg/Q b\n===\nMSG: pkg/Q\npkg/P p\n===\nMSG: pkg/P\n# doc\nfloat64 x\n\
                    ===\nMSG: pkg/P\nfloat64 x\n";
        let s = parse_schema("pkg/msg/T", text).unwrap();
        assert_eq!(s.def("pkg/msg/P").unwrap().fields.len(), 1);
        let e = parse_schema(
            "pkg/msg/T",
            "pkg/P a\n===\nMSG: pkg/P\nfloat64 x\n===\nMSG: pkg/P\nfloat32 x\n",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 7: type `pkg/msg/P` is defined twice, differently"
        );
    }

    fn field_summary(d: &MsgDef) -> Vec<(String, BaseType, ArrayKind)> {
        d.fields
            .iter()
            .map(|f| (f.name.clone(), f.base.clone(), f.array))
            .collect()
    }

    #[test]
    fn a_service_event_from_the_srv_text_is_the_event_message() {
        // What rosbag2 (Iron) writes for `/add_two_ints/_service_event`: the .srv file as it is.
        let s = parse_schema(
            "example_interfaces/srv/AddTwoInts_Event",
            "int64 a\nint64 b\n---\nint64 sum\n",
        )
        .unwrap();
        let root = s.root_def();
        assert_eq!(
            field_summary(root),
            vec![
                (
                    "info".into(),
                    BaseType::Complex("service_msgs/msg/ServiceEventInfo".into()),
                    ArrayKind::Single
                ),
                (
                    "request".into(),
                    BaseType::Complex("example_interfaces/srv/AddTwoInts_Request".into()),
                    ArrayKind::Bounded(1)
                ),
                (
                    "response".into(),
                    BaseType::Complex("example_interfaces/srv/AddTwoInts_Response".into()),
                    ArrayKind::Bounded(1)
                ),
            ]
        );
        let req = s.def("example_interfaces/srv/AddTwoInts_Request").unwrap();
        assert_eq!(
            req.fields
                .iter()
                .map(|f| f.name.as_str())
                .collect::<Vec<_>>(),
            ["a", "b"]
        );
        let resp = s.def("example_interfaces/srv/AddTwoInts_Response").unwrap();
        assert_eq!(resp.fields[0].name, "sum");
        assert_eq!(resp.fields[0].line, 4);
        let info = s.def("service_msgs/msg/ServiceEventInfo").unwrap();
        assert_eq!(info.fields[2].array, ArrayKind::Fixed(16));
        assert!(s.def("builtin_interfaces/msg/Time").is_some());
    }

    #[test]
    fn a_service_event_in_an_srv_section_with_dependencies() {
        // rosbag2 since 2024: `SRV: pkg/srv/Name`, then the sections of the types the service uses.
        let text = "================================================================================\n\
                    SRV: pkg/srv/Move\nPoint target\n---\nbool ok\n\
                    ================================================================================\n\
                    MSG: pkg/Point\nfloat64 x\n";
        let s = parse_schema("pkg/srv/Move_Event", text).unwrap();
        assert_eq!(s.root_def().fields.len(), 3);
        let req = s.def("pkg/srv/Move_Request").unwrap();
        assert_eq!(
            req.fields[0].base,
            BaseType::Complex("pkg/msg/Point".into())
        );
        assert!(s.def("pkg/msg/Point").is_some());
    }

    #[test]
    fn a_dash_line_in_a_message_is_an_error_naming_it() {
        let e = parse_schema("pkg/msg/T", "float64 x\n---\nfloat64 y\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("request from its response"), "{e}");
        // A second `---` in a service (an action's three parts) is one too.
        let e = parse_schema("pkg/srv/A_Event", "int8 a\n---\nint8 b\n---\nint8 c\n").unwrap_err();
        assert_eq!(e.line, 4);
    }

    #[test]
    fn recursion_is_an_error() {
        let e = parse_schema("pkg/msg/A", "B b\n===\nMSG: pkg/B\nA a\n").unwrap_err();
        assert!(e.message.contains("contains itself"), "{e}");
    }
}
