//! A live Foxglove view of the stack: serves its topics over the Foxglove WebSocket protocol
//! (the `foxglove` crate's server). Depth frames go out as `foxglove.RawImage` with a
//! `foxglove.CameraCalibration` and a `foxglove.FrameTransforms` on `tf`, robot poses as
//! `foxglove.PoseInFrame` (and `tf`), every other topic as the logger's JSON. Read-only: the
//! server advertises no client publishing, services or parameters.

use crate::logger::Loggable;
use crate::Common;
use anyhow::Context as _;
use clap::Parser;
use foxglove::messages::{CameraCalibration, FrameTransform, FrameTransforms, PoseInFrame, Quaternion, RawImage, Timestamp, Vector3};
use std::sync::Arc;
use std::time::Duration;
use transport::{Context, Message};

#[derive(Parser)]
#[command(about = "Serves the stack's topics to Foxglove over its WebSocket protocol")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// Address to listen on. Anything beyond loopback is reachable by anyone who can reach
    /// this host: there is no authentication in Foxglove's protocol.
    #[arg(long, default_value = "127.0.0.1:8765")]
    listen: String,
    /// Topics to serve: NAME or NAME:TYPE (repeatable; default: every standard topic but the
    /// keyframe and embedding sets).
    #[arg(long)]
    topic: Vec<String>,
}

/// Forwards one topic's new messages; returns how many.
type Forward = Box<dyn FnMut() -> anyhow::Result<u64>>;

fn stamp(ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32))
}

fn vector(p: [f64; 3]) -> Option<Vector3> {
    Some(Vector3 { x: p[0], y: p[1], z: p[2] })
}

fn quaternion(q: [f64; 4]) -> Option<Quaternion> {
    Some(Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] })
}

/// The foxglove-crate form of the logger's derived transform (`crate::logger::Derived`).
fn transform(stamp_ns: u64, child: &str, t: [f64; 3], q: [f64; 4]) -> FrameTransform {
    FrameTransform { timestamp: stamp(stamp_ns), parent_frame_id: "map".into(), child_frame_id: child.into(), translation: vector(t), rotation: quaternion(q) }
}

/// What a depth frame becomes in Foxglove: the image, its calibration (ROS pixel convention)
/// and the optical frame's pose in the map.
pub fn depth_messages(h: &messages::DepthFrameHeader, depth_m: &[f32]) -> (RawImage, CameraCalibration, FrameTransforms) {
    let k = &h.intrinsics;
    let frame = h.header.frame_id.as_str().to_string();
    let data: Vec<u8> = depth_m.iter().flat_map(|v| v.to_le_bytes()).collect();
    let image = RawImage {
        timestamp: stamp(h.header.stamp_ns),
        frame_id: frame.clone(),
        width: k.width,
        height: k.height,
        encoding: "32FC1".into(),
        step: k.width * 4,
        data: data.into(),
    };
    let (km, p) = crate::logger::ros_camera_matrices(k);
    let calibration = CameraCalibration {
        timestamp: stamp(h.header.stamp_ns),
        frame_id: frame.clone(),
        width: k.width,
        height: k.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: km.to_vec(),
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: p.to_vec(),
    };
    let q = crate::logger::world_from_optical(&h.world_from_camera);
    let tf = FrameTransforms { transforms: vec![transform(h.header.stamp_ns, &frame, h.world_from_camera.position_m, q)] };
    (image, calibration, tf)
}

struct Channels {
    ctx: Arc<foxglove::Context>,
    tf: Arc<foxglove::Channel<FrameTransforms>>,
}

fn depth_forward(ctx: &Context, ch: &Channels, name: &'static str) -> anyhow::Result<Forward> {
    let sub = ctx.subscriber::<messages::DepthFrameHeader>(crate::topic_of(name, "DepthFrame"))?;
    let image = ch.ctx.channel_builder(format!("/{name}")).build::<RawImage>();
    let calibration = ch.ctx.channel_builder(format!("/{name}/calibration")).build::<CameraCalibration>();
    let tf = ch.tf.clone();
    Ok(Box::new(move || {
        let mut n = 0;
        while let Some(m) = sub.try_recv()? {
            n += 1;
            // Nothing is rendered for a view no client subscribed to.
            if !(image.has_sinks() || calibration.has_sinks() || tf.has_sinks()) {
                continue;
            }
            let (i, c, t) = depth_messages(m.header(), m.payload());
            let ns = m.header().header.stamp_ns;
            image.log_with_time(&i, ns);
            calibration.log_with_time(&c, ns);
            tf.log_with_time(&t, ns);
        }
        Ok(n)
    }))
}

fn pose_forward(ctx: &Context, ch: &Channels, name: &'static str) -> anyhow::Result<Forward> {
    let sub = ctx.subscriber::<messages::RobotPose>(crate::topic_of(name, "RobotPose"))?;
    let pose = ch.ctx.channel_builder(format!("/{name}")).build::<PoseInFrame>();
    let tf = ch.tf.clone();
    Ok(Box::new(move || {
        let mut n = 0;
        while let Some(m) = sub.try_recv()? {
            n += 1;
            let r = m.header();
            let ns = r.header.stamp_ns;
            let p = &r.world_from_base;
            let child = if r.header.frame_id.as_str().is_empty() { "base_link" } else { r.header.frame_id.as_str() };
            pose.log_with_time(
                &PoseInFrame {
                    timestamp: stamp(ns),
                    frame_id: "map".into(),
                    pose: Some(foxglove::messages::Pose { position: vector(p.position_m), orientation: quaternion(p.orientation_xyzw) }),
                },
                ns,
            );
            tf.log_with_time(&FrameTransforms { transforms: vec![transform(ns, child, p.position_m, p.orientation_xyzw)] }, ns);
        }
        Ok(n)
    }))
}

/// Any other topic: the logger's JSON body and JSON schema.
fn json_forward<T: Message + Loggable>(ctx: &Context, ch: &Channels, name: &'static str, ty: &str) -> anyhow::Result<Forward> {
    let sub = ctx.subscriber::<T>(crate::topic_of(name, ty))?;
    let schema = foxglove::Schema::new(T::SCHEMA, "jsonschema", T::schema().to_string().into_bytes());
    let channel = ch
        .ctx
        .channel_builder(format!("/{name}"))
        .message_encoding("json")
        .schema(schema)
        .build_raw()
        .with_context(|| format!("foxglove channel for {name}"))?;
    Ok(Box::new(move || {
        let mut n = 0;
        while let Some(m) = sub.try_recv()? {
            n += 1;
            let mut body = String::new();
            m.header().write_json(m.payload(), &mut body);
            channel.log_with_meta(body.as_bytes(), foxglove::PartialMetadata { log_time: Some(m.header().stamp_ns()) });
        }
        Ok(n)
    }))
}

fn forward(ctx: &Context, ch: &Channels, name: &'static str, ty: &str) -> anyhow::Result<Forward> {
    match ty {
        "DepthFrame" => depth_forward(ctx, ch, name),
        "RobotPose" => pose_forward(ctx, ch, name),
        _ => crate::dispatch!(ty, json_forward(ctx, ch, name, ty)),
    }
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    let (host, port) = a.listen.rsplit_once(':').with_context(|| format!("--listen {}: expected HOST:PORT", a.listen))?;
    let port: u16 = port.parse().with_context(|| format!("--listen {}: port {port:?} is not a number", a.listen))?;
    if !matches!(host, "127.0.0.1" | "localhost" | "::1" | "[::1]") {
        eprintln!("foxglove: listening on {host}: anyone who reaches this host sees the stack (the protocol has no authentication)");
    }
    let ctx = a.common.context("foxglove")?;
    let fox = foxglove::Context::new();
    let channels = Channels { tf: Arc::new(fox.channel_builder("/tf").build::<FrameTransforms>()), ctx: fox.clone() };
    let specs: Vec<String> = if a.topic.is_empty() {
        use messages::topics::*;
        [DEPTH.name, ROBOT_POSE.name, GOAL.name, ACTIONS.name, EPISODE_EVENTS.name, ROBOT_ACTION.name, ROBOT_RESET.name, LOG.name]
            .iter()
            .map(|s| s.to_string())
            .collect()
    } else {
        a.topic.clone()
    };
    let mut forwards = vec![];
    for s in &specs {
        let (name, ty) = crate::parse_topic(s)?;
        let name = a.common.topic(messages::Topic::<()>::command(name))?.name;
        forwards.push(forward(&ctx, &channels, name, ty)?);
    }
    let server = foxglove::WebSocketServer::new()
        .name(format!("vnt stack {}", a.common.stack))
        .bind(host, port)
        .context(&fox)
        .start_blocking()
        .with_context(|| format!("foxglove: starting the WebSocket server on {}", a.listen))?;
    eprintln!("foxglove: stack {} served at ws://{host}:{} ({} topics)", a.common.stack, server.port(), specs.len());
    let result = crate::run_until_terminated(|| loop {
        ctx.wait(Duration::from_millis(200))?;
        for f in forwards.iter_mut() {
            f()?;
        }
    });
    server.stop().wait_blocking();
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The live view and the log agree: the same pixels, calibration and transform.
    #[test]
    fn a_depth_frame_is_served_as_the_logger_records_it() {
        let h = messages::DepthFrameHeader {
            header: messages::Header { seq: 4, stamp_ns: 3_000_000_007, frame_id: messages::Name32::new("camera_optical") },
            intrinsics: messages::CameraIntrinsics { width: 2, height: 1, fx: 95.2, fy: 95.2, cx: 1.0, cy: 0.5 },
            world_from_camera: messages::Pose3::planar(1.0, 2.0, 0.6, 0.7),
        };
        let px = [1.25f32, 0.0];
        let (img, cal, tf) = depth_messages(&h, &px);
        assert_eq!((img.width, img.height, img.step, img.encoding.as_str()), (2, 1, 8, "32FC1"));
        assert_eq!(&img.data[..], &[1.25f32.to_le_bytes(), 0.0f32.to_le_bytes()].concat()[..]);
        let logged = h.derived("camera/depth");
        let k: Vec<f64> = logged[0].body["K"].as_array().expect("K").iter().filter_map(|v| v.as_f64()).collect();
        assert_eq!(cal.k, k);
        assert_eq!(cal.k[2], 0.5, "the principal point in ROS's convention");
        let r = &logged[1].body["transforms"][0]["rotation"];
        let q = tf.transforms[0].rotation.expect("rotation");
        assert_eq!([q.x, q.y, q.z, q.w], ["x", "y", "z", "w"].map(|c| r[c].as_f64().expect("number")));
        assert_eq!(tf.transforms[0].child_frame_id, img.frame_id);
        assert_eq!(img.timestamp, stamp(3_000_000_007));
    }
}
