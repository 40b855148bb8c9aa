use super::read::*;
use super::schemas::*;
use super::*;
use messages::{DepthFrameHeader, EpisodeEvent, RobotPose};
use serde_json::Value;
use std::collections::BTreeMap;

/// A logger that dies mid-run (no summary, no footer) leaves every complete chunk readable.
#[test]
fn a_log_cut_short_reads_back_to_its_last_complete_chunk() {
    let path = std::env::temp_dir().join(format!("vnt-log-cut-{}.mcap", std::process::id()));
    let mut log = McapLog::create(&path).expect("create");
    let mut d = DepthFrameHeader::default();
    d.intrinsics.width = 272;
    d.intrinsics.height = 160;
    let px = vec![1.5f32; 272 * 160];
    for t in 0..40 {
        d.header.seq = t;
        log.log("camera/depth", &d, &px, t).expect("log");
    }
    // What a SIGKILL does: nothing more is written, no Drop runs.
    std::mem::forget(log);
    let i = info(&path).expect("a cut file still reads");
    assert!(!i.finished);
    // 1 MiB chunks of ~232 kB messages: all but the open chunk survive.
    let frames = i.channels.iter().find(|c| c.0 == "camera/depth").map_or(0, |c| c.2);
    // Each frame comes with its calibration and transform: what the open chunk held is lost.
    assert!((30..=40).contains(&frames) && i.messages >= 90 && i.messages < 120, "{frames} of 40 frames, {} of 120 messages readable", i.messages);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_damaged_log_is_salvaged_chunk_by_chunk() {
    let dir = std::env::temp_dir().join(format!("vnt-log-salvage-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("tmp");
    let path = dir.join("run.mcap");
    let mut log = McapLog::create(&path).expect("create");
    let mut d = DepthFrameHeader::default();
    (d.intrinsics.width, d.intrinsics.height) = (272, 160);
    let px: Vec<f32> = (0..272 * 160).map(|i| (i % 977) as f32 * 0.01).collect();
    for t in 0..60 {
        d.header.seq = t;
        log.log("camera/depth", &d, &px, t).expect("log");
    }
    log.metadata("run", BTreeMap::from([("stack".to_string(), "demo".to_string())])).expect("metadata");
    log.finish().expect("finish");
    let whole = info(&path).expect("intact");
    let mut bytes = std::fs::read(&path).expect("read");
    // One flipped byte in the middle of the data (inside a chunk), and the file cut short.
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    bytes.truncate(bytes.len() - 300);
    let damaged = dir.join("damaged.mcap");
    std::fs::write(&damaged, &bytes).expect("write");
    let out = dir.join("recovered.mcap");
    let s = recover(&damaged, &out).expect("recover");
    let got = info(&out).expect("the salvaged log reads");
    assert!(got.finished, "the salvaged log is a finished MCAP");
    assert_eq!(got.messages, s.messages, "{s:?}");
    assert!(s.chunks >= 3 && !s.damaged.is_empty(), "{s:?}");
    // Exactly one chunk is lost to the flipped byte: ~1 MiB chunks of ~3 messages a frame.
    let lost = whole.messages - got.messages;
    assert!(lost > 0 && lost <= 20, "{lost} of {} messages lost: {s:?}", whole.messages);
    assert_eq!(s.metadata, 1, "the run metadata (written before the summary) is kept: {s:?}");
    // Every salvaged message is bit for bit the original.
    let orig = std::fs::read(&path).expect("read");
    let want: BTreeMap<(String, u32), Vec<u8>> =
        mcap::MessageStream::new(&orig).expect("stream").map(|m| m.expect("msg")).map(|m| ((m.channel.topic.clone(), m.sequence), m.data.to_vec())).collect();
    let rec = std::fs::read(&out).expect("read");
    for m in mcap::MessageStream::new(&rec).expect("stream") {
        let m = m.expect("msg");
        assert_eq!(want.get(&(m.channel.topic.clone(), m.sequence)), Some(&m.data.to_vec()), "{} #{}", m.channel.topic, m.sequence);
    }
    assert!(recover(&damaged, &out).is_err(), "never writes over a file");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn gaps_in_sequence_numbers_are_counted_and_restarts_are_not() {
    let mut g = GapCounter::default();
    for s in [1, 2, 3, 6, 7, 10, 1, 2, 4] {
        g.see(s);
    }
    assert_eq!(g.missing, 2 + 2 + 1);
}

#[test]
fn episode_events_of_several_publishers_are_not_gaps_but_a_lost_episode_is() {
    use messages::EpisodeEventKind::*;
    let ev = |seq, kind| EpisodeEvent { header: messages::Header { seq, ..Default::default() }, kind, ..Default::default() };
    // The camera's latched ContextReady (seq 0) and a planner verdict (its own numbering)
    // interleave with the controller's events, numbered by goal.
    let mut t = TopicGaps::default();
    for e in [
        ev(0, ContextReady),
        ev(1, Started),
        ev(0, ContextReady),
        ev(1, Finished),
        ev(7, GoalUnreachable),
        ev(2, Started),
        ev(0, ContextReady),
        ev(0, KeyframesSelected),
        ev(0, ContextComplete),
        ev(2, Aborted),
        ev(0, KeyframesSelected),
    ] {
        t.see(&e);
    }
    assert_eq!(t.missing(), 0);
    // Goal 3's two events never arrived.
    t.see(&ev(4, Started));
    assert_eq!(t.missing(), 1);
}

#[test]
fn depth_bodies_written_directly_equal_the_json_values() {
    let mut d = DepthFrameHeader::default();
    d.header.stamp_ns = 12_345_678_901;
    d.header.frame_id = messages::Name32::new("camera_optical");
    d.intrinsics.width = 3;
    d.intrinsics.height = 2;
    let px = [0.5f32, 1.0, 2.25, 0.0, 9.75, 3.0];
    let mut text = String::new();
    d.write_json(&px, &mut text);
    let parsed: Value = serde_json::from_str(&text).expect("valid JSON");
    assert_eq!(parsed, d.to_json(&px));
}

#[test]
fn plans_paths_goals_and_the_map_are_logged_for_foxglove() {
    use messages::*;
    let start = Pose3::planar(1.0, 2.0, 0.0, 0.0);
    let plan = dead_reckon(&start, &[ACTION_FORWARD, ACTION_TURN_LEFT, ACTION_FORWARD, ACTION_STOP, ACTION_FORWARD]);
    assert_eq!(plan.len(), 4, "the plan ends at STOP");
    assert!((plan[3].position_m[0] - (1.25 + 0.25 * (std::f64::consts::PI / 6.0).cos())).abs() < 1e-12);
    assert!((plan[3].yaw() - std::f64::consts::PI / 6.0).abs() < 1e-12);
    let path = std::env::temp_dir().join(format!("vnt-log-fox-{}.mcap", std::process::id()));
    let mut log = McapLog::create(&path).expect("create");
    let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
    log.log_map(&world, 1).expect("map");
    let c = ActionChunk::new(Header::default(), 1, start, &[1, 1, 2, 1]).expect("chunk");
    log.log("planner/actions", &c, &[], 2).expect("log");
    log.log("planner/goal", &Goal { goal_id: 1, position_m: [3.0, 4.0], ..Default::default() }, &[], 3).expect("log");
    // 25 poses along a line, then a jump (a new episode).
    for k in 0..25 {
        let r = RobotPose { world_from_base: Pose3::planar(k as f64 * 0.25, 0.0, 0.0, 0.0), ..Default::default() };
        log.log("robot/pose", &r, &[], 10 + k).expect("log");
    }
    let r = RobotPose { world_from_base: Pose3::planar(40.0, 0.0, 0.0, 0.0), ..Default::default() };
    log.log("robot/pose", &r, &[], 40).expect("log");
    log.metadata("run", [("stack".to_string(), "s".to_string())].into()).expect("metadata");
    log.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let bodies = |topic: &str| -> Vec<Value> {
        mcap::MessageStream::new(&bytes)
            .expect("stream")
            .filter_map(|m| m.ok())
            .filter(|m| m.channel.topic == topic)
            .map(|m| serde_json::from_slice(&m.data).expect("json"))
            .collect()
    };
    let grid = &bodies("map")[0];
    let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
    let cells = base64_decode(grid["data"].as_str().expect("data")).expect("base64");
    assert_eq!(cells.len(), nav.free.data.len());
    assert_eq!(grid["column_count"], nav.free.width);
    let (i, j) = (nav.free.width / 2, nav.free.height / 3);
    assert_eq!(cells[j * nav.free.width + i] == 0, *nav.free.at(i, j));
    assert_eq!(bodies("planner/actions/plan")[0]["poses"].as_array().expect("poses").len(), 5);
    assert_eq!(bodies("planner/goal/pose")[0]["pose"]["position"]["y"], 4.0);
    // Paths after poses 1, 11, 21, then the new episode's first.
    let paths: Vec<usize> = bodies("robot/pose/path").iter().map(|b| b["poses"].as_array().expect("poses").len()).collect();
    assert_eq!(paths, [1, 11, 21, 1]);
    let summary = mcap::read::Summary::read(&bytes).expect("summary").expect("finished");
    assert_eq!(summary.metadata_indexes.len(), 1);
    let _ = std::fs::remove_file(&path);
}

/// A log whose wire frames were damaged is refused with the file, topic and time named.
#[test]
fn a_damaged_wire_frame_names_the_file_topic_and_time() {
    let path = std::env::temp_dir().join(format!("vnt-log-bad-{}.mcap", std::process::id()));
    let mut log = McapLog::create(&path).expect("create");
    let id = log.channel("robot/pose", "foxglove.PoseInFrame", pose_in_frame_schema).expect("channel");
    for (t, body) in [(5u64, r#"{"vnt_wire":"Zm9v!"}"#), (6, r#"{"vnt_wire":"Zm9vYmFy"}"#)] {
        let header = mcap::records::MessageHeader { channel_id: id, sequence: 0, log_time: t, publish_time: t };
        log.writer.write_to_known_channel(&header, body.as_bytes()).expect("write");
    }
    log.finish().expect("finish");
    let e = for_each_recorded(&path, |_| Ok(true)).expect_err("bad base64").to_string();
    assert!(e.contains(&path.display().to_string()) && e.contains("topic robot/pose at log time 5 ns") && e.contains("vnt_wire"), "{e}");
    let _ = std::fs::remove_file(&path);
}

#[test]
fn base64_matches_rfc4648_vectors() {
    for (i, o) in [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foob", "Zm9vYg=="), ("fooba", "Zm9vYmE="), ("foobar", "Zm9vYmFy")] {
        assert_eq!(base64(i.as_bytes()), o);
        assert_eq!(base64_decode(o).expect("decodes"), i.as_bytes());
    }
    let all: Vec<u8> = (0..=255).collect();
    assert_eq!(base64_decode(&base64(&all)).expect("decodes"), all);
    assert!(base64_decode("Zm9").expect_err("short").contains("4-character"));
    assert!(base64_decode("Zm9v!A==").expect_err("bad char").contains("'!' at 4"));
    assert!(base64_decode("Zg==Zm9v").expect_err("padding").contains("padding"));
}

/// Every field of every message type comes back from the log bit for bit.
#[test]
fn every_message_type_reads_back_from_the_log_bit_for_bit() {
    use messages::*;
    let path = std::env::temp_dir().join(format!("vnt-log-lossless-{}.mcap", std::process::id()));
    let mut log = McapLog::create(&path).expect("create");
    let h = |seq| Header { seq, stamp_ns: 1_797_000_000_123_456_789 + seq, frame_id: Name32::new("camera_optical") };
    let pose = Pose3::planar(12.311923027038574, -10.996313095092773, 0.6, 2.813_171_f64.sqrt());
    let d = DepthFrameHeader {
        header: h(3),
        intrinsics: CameraIntrinsics { width: 3, height: 1, fx: 95.228225196, fy: 95.2282, cx: 1.5, cy: 0.5 },
        world_from_camera: pose,
    };
    let px = [0.1f32, f32::NAN, 7.3];
    log.log("camera/depth", &d, &px, 1).expect("log");
    let r = RobotPose { header: h(4), world_from_base: pose, command_stamp_ns: 987_654_321_987 };
    log.log("robot/pose", &r, &[], 2).expect("log");
    let g = Goal { header: h(5), goal_id: 77, position_m: [1.0 / 3.0, -2.0f64.sqrt()] };
    log.log("planner/goal", &g, &[], 3).expect("log");
    let c = ActionChunk::new(h(6), 77, pose, &[1, 1, 2, 3, 0]).expect("chunk");
    log.log("planner/actions", &c, &[], 4).expect("log");
    let e = KeyframeEmbeddingHeader { header: h(7), frame_seq: 41, world_from_camera: pose, tokens: 2, dim: 2, encoder: Name32::new("patch-cnn-v1") };
    log.log("perception/embeddings", &e, &[0.25, -1e-30, 3.5, 1.0 / 7.0], 5).expect("log");
    let ev = EpisodeEvent {
        header: h(8),
        goal_id: 77,
        kind: EpisodeEventKind::Finished,
        success: true,
        steps: 88,
        spl: 0.912345678901,
        path_length_m: 9.87,
        geodesic_m: 8.1,
    };
    log.log("controller/episodes", &ev, &[], 6).expect("log");
    log.finish().expect("finish");
    let mut back = vec![];
    let derived = for_each_recorded(&path, |r| {
        back.push(r);
        Ok(true)
    })
    .expect("read");
    assert_eq!(derived, 6, "calibration, two transforms, a path, a goal pose and a plan carry no wire frame");
    assert_eq!(back.iter().map(|r| r.type_name).collect::<Vec<_>>(), ["DepthFrame", "RobotPose", "Goal", "ActionChunk", "KeyframeEmbedding", "EpisodeEvent"]);
    let (d2, px2) = decode::<DepthFrameHeader>(&back[0].wire).expect("depth");
    assert_eq!(d2, d);
    assert_eq!(px2.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), px.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    assert_eq!(decode::<RobotPose>(&back[1].wire).expect("pose").0, r);
    assert_eq!(decode::<Goal>(&back[2].wire).expect("goal").0, g);
    assert_eq!(decode::<ActionChunk>(&back[3].wire).expect("chunk").0, c);
    let (e2, tokens) = decode::<KeyframeEmbeddingHeader>(&back[4].wire).expect("embedding");
    assert_eq!((e2, tokens), (e, vec![0.25, -1e-30, 3.5, 1.0 / 7.0]));
    assert_eq!(decode::<EpisodeEvent>(&back[5].wire).expect("event").0, ev);
    assert_eq!(back[4].topic, "perception/embeddings");
    // The MCAP sequence is the message's own.
    let bytes = std::fs::read(&path).expect("read");
    let seqs: Vec<u32> = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .filter_map(|m| m.ok())
        .filter(|m| serde_json::from_slice::<Value>(&m.data).is_ok_and(|v| v.get("vnt_wire").is_some()))
        .map(|m| m.sequence)
        .collect();
    assert_eq!(seqs, [3, 4, 5, 6, 7, 8]);
    let _ = std::fs::remove_file(&path);
}

/// A depth pixel, projected with the logged calibration (ROS's pixel convention) and the
/// logged transform, lands on the point the simulator's camera saw.
#[test]
fn a_logged_depth_pixel_projects_to_the_point_the_simulator_saw() {
    let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
    let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
    let comp = nav.largest_component().expect("a component");
    let (x, y) = sim::episodes::random_free_point(&nav, comp, &mut sim::rng::Rng::new(3)).expect("free point");
    let start = sim::Pose2::new(x, y, 2.1);
    let mut cam = crate::sim_camera::SimCamera::new(world.clone(), start, sim::camera::CameraConfig::default(), 0, false);
    let o = cam.observe(&transport::Clock::sim(5));
    let path = std::env::temp_dir().join(format!("vnt-log-proj-{}.mcap", std::process::id()));
    let mut log = McapLog::create(&path).expect("create");
    log.log("camera/depth", &o.depth, &o.pixels_m, 5).expect("log");
    log.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let body = |topic: &str| -> Value {
        let m = mcap::MessageStream::new(&bytes).expect("stream").filter_map(|m| m.ok()).find(|m| m.channel.topic == topic).expect(topic);
        serde_json::from_slice(&m.data).expect("json")
    };
    let (img, cal, tf) = (body("camera/depth"), body("camera/depth/calibration"), body("tf"));
    assert_eq!(cal["frame_id"], img["frame_id"]);
    assert_eq!(tf["transforms"][0]["child_frame_id"], img["frame_id"]);
    assert_eq!(tf["transforms"][0]["parent_frame_id"], "map");
    let depth = base64_decode(img["data"].as_str().expect("data")).expect("base64");
    let (w, h) = (img["width"].as_u64().expect("w") as usize, img["height"].as_u64().expect("h") as usize);
    let k: Vec<f64> = cal["K"].as_array().expect("K").iter().map(|v| v.as_f64().expect("num")).collect();
    let t = &tf["transforms"][0];
    let tr = [t["translation"]["x"].as_f64().expect("x"), t["translation"]["y"].as_f64().expect("y"), t["translation"]["z"].as_f64().expect("z")];
    let q = [
        t["rotation"]["x"].as_f64().expect("x"),
        t["rotation"]["y"].as_f64().expect("y"),
        t["rotation"]["z"].as_f64().expect("z"),
        t["rotation"]["w"].as_f64().expect("w"),
    ];
    let rotate = |v: [f64; 3]| {
        let p = crate::frames::rotation(q) * nalgebra::Vector3::new(v[0], v[1], v[2]);
        [p[0], p[1], p[2]]
    };
    let intr = sim::camera::CameraConfig::default().intrinsics;
    let mut checked = 0;
    for (u, v) in [(w / 2, h - 1), (w / 2, h / 2), (10, h / 2), (w - 10, h / 3), (w / 3, h - 5)] {
        let i = (v * w + u) * 4;
        let d = f32::from_le_bytes([depth[i], depth[i + 1], depth[i + 2], depth[i + 3]]) as f64;
        if d <= 0.0 {
            continue;
        }
        // The consumer's projection: ROS pinhole, pixel centres at integers.
        let p_opt = [(u as f64 - k[2]) / k[0] * d, (v as f64 - k[5]) / k[4] * d, d];
        let r = rotate(p_opt);
        let got = [tr[0] + r[0], tr[1] + r[1], tr[2] + r[2]];
        // The simulator's geometry: the ray of pixel centre (u + 0.5, v + 0.5) from the
        // camera at (x, y, mount height), heading 2.1.
        let (xc, yc) = intr.ray(u as f64 + 0.5, v as f64 + 0.5);
        let (c, s) = (start.heading.cos(), start.heading.sin());
        let want = [x + d * (c + xc * s), y + d * (s - xc * c), 0.6 - d * yc];
        for a in 0..3 {
            assert!((got[a] - want[a]).abs() < 1e-6, "pixel ({u}, {v}) at {d} m: projected {got:?}, simulator {want:?}");
        }
        assert!(got[2] > -1e-6, "pixel ({u}, {v}) projects under the floor: {got:?}");
        checked += 1;
    }
    assert!(checked >= 3, "too few valid pixels");
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_log_reads_back_with_its_schemas_and_counts() {
    let path = std::env::temp_dir().join(format!("vnt-log-{}.mcap", std::process::id()));
    let mut log = McapLog::create(&path).expect("create");
    let pose = RobotPose { world_from_base: messages::Pose3::planar(1.0, 2.0, 0.0, 0.5), ..Default::default() };
    for t in 0..3 {
        log.log("robot/pose", &pose, &[], 10 + t).expect("log");
    }
    let mut d = DepthFrameHeader::default();
    d.intrinsics.width = 2;
    d.intrinsics.height = 1;
    log.log("camera/depth", &d, &[1.0, 2.0], 20).expect("log");
    log.finish().expect("finish");
    let i = info(&path).expect("info");
    assert!(i.finished);
    // Each pose with its transform (and the path, once: the robot stood still), the frame
    // with its calibration and transform.
    assert_eq!(i.messages, 10);
    assert!(i.channels.contains(&("robot/pose/path".into(), "foxglove.PosesInFrame".into(), 1)));
    assert_eq!((i.start_ns, i.end_ns), (10, 20));
    assert!(i.channels.contains(&("tf".into(), "foxglove.FrameTransforms".into(), 4)));
    assert!(i.channels.contains(&("camera/depth/calibration".into(), "foxglove.CameraCalibration".into(), 1)));
    assert!(i.channels.contains(&("robot/pose".into(), "foxglove.PoseInFrame".into(), 3)));
    assert!(i.channels.contains(&("camera/depth".into(), "foxglove.RawImage".into(), 1)));
    // The depth body decodes to the metres written.
    let bytes = std::fs::read(&path).expect("read");
    let m = mcap::MessageStream::new(&bytes).expect("stream").filter_map(|m| m.ok()).find(|m| m.channel.topic == "camera/depth").expect("depth");
    let v: Value = serde_json::from_slice(&m.data).expect("json");
    assert_eq!(v["encoding"], "32FC1");
    assert_eq!(v["data"], base64(&[1.0f32.to_le_bytes(), 2.0f32.to_le_bytes()].concat()));
    let _ = std::fs::remove_file(&path);
}
