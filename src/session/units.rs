//! Physical units of channels, where the message type says them.
//!
//! ROS messages carry SI units by convention (REP 103: metres, radians, seconds, newtons); the field path of a
//! flattened channel (`pose.position.x`, `twist.angular.z`, `wrench.force.y`) says which quantity it is. A
//! `sensor_msgs/JointState` does not say whether a joint is revolute or prismatic, so only the dVRK's jaw and
//! gripper joints (revolute) get units. Everything else is unknown (`None`), never guessed.

use crate::session::Stream;

/// The unit of channel `name` of `stream`, when known.
pub fn channel_unit(stream: &Stream, name: &str) -> Option<&'static str> {
    let field = name.rsplit_once('.').map_or(name, |(path, _)| path);
    let last = field.rsplit('.').next().unwrap_or(field);
    let under = |part: &str| field.split('.').any(|p| p == part);
    match last {
        "position" | "translation" if name.contains('.') => return Some("m"),
        "linear" if under("accel") => return Some("m/s^2"),
        "angular" if under("accel") => return Some("rad/s^2"),
        "linear" if under("twist") || stream.schema.contains("Twist") => return Some("m/s"),
        "angular" if under("twist") || stream.schema.contains("Twist") => return Some("rad/s"),
        "linear_acceleration" => return Some("m/s^2"),
        "angular_velocity" => return Some("rad/s"),
        "force" => return Some("N"),
        "torque" => return Some("N*m"),
        _ => {}
    }
    // JointState arrays: `position[0]`, `velocity[0]`, `effort[0]`, or named by joint (`position jaw`).
    let revolute = stream.schema.ends_with("JointState")
        && stream
            .topic
            .split('/')
            .any(|p| p == "jaw" || p == "gripper");
    if revolute {
        let base = name.split(['[', ' ']).next().unwrap_or(name);
        return match base {
            "position" => Some("rad"),
            "velocity" => Some("rad/s"),
            "effort" => Some("N*m"),
            _ => None,
        };
    }
    None
}

/// A CSV column header for a channel: its full name, with ` [unit]` when the unit is known.
pub fn header(stream: &Stream, name: &str) -> String {
    let full = format!("{}/{}", stream.topic, name);
    match channel_unit(stream, name) {
        Some(u) => format!("{full} [{u}]"),
        None => full,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(topic: &str, schema: &str, name: &str) -> Option<&'static str> {
        channel_unit(&Stream::new(topic, schema), name)
    }

    #[test]
    fn ros_fields_get_their_si_units() {
        let pose = "geometry_msgs/msg/PoseStamped";
        assert_eq!(
            unit("/PSM1/measured_cp", pose, "pose.position.x"),
            Some("m")
        );
        assert_eq!(unit("/PSM1/measured_cp", pose, "pose.orientation.w"), None);
        let tw = "geometry_msgs/msg/TwistStamped";
        assert_eq!(unit("/PSM1/measured_cv", tw, "twist.linear.y"), Some("m/s"));
        assert_eq!(
            unit("/PSM1/measured_cv", tw, "twist.angular.z"),
            Some("rad/s")
        );
        let wr = "geometry_msgs/msg/WrenchStamped";
        assert_eq!(unit("/ft", wr, "wrench.force.x"), Some("N"));
        assert_eq!(unit("/ft", wr, "wrench.torque.x"), Some("N*m"));
        let tf = "geometry_msgs/msg/TransformStamped";
        assert_eq!(unit("/tf", tf, "transform.translation.z"), Some("m"));
        assert_eq!(unit("/tf", tf, "transform.rotation.x"), None);
        let imu = "sensor_msgs/msg/Imu";
        assert_eq!(unit("/imu", imu, "linear_acceleration.x"), Some("m/s^2"));
        assert_eq!(unit("/imu", imu, "angular_velocity.x"), Some("rad/s"));
        assert_eq!(unit("/a", "", "accel.linear.x"), Some("m/s^2"));
    }

    #[test]
    fn only_jaw_and_gripper_joints_get_units() {
        let js = "sensor_msgs/msg/JointState";
        assert_eq!(
            unit("/PSM1/jaw/measured_js", js, "position[0]"),
            Some("rad")
        );
        assert_eq!(
            unit("/MTML/gripper/measured_js", js, "velocity[0]"),
            Some("rad/s")
        );
        assert_eq!(unit("/PSM1/jaw/measured_js", js, "effort[0]"), Some("N*m"));
        assert_eq!(
            unit("/PSM1/jaw/measured_js", js, "position jaw"),
            Some("rad")
        );
        // A PSM's joints mix revolute and prismatic: unknown.
        assert_eq!(unit("/PSM1/measured_js", js, "position[2]"), None);
        // A bare `position` (a scalar message) says nothing about its quantity.
        assert_eq!(unit("/x", "std_msgs/msg/Float64", "data"), None);
        assert_eq!(unit("/x", "", "position"), None);
    }

    #[test]
    fn headers_name_the_unit_when_known() {
        let s = Stream::new("/PSM2/measured_cp", "geometry_msgs/msg/PoseStamped");
        assert_eq!(
            header(&s, "pose.position.y"),
            "/PSM2/measured_cp/pose.position.y [m]"
        );
        assert_eq!(
            header(&s, "pose.orientation.x"),
            "/PSM2/measured_cp/pose.orientation.x"
        );
    }
}
