//! The messages of `run.mcap` and of the live view (`crate::live`), built
//! from the Foxglove SDK's message types (`foxglove::messages`), which
//! carry their own schemas; and `formation.TickMetrics`, the one message
//! of this project's own.
//!
//! Both outputs take their messages from here, so a recorded run and a
//! live one look the same to Foxglove and to Rerun.

use formation::obstacle::Obstacle;
use foxglove::messages::{
    line_primitive, log, packed_element_field, Color, LinePrimitive, Log, PackedElementField,
    PointCloud, Pose, PoseInFrame, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive,
    Timestamp, Vector3,
};
use foxglove::{Encode, Schema};

/// The frame every pose, point and scene entity is in.
pub const FRAME: &str = "world";

/// The id of the route's entity on `/route` (stable: each message replaces it).
pub(crate) const ROUTE_ENTITY: &str = "route";

/// Spacing (m) of the points that trace obstacle outlines on
/// `/points/obstacles`.
const OUTLINE_STEP: f64 = 0.02;

/// Nanoseconds of simulated time at `tick`.
pub(crate) fn log_time(tick: u64, dt: f64) -> u64 {
    let ns = (tick as f64 * dt * 1e9).round();
    if ns.is_finite() && ns > 0.0 {
        ns as u64
    } else {
        0
    }
}

/// The timestamp of `ns` nanoseconds (saturating past 2106, which no
/// simulated time reaches).
pub(crate) fn timestamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

fn vector3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

/// The pose at `(x, y, 0)` turned by `yaw` about z.
fn pose(x: f64, y: f64, yaw: f64) -> Pose {
    Pose {
        position: Some(vector3(x, y, 0.0)),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: (0.5 * yaw).sin(),
            w: (0.5 * yaw).cos(),
        }),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn heading(vx: f64, vy: f64) -> f64 {
    if vx == 0.0 && vy == 0.0 {
        0.0
    } else {
        vy.atan2(vx)
    }
}

/// `foxglove.PoseInFrame`, heading from the velocity.
pub(crate) fn pose_msg(ns: u64, x: f64, y: f64, vx: f64, vy: f64) -> PoseInFrame {
    PoseInFrame {
        timestamp: Some(timestamp(ns)),
        frame_id: FRAME.to_owned(),
        pose: Some(pose(x, y, heading(vx, vy))),
    }
}

/// `foxglove.PointCloud` of `points` (x, y, z as float64, z = 0).
pub(crate) fn cloud_msg(ns: u64, points: &[[f64; 2]]) -> PointCloud {
    let fields = ["x", "y", "z"]
        .into_iter()
        .enumerate()
        .map(|(k, name)| PackedElementField {
            name: name.to_owned(),
            offset: 8 * k as u32,
            r#type: packed_element_field::NumericType::Float64 as i32,
        })
        .collect();
    let mut data = Vec::with_capacity(24 * points.len());
    for p in points {
        for v in [p[0], p[1], 0.0] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    PointCloud {
        timestamp: Some(timestamp(ns)),
        frame_id: FRAME.to_owned(),
        pose: Some(pose(0.0, 0.0, 0.0)),
        point_stride: 24,
        fields,
        data: data.into(),
    }
}

/// Points every [`OUTLINE_STEP`] along the segment `a`-`b` (without `b`).
fn sample(a: &[f64; 2], b: &[f64; 2], out: &mut Vec<[f64; 2]>) {
    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let n = (len / OUTLINE_STEP).ceil().clamp(1.0, 1e6) as usize;
    for i in 0..n {
        let s = i as f64 / n as f64;
        out.push([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]);
    }
}

/// The outlines of `obstacles` as points.
pub(crate) fn outline_points(obstacles: &[Obstacle]) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    for o in obstacles.iter().flat_map(Obstacle::primitives) {
        match &o {
            // Not among the primitives: sampled as its two polygons.
            Obstacle::Passage { .. } => {}
            Obstacle::Polygon { vertices } => {
                for (k, a) in vertices.iter().enumerate() {
                    sample(a, &vertices[(k + 1) % vertices.len()], &mut out);
                }
            }
            Obstacle::Segment { a, b } => {
                sample(a, b, &mut out);
                out.push(*b);
            }
            Obstacle::Point { at } => out.push(*at),
        }
    }
    out
}

/// A line through `points` (z = 0) of `kind`, `thickness` m, in `c`.
fn line(
    kind: line_primitive::Type,
    points: &[[f64; 2]],
    thickness: f64,
    c: Color,
) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: Some(pose(0.0, 0.0, 0.0)),
        thickness,
        points: points
            .iter()
            .map(|p| foxglove::messages::Point3 {
                x: p[0],
                y: p[1],
                z: 0.0,
            })
            .collect(),
        color: Some(c),
        ..Default::default()
    }
}

fn sphere(at: &[f64; 2], size: f64, c: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(pose(at[0], at[1], 0.0)),
        size: Some(vector3(size, size, size)),
        color: Some(c),
    }
}

/// An entity `id` at `ns`, without a lifetime (it lasts until replaced).
fn entity(ns: u64, id: String) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(ns)),
        frame_id: FRAME.to_owned(),
        id,
        ..Default::default()
    }
}

/// `foxglove.SceneUpdate`: line loops (polygons), lines (segments) and
/// spheres (points), grey.
pub(crate) fn obstacles_msg(obstacles: &[Obstacle], ns: u64) -> SceneUpdate {
    let grey = color(0.45, 0.45, 0.45, 1.0);
    let loop_of = |v: &[[f64; 2]]| line(line_primitive::Type::LineLoop, v, 0.03, grey);
    let entities = obstacles
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let mut e = entity(ns, format!("obstacle/{k}"));
            match o {
                Obstacle::Polygon { vertices } => e.lines.push(loop_of(vertices)),
                Obstacle::Passage { .. } => {
                    for block in o.blocks().unwrap_or_default() {
                        e.lines.push(loop_of(&block));
                    }
                }
                Obstacle::Segment { a, b } => {
                    e.lines
                        .push(line(line_primitive::Type::LineStrip, &[*a, *b], 0.05, grey))
                }
                Obstacle::Point { at } => e.spheres.push(sphere(at, 0.1, grey)),
            }
            e
        })
        .collect();
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// `foxglove.SceneUpdate` with the route entity: a teal line strip
/// through `waypoints` (z = 0) and a small sphere at each gate.
pub(crate) fn route_msg(ns: u64, waypoints: &[[f64; 2]], gates: &[[f64; 2]]) -> SceneUpdate {
    let teal = color(0.0, 0.5, 0.5, 1.0);
    let mut e = entity(ns, ROUTE_ENTITY.to_owned());
    e.spheres = gates.iter().map(|g| sphere(g, 0.08, teal)).collect();
    if waypoints.len() >= 2 {
        e.lines
            .push(line(line_primitive::Type::LineStrip, waypoints, 0.03, teal));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    }
}

/// `foxglove.SceneUpdate` with the shape entity: the curve the robots
/// settle on (`curve`, closed), a dashed-looking thin purple loop.
pub(crate) fn shape_msg(ns: u64, curve: &[[f64; 2]]) -> SceneUpdate {
    let purple = color(0.58, 0.40, 0.74, 1.0);
    let mut e = entity(ns, SHAPE_ENTITY.to_owned());
    e.lines
        .push(line(line_primitive::Type::LineLoop, curve, 0.015, purple));
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    }
}

/// The entity id of the shape in force in `/shape`.
pub(crate) const SHAPE_ENTITY: &str = "shape";

/// The level of a `foxglove.Log` message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Something that happens in a run as planned (a start, a join, the end).
    Info,
    /// A replan.
    Warning,
    /// A failure, a robot lost, a stall.
    Error,
}

/// `foxglove.Log` at `level`.
pub(crate) fn log_msg(ns: u64, level: Level, message: &str, name: &str, file: &str) -> Log {
    let level = match level {
        Level::Info => log::Level::Info,
        Level::Warning => log::Level::Warning,
        Level::Error => log::Level::Error,
    };
    Log {
        timestamp: Some(timestamp(ns)),
        level: level as i32,
        message: message.to_owned(),
        name: name.to_owned(),
        file: file.to_owned(),
        line: 0,
    }
}

/// `formation.TickMetrics`: one row of `ticks.csv` (the metrics of
/// `formation::metrics::TickSummary` at a tick).
///
/// The Foxglove SDK has no message for these, so the schema is this
/// project's (`plots/proto/TickMetrics.proto`); the message is encoded by
/// prost, as the SDK's own messages are, and its FileDescriptorSet is
/// built by [`tick_metrics_descriptor`]. The three distances are proto3
/// `optional`: a non-finite one (no pair of robots, no obstacle) is left
/// out rather than written as a number no plot can show.
#[derive(Clone, PartialEq, prost::Message)]
pub struct TickMetrics {
    /// tick · dt.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    /// The tick.
    #[prost(uint64, tag = "2")]
    pub tick: u64,
    /// Simulated time (s).
    #[prost(double, tag = "3")]
    pub t: f64,
    /// Robots in the membership.
    #[prost(uint32, tag = "4")]
    pub members: u32,
    /// Smallest centre distance between two robots (m).
    #[prost(double, optional, tag = "5")]
    pub min_robot_distance: Option<f64>,
    /// Smallest robot clearance to an obstacle (m).
    #[prost(double, optional, tag = "6")]
    pub min_obstacle_clearance: Option<f64>,
    /// Formation deviation (m).
    #[prost(double, optional, tag = "7")]
    pub deviation: Option<f64>,
}

impl TickMetrics {
    /// The metrics of `tick` (simulated time `t`), non-finite ones left out.
    pub fn new(tick: u64, t: f64, ns: u64, members: u64, metrics: [f64; 3]) -> TickMetrics {
        let finite = |v: f64| v.is_finite().then_some(v);
        TickMetrics {
            timestamp: Some(timestamp(ns)),
            tick,
            t,
            members: u32::try_from(members).unwrap_or(u32::MAX),
            min_robot_distance: finite(metrics[0]),
            min_obstacle_clearance: finite(metrics[1]),
            deviation: finite(metrics[2]),
        }
    }
}

impl Encode for TickMetrics {
    type Error = prost::EncodeError;

    fn get_schema() -> Option<Schema> {
        Some(Schema::new(
            "formation.TickMetrics",
            "protobuf",
            tick_metrics_descriptor(),
        ))
    }

    fn get_message_encoding() -> String {
        "protobuf".to_owned()
    }

    fn encode(&self, buf: &mut impl foxglove::bytes::BufMut) -> Result<(), Self::Error> {
        prost::Message::encode(self, buf)
    }

    fn encoded_len(&self) -> Option<usize> {
        Some(prost::Message::encoded_len(self))
    }
}

/// The FileDescriptorSet of `formation.TickMetrics`
/// (`plots/proto/TickMetrics.proto`): `google/protobuf/timestamp.proto`,
/// taken from the SDK's own `foxglove.Log` set, then the message's file.
pub fn tick_metrics_descriptor() -> Vec<u8> {
    use prost_types::field_descriptor_proto::{Label, Type};
    use prost_types::{
        DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet,
        OneofDescriptorProto,
    };
    let log = Log::get_schema().map(|s| s.data.into_owned());
    let sdk = log
        .and_then(|d| <FileDescriptorSet as prost::Message>::decode(&d[..]).ok())
        .unwrap_or_default();
    let mut file: Vec<FileDescriptorProto> = (sdk.file.into_iter())
        .filter(|f| f.name() == "google/protobuf/timestamp.proto")
        .collect();
    let field = |name: &str, json: &str, number: i32, ty: Type| FieldDescriptorProto {
        name: Some(name.to_owned()),
        json_name: Some(json.to_owned()),
        number: Some(number),
        label: Some(Label::Optional as i32),
        r#type: Some(ty as i32),
        ..Default::default()
    };
    let mut fields = vec![
        FieldDescriptorProto {
            type_name: Some(".google.protobuf.Timestamp".to_owned()),
            ..field("timestamp", "timestamp", 1, Type::Message)
        },
        field("tick", "tick", 2, Type::Uint64),
        field("t", "t", 3, Type::Double),
        field("members", "members", 4, Type::Uint32),
    ];
    let mut oneofs = Vec::new();
    let optional = [
        ("min_robot_distance", "minRobotDistance"),
        ("min_obstacle_clearance", "minObstacleClearance"),
        ("deviation", "deviation"),
    ];
    for (k, (name, json)) in optional.into_iter().enumerate() {
        oneofs.push(OneofDescriptorProto {
            name: Some(format!("_{name}")),
            options: None,
        });
        fields.push(FieldDescriptorProto {
            oneof_index: Some(k as i32),
            proto3_optional: Some(true),
            ..field(name, json, 5 + k as i32, Type::Double)
        });
    }
    file.push(FileDescriptorProto {
        name: Some("formation/TickMetrics.proto".to_owned()),
        package: Some("formation".to_owned()),
        dependency: vec!["google/protobuf/timestamp.proto".to_owned()],
        message_type: vec![DescriptorProto {
            name: Some("TickMetrics".to_owned()),
            field: fields,
            oneof_decl: oneofs,
            ..Default::default()
        }],
        syntax: Some("proto3".to_owned()),
        ..Default::default()
    });
    prost::Message::encode_to_vec(&FileDescriptorSet { file })
}

/// `msg` encoded (protobuf).
pub(crate) fn encode<T: Encode>(msg: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(64));
    // Encoding into a growable Vec cannot run out of room, its one error.
    let _ = msg.encode(&mut buf);
    buf
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outlines_are_sampled_densely() {
        let square = Obstacle::Polygon {
            vertices: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
        };
        let pts = outline_points(&[square, Obstacle::Point { at: [5.0, 5.0] }]);
        assert_eq!(pts.len(), 4 * 50 + 1);
        assert_eq!(pts[0], [0.0, 0.0]);
        assert_eq!(pts[50], [1.0, 0.0]);
        assert_eq!(*pts.last().unwrap(), [5.0, 5.0]);
        let seg = Obstacle::Segment {
            a: [0.0, 0.0],
            b: [0.0, 0.1],
        };
        assert_eq!(outline_points(&[seg]).len(), 6);
    }

    #[test]
    fn tick_metrics_descriptor_is_the_one_generated_before() {
        // The SHA-256 of the set the removed gen_descriptors.py wrote from
        // TickMetrics.proto with protobuf's Python package (byte-equal
        // when both existed): files written before and after share it.
        use sha2::Digest;
        let hash = sha2::Sha256::digest(tick_metrics_descriptor());
        let hex: String = hash.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            hex,
            "585a63ead87b526ce974b996e2766686d27348275c8f2859ba65ca573eefde45"
        );
    }

    #[test]
    fn a_timestamp_is_seconds_and_nanoseconds() {
        let t = timestamp(2_500_000_000);
        assert_eq!((t.sec(), t.nsec()), (2, 500_000_000));
        assert_eq!(timestamp(u64::MAX).sec(), u32::MAX);
    }
}
