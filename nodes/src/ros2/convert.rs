//! ROS 2 messages to the stack's and back. Depth follows REP 118 (`32FC1` metres, `16UC1`
//! millimetres; 0, NaN and +-Inf mean no reading), frames REP 103 (images live in an optical
//! frame: z forward, x right, y down). ROS pixel centres sit at integer coordinates, the
//! stack's at `u + 0.5`, so the principal point moves by half a pixel each way.

use super::msgs::{self, CameraInfo, Image};
use super::tf::TfBuffer;
use super::Rejected;
use messages::{ActionChunk, CameraIntrinsics, DepthFrameHeader, Pose3};

/// The stack's intrinsics from a `CameraInfo` (its `K`, with binning and a region of interest
/// applied as image_geometry does).
pub fn intrinsics(info: &CameraInfo) -> Result<CameraIntrinsics, Rejected> {
    let k = &info.k;
    let (bx, by) = (info.binning_x.max(1) as f64, info.binning_y.max(1) as f64);
    let (ox, oy) = if info.roi.width > 0 && info.roi.height > 0 { (info.roi.x_offset as f64, info.roi.y_offset as f64) } else { (0.0, 0.0) };
    let (w, h) = if info.roi.width > 0 && info.roi.height > 0 { (info.roi.width, info.roi.height) } else { (info.width, info.height) };
    let intr = CameraIntrinsics {
        width: (w as f64 / bx) as u32,
        height: (h as f64 / by) as u32,
        fx: k[0] / bx,
        fy: k[4] / by,
        // Pixel edges scale with binning, ROS's integer pixel centres do not.
        cx: (k[2] - ox + 0.5) / bx,
        cy: (k[5] - oy + 0.5) / by,
    };
    intr.validate().map_err(|e| Rejected::Intrinsics(e.to_string()))?;
    Ok(intr)
}

/// A `CameraInfo` for the stack's intrinsics (no distortion, identity rectification).
pub fn camera_info(header: msgs::Header, k: &CameraIntrinsics) -> CameraInfo {
    let (cx, cy) = (k.cx - 0.5, k.cy - 0.5);
    CameraInfo {
        header,
        height: k.height,
        width: k.width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [k.fx, 0.0, cx, 0.0, k.fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [k.fx, 0.0, cx, 0.0, 0.0, k.fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        ..Default::default()
    }
}

/// Depth in metres, row-major, from a depth image whose size its `CameraInfo` confirms.
pub fn depth_m(img: &Image, info: &CameraIntrinsics) -> Result<Vec<f32>, Rejected> {
    if img.width != info.width || img.height != info.height {
        return Err(Rejected::InfoSize { width: img.width, height: img.height, info_width: info.width, info_height: info.height });
    }
    let bytes_per_pixel = match img.encoding.as_str() {
        "32FC1" => 4,
        "16UC1" | "mono16" => 2,
        other => return Err(Rejected::Encoding(other.into())),
    };
    let (w, h, step) = (img.width as usize, img.height as usize, img.step as usize);
    let need = if h == 0 { 0 } else { step * (h - 1) + w * bytes_per_pixel };
    if step < w * bytes_per_pixel || img.data.len() < need || w == 0 || h == 0 {
        return Err(Rejected::DataSize { width: img.width, height: img.height, step: img.step, need: need.max(w * bytes_per_pixel * h), got: img.data.len() });
    }
    let big = img.is_bigendian != 0;
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        let row = &img.data[v * step..v * step + w * bytes_per_pixel];
        if bytes_per_pixel == 4 {
            for (u, b) in row.chunks_exact(4).enumerate() {
                let b = [b[0], b[1], b[2], b[3]];
                let d = if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) };
                if d < 0.0 {
                    return Err(Rejected::NegativeDepth { index: v * w + u, value: d });
                }
                out.push(d);
            }
        } else {
            out.extend(row.chunks_exact(2).map(|b| {
                let mm = if big { u16::from_be_bytes([b[0], b[1]]) } else { u16::from_le_bytes([b[0], b[1]]) };
                mm as f32 / 1000.0
            }));
        }
    }
    Ok(out)
}

/// A depth image (`32FC1` little-endian metres, or `16UC1` millimetres rounded, 0 where
/// there is no reading).
pub fn image(header: msgs::Header, k: &CameraIntrinsics, depth_m: &[f32], encoding: &str) -> Result<Image, Rejected> {
    let data: Vec<u8> = match encoding {
        "32FC1" => depth_m.iter().flat_map(|d| d.to_le_bytes()).collect(),
        "16UC1" => depth_m.iter().flat_map(|d| if d.is_finite() { (d * 1e3).round().clamp(0.0, 65535.0) as u16 } else { 0 }.to_le_bytes()).collect(),
        other => return Err(Rejected::Encoding(other.into())),
    };
    let bpp = if encoding == "32FC1" { 4 } else { 2 };
    Ok(Image { header, height: k.height, width: k.width, encoding: encoding.into(), is_bigendian: 0, step: k.width * bpp, data: data.into() })
}

/// The stack's depth frame from a ROS 2 depth image, its intrinsics and the pose of the
/// image's optical frame in the world (the stack's header carries the camera's body frame,
/// REP 103: x forward).
pub fn depth_frame(img: &Image, k: &CameraIntrinsics, world_from_optical: &Pose3, seq: u64, frame: &str) -> Result<(DepthFrameHeader, Vec<f32>), Rejected> {
    let depth = depth_m(img, k)?;
    let header = DepthFrameHeader {
        header: messages::Header { seq, stamp_ns: stamp_ns(&img.header)?, frame_id: messages::Name32::new(frame) },
        intrinsics: *k,
        world_from_camera: crate::frames::body_from_optical_pose(world_from_optical),
    };
    header.validate(&depth).map_err(|e| Rejected::Pose(e.to_string()))?;
    Ok((header, depth))
}

pub fn pose3(p: &msgs::Pose) -> Pose3 {
    let (t, q) = (p.position, p.orientation);
    Pose3 { position_m: [t.x, t.y, t.z], orientation_xyzw: [q.x, q.y, q.z, q.w] }
}

pub fn ros_pose(p: &Pose3) -> msgs::Pose {
    let ([x, y, z], [qx, qy, qz, qw]) = (p.position_m, p.orientation_xyzw);
    msgs::Pose { position: msgs::Vector3 { x, y, z }, orientation: msgs::Quaternion { x: qx, y: qy, z: qz, w: qw } }
}

pub fn stamp_ns(h: &msgs::Header) -> Result<u64, Rejected> {
    h.stamp.to_ns().ok_or(Rejected::Stamp { sec: h.stamp.sec, nanosec: h.stamp.nanosec })
}

/// A goal in `map_frame` from a `PoseStamped` (RViz's and Foxglove's goal tools): in the
/// map frame already (or with no frame), or in a frame the transform buffer can put there.
pub fn goal_position(goal: &msgs::PoseStamped, map_frame: &str, tf: &TfBuffer) -> Result<[f64; 2], Rejected> {
    let p = pose3(&goal.pose);
    if p.position_m.iter().any(|v| !v.is_finite()) {
        return Err(Rejected::Pose(format!("position {:?} is not finite", p.position_m)));
    }
    let frame = goal.header.frame_id.trim_start_matches('/');
    if frame.is_empty() || frame == map_frame {
        return Ok([p.position_m[0], p.position_m[1]]);
    }
    let map_from_frame = super::tf::isometry(&tf.lookup(map_frame, frame, None, 0)?);
    let [x, y, z] = p.position_m;
    let q = map_from_frame * nalgebra::Point3::new(x, y, z);
    Ok([q.x, q.y])
}

/// The poses a chunk's actions lead through from the pose it was planned from (a plan for
/// display: no collisions).
pub fn plan_poses(chunk: &ActionChunk) -> Vec<Pose3> {
    crate::logger::dead_reckon(&chunk.world_from_base, chunk.actions())
}

/// A `nav_msgs/Path` through `poses`, every pose stamped `stamp_ns`.
pub fn path(frame: &str, stamp_ns: u64, poses: &[Pose3]) -> msgs::Path {
    let header = msgs::Header { stamp: msgs::Time::from_ns(stamp_ns), frame_id: frame.into() };
    msgs::Path { poses: poses.iter().map(|p| msgs::PoseStamped { header: header.clone(), pose: ros_pose(p) }).collect(), header }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(w: u32, h: u32) -> CameraInfo {
        camera_info(msgs::Header::default(), &CameraIntrinsics { width: w, height: h, fx: 100.0, fy: 100.0, cx: w as f64 / 2.0, cy: h as f64 / 2.0 })
    }

    #[test]
    fn intrinsics_move_the_principal_point_by_half_a_pixel_and_round_trip() {
        let k = intrinsics(&info(4, 2)).expect("valid");
        assert_eq!((k.width, k.height, k.fx, k.cx, k.cy), (4, 2, 100.0, 2.0, 1.0));
        let ros = info(4, 2);
        assert_eq!((ros.k[2], ros.k[5]), (1.5, 0.5), "ROS's centre of a 4 x 2 image is pixel (1.5, 0.5)");
        // Binning halves the size and the focal lengths.
        let mut binned = info(640, 480);
        binned.binning_x = 2;
        binned.binning_y = 2;
        let b = intrinsics(&binned).expect("binned");
        assert_eq!((b.width, b.height, b.fx, b.fy), (320, 240, 50.0, 50.0));
        assert!((b.cx - 160.0).abs() < 1e-9 && (b.cy - 120.0).abs() < 1e-9, "{b:?}");
        let mut zero = info(4, 2);
        zero.k[0] = 0.0;
        assert!(matches!(intrinsics(&zero), Err(Rejected::Intrinsics(_))));
    }

    #[test]
    fn depth_encodings_convert_both_ways_with_no_reading_kept() {
        let k = intrinsics(&info(3, 2)).expect("valid");
        let d = [0.5f32, 1.25, 0.0, f32::NAN, 7.0, 65.0];
        let f = image(msgs::Header::default(), &k, &d, "32FC1").expect("32FC1");
        assert_eq!((f.step, f.data.len()), (12, 24));
        let back = depth_m(&f, &k).expect("back");
        assert_eq!(back[..3], d[..3]);
        assert!(back[3].is_nan());
        let mm = image(msgs::Header::default(), &k, &d, "16UC1").expect("16UC1");
        let back = depth_m(&mm, &k).expect("back");
        assert_eq!(back, vec![0.5, 1.25, 0.0, 0.0, 7.0, 65.0], "millimetres; NaN is written as 0 (no reading)");
        // Big-endian and padded rows.
        let mut be = Image { encoding: "16UC1".into(), width: 1, height: 2, step: 4, is_bigendian: 1, ..Default::default() };
        be.data = vec![0x03, 0xE8, 0xFF, 0xFF, 0x07, 0xD0, 0xFF, 0xFF].into();
        let k1 = CameraIntrinsics { width: 1, height: 2, ..k };
        assert_eq!(depth_m(&be, &k1).expect("be"), vec![1.0, 2.0]);
    }

    #[test]
    fn bad_images_are_rejected_with_what_is_wrong() {
        let k = intrinsics(&info(3, 2)).expect("valid");
        let good = image(msgs::Header::default(), &k, &[1.0; 6], "32FC1").expect("ok");
        let mut rgb = good.clone();
        rgb.encoding = "rgb8".into();
        assert_eq!(depth_m(&rgb, &k), Err(Rejected::Encoding("rgb8".into())));
        let mut short = good.clone();
        short.data.truncate(20);
        assert!(matches!(depth_m(&short, &k), Err(Rejected::DataSize { need: 24, got: 20, .. })));
        let mut narrow_step = good.clone();
        narrow_step.step = 8;
        assert!(matches!(depth_m(&narrow_step, &k), Err(Rejected::DataSize { .. })));
        let other = intrinsics(&info(4, 2)).expect("valid");
        assert!(matches!(depth_m(&good, &other), Err(Rejected::InfoSize { width: 3, info_width: 4, .. })));
        let neg = image(msgs::Header::default(), &k, &[1.0, 1.0, 1.0, 1.0, -2.0, 1.0], "32FC1").expect("ok");
        assert_eq!(depth_m(&neg, &k), Err(Rejected::NegativeDepth { index: 4, value: -2.0 }));
        let e = Rejected::Encoding("rgb8".into()).to_string();
        assert!(e.contains("rgb8") && e.contains("REP 118"), "{e}");
    }

    #[test]
    fn a_frame_carries_the_camera_body_pose_of_its_optical_frame() {
        // A camera 0.6 m up on a base at (2, 1) facing +y: its optical z looks along +y.
        let mut tf = TfBuffer::new(4);
        tf.insert("map", "base_link", 7_000_000_000, &Pose3::planar(2.0, 1.0, 0.0, std::f64::consts::FRAC_PI_2), false).expect("base");
        let mount = crate::frames::optical_from_body_pose(&Pose3::planar(0.0, 0.0, 0.6, 0.0));
        tf.insert("base_link", "cam_optical", 0, &mount, true).expect("mount");
        let world_from_optical = tf.lookup("map", "cam_optical", Some(7_000_000_000), 0).expect("chain");
        let optical_z = crate::frames::rotation(world_from_optical.orientation_xyzw) * nalgebra::Vector3::z();
        assert!((optical_z - nalgebra::Vector3::y()).norm() < 1e-9, "REP 103 / 118: optical z is the camera's forward axis");
        let k = intrinsics(&info(3, 2)).expect("valid");
        let header = msgs::Header { stamp: msgs::Time { sec: 7, nanosec: 0 }, frame_id: "cam_optical".into() };
        let img = image(header.clone(), &k, &[1.0; 6], "32FC1").expect("image");
        let (h, d) = depth_frame(&img, &k, &world_from_optical, 9, "cam_optical").expect("frame");
        assert_eq!((h.header.seq, h.header.stamp_ns, h.header.frame_id.as_str(), d.len()), (9, 7_000_000_000, "cam_optical", 6));
        assert!((h.world_from_camera.yaw() - std::f64::consts::FRAC_PI_2).abs() < 1e-9 && (h.world_from_camera.position_m[2] - 0.6).abs() < 1e-9);
        let mut before_epoch = img;
        before_epoch.header.stamp.sec = -3;
        assert_eq!(depth_frame(&before_epoch, &k, &world_from_optical, 1, "c").map(|_| ()), Err(Rejected::Stamp { sec: -3, nanosec: 0 }));
    }

    #[test]
    fn goals_are_taken_in_the_map_frame_or_transformed_into_it() {
        let mut tf = TfBuffer::new(4);
        tf.insert("map", "odom", 0, &Pose3::planar(10.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2), true).expect("ok");
        let g = |frame: &str, x: f64| msgs::PoseStamped {
            header: msgs::Header { frame_id: frame.into(), ..Default::default() },
            pose: msgs::Pose { position: msgs::Vector3 { x, y: 2.0, z: 0.0 }, ..Default::default() },
        };
        assert_eq!(goal_position(&g("map", 1.0), "map", &tf).expect("map"), [1.0, 2.0]);
        assert_eq!(goal_position(&g("", 1.0), "map", &tf).expect("no frame"), [1.0, 2.0]);
        let p = goal_position(&g("odom", 1.0), "map", &tf).expect("odom");
        assert!((p[0] - 8.0).abs() < 1e-9 && (p[1] - 1.0).abs() < 1e-9, "{p:?}");
        assert!(matches!(goal_position(&g("camera", 1.0), "map", &tf), Err(Rejected::Transform(_))));
        assert!(matches!(goal_position(&g("map", f64::NAN), "map", &tf), Err(Rejected::Pose(_))));
    }

    #[test]
    fn a_chunk_becomes_the_path_its_actions_lead_through() {
        use messages::{ACTION_FORWARD as F, ACTION_TURN_LEFT as L};
        let chunk =
            ActionChunk::new(messages::Header::default(), 1, Pose3::planar(1.0, 1.0, 0.0, 0.0), &[F, L, L, L, F, messages::ACTION_STOP, F]).expect("chunk");
        let poses = plan_poses(&chunk);
        assert_eq!(poses.len(), 6, "start, five actions; nothing after STOP");
        let end = poses[5];
        assert!((end.position_m[0] - 1.25).abs() < 1e-9 && (end.position_m[1] - 1.25).abs() < 1e-9, "{end:?}");
        assert!((end.yaw() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let p = path("map", 5_000_000_001, &poses);
        assert_eq!((p.header.frame_id.as_str(), p.header.stamp.sec, p.poses.len()), ("map", 5, 6));
        assert_eq!(pose3(&p.poses[5].pose), end);
    }
}
