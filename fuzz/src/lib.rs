//! `fuzz`: every parser that takes input from outside the process, as a fuzz target, and a
//! mutational fuzzer to run them (`vnt fuzz TARGET --seconds N`).
//!
//! Targets: the launch manifest, the zenoh-side wire decoders of every message type, the
//! map_server loader (YAML + PGM), the TUM RGB-D loader (`depth.txt`, `groundtruth.txt`,
//! 16-bit PNG), the zenoh recovery layer's tags, heartbeats and replies, and MCAP logs (as
//! `log info`, `play` and `log recover` read them), the planner's context file, the state files
//! a restarted camera and controller resume from, and burnpack weights files. A target
//! returns `Ok` or a clean error; a panic is a finding.
//!
//! Two fuzzers run them. Coverage-guided: libFuzzer through cargo-fuzz on nightly
//! (`fuzz/libfuzzer`, one line per target). Quick and stable: `vnt fuzz`, our own mutator
//! (seeds from real inputs, byte and token mutations with a per-target dictionary, and the
//! kind of each rejection as its novelty signal). `fuzz/corpus/<target>/` (libFuzzer's
//! corpus) and `fuzz/regressions/<target>/` (inputs that once crashed a target) are
//! replayed by the tests on the stable build.

use std::collections::HashSet;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::time::{Duration, Instant};

pub struct Target {
    pub name: &'static str,
    pub run: fn(&[u8]) -> Result<(), String>,
    pub seeds: fn() -> Vec<Vec<u8>>,
    /// Tokens worth inserting (syntax of the format, edge-case numbers).
    pub dict: &'static [&'static [u8]],
}

/// Splits a two-file input at the first `\0\0` (the second part may be empty).
fn two_parts(data: &[u8]) -> (&[u8], &[u8]) {
    match data.windows(2).position(|w| w == b"\0\0") {
        Some(i) => (&data[..i], &data[i + 2..]),
        None => (data, &[]),
    }
}

fn manifest(data: &[u8]) -> Result<(), String> {
    let text = String::from_utf8_lossy(data);
    // Every binary "exists": the fuzzer should reach the graph checks.
    let resolve = |cmd: &str, _: &Path| Some(std::path::PathBuf::from(format!("/bin/{cmd}")));
    launch::parse(&text, "fuzz.toml", Path::new("."), &resolve).map(|_| ()).map_err(|e| e.to_string())
}

fn wire(data: &[u8]) -> Result<(), String> {
    use messages::codec::decode;
    use messages::*;
    // The bridge decodes whatever arrives under a topic's key as that topic's type: try
    // every type on every input.
    let mut errs = vec![];
    macro_rules! try_type {
        ($t:ty) => {
            if let Err(e) = decode::<$t>(data) {
                errs.push(e.to_string());
            }
        };
    }
    try_type!(DepthFrameHeader);
    try_type!(RobotPose);
    try_type!(Goal);
    try_type!(ActionChunk);
    try_type!(KeyframeEmbeddingHeader);
    try_type!(EpisodeEvent);
    try_type!(LogLine);
    try_type!(ActionLabel);
    if errs.len() == 8 {
        // All failed: report the first (the kind drives novelty).
        Err(errs.swap_remove(0))
    } else {
        Ok(())
    }
}

fn map_server(data: &[u8]) -> Result<(), String> {
    let (yaml, pgm) = two_parts(data);
    let meta = sim::mapserver::parse_meta(&String::from_utf8_lossy(yaml), Path::new("fuzz.yaml")).map_err(|e| e.to_string())?;
    let img = sim::mapserver::parse_pgm(pgm)?;
    sim::mapserver::classify(&meta, &img);
    Ok(())
}

fn tum(data: &[u8]) -> Result<(), String> {
    let (depth, gt) = two_parts(data);
    nodes::tum::parse_sequence(Path::new("fuzz"), &String::from_utf8_lossy(depth), &String::from_utf8_lossy(gt)).map(|_| ()).map_err(|e| e.to_string())
}

fn tum_png(data: &[u8]) -> Result<(), String> {
    nodes::tum::decode_depth_png(Path::new("fuzz.png"), data).map(|_| ()).map_err(|e| e.to_string())
}

fn seeds_manifest() -> Vec<Vec<u8>> {
    let root = Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("../launch");
    let mut v: Vec<Vec<u8>> = ["sim_nav.toml", "replay.toml"].iter().filter_map(|f| std::fs::read(root.join(f)).ok()).collect();
    v.push(b"[stack]\nname = \"s\"\n\n[[node]]\nname = \"a\"\ncmd = \"x\"\npublishes = [\"camera/depth\"]\n\n[[node]]\nname = \"b\"\ncmd = \"y\"\nsubscribes = [\"camera/depth\"]\nafter = [\"a\"]\n".to_vec());
    v
}

fn seeds_wire() -> Vec<Vec<u8>> {
    use messages::codec::encode;
    use messages::*;
    let h = Header { seq: 7, stamp_ns: 123, frame_id: Name32::new("camera_optical") };
    let d = DepthFrameHeader {
        header: h,
        intrinsics: CameraIntrinsics { width: 4, height: 2, fx: 2.0, fy: 2.0, cx: 2.0, cy: 1.0 },
        world_from_camera: Pose3::planar(1.0, 2.0, 0.6, 0.5),
    };
    let mut v = vec![encode(&d, &[1.0, 2.0, 0.0, f32::NAN, 3.0, f32::INFINITY, 4.0, 5.0])];
    v.push(encode(&RobotPose { header: h, world_from_base: Pose3::planar(0.5, -1.0, 0.0, 2.0), command_stamp_ns: 41 }, &[]));
    v.push(encode(&Goal { header: h, goal_id: 9, position_m: [3.0, -4.0] }, &[]));
    if let Ok(c) = ActionChunk::new(h, 3, Pose3::planar(0.0, 0.0, 0.0, 1.0), &[1, 1, 2, 0]) {
        v.push(encode(&c, &[]));
    }
    v.push(encode(&KeyframeEmbeddingHeader { header: h, tokens: 2, dim: 3, encoder: Name32::new("patch-cnn-v1"), ..Default::default() }, &[1.0; 6]));
    v.push(encode(&EpisodeEvent { kind: EpisodeEventKind::Finished, success: true, spl: 0.9, ..Default::default() }, &[]));
    v.push(encode(&LogLine::new(h, "planner", LOG_WARNING, "planner: goal 3 rejected"), &[]));
    let mut label = ActionLabel { header: h, goal_id: 3, request_seq: 5, goal_m: [3.0, -4.0], len: 2, teacher: Name32::new("geodesic"), ..Default::default() };
    label.actions[..2].copy_from_slice(&[1, 2]);
    v.push(encode(&label, &[]));
    v
}

fn seeds_map() -> Vec<Vec<u8>> {
    let mut v = vec![];
    let yaml = b"image: map.pgm\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n".to_vec();
    let mut p5 = b"P5\n# small\n8 4\n255\n".to_vec();
    p5.extend((0..32u8).map(|i| if i % 5 == 0 { 0 } else { 254 }));
    let p2 = b"P2\n3 2\n15\n0 15 7\n15 15 0\n".to_vec();
    for img in [p5, p2] {
        let mut s = yaml.clone();
        s.extend_from_slice(b"\0\0");
        s.extend(img);
        v.push(s);
    }
    // The real maps' YAML (their PGMs are megabytes: the small images above stand in).
    let maps = Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("../../shared/maps");
    if let Ok(rd) = std::fs::read_dir(&maps) {
        for e in rd.flatten() {
            if let Some(y) = e.path().read_dir().ok().into_iter().flatten().flatten().map(|f| f.path()).find(|p| p.extension().is_some_and(|x| x == "yaml")) {
                if let Ok(mut s) = std::fs::read(&y) {
                    s.extend_from_slice(b"\0\0P2\n2 2\n255\n0 255\n255 0\n");
                    v.push(s);
                }
            }
        }
    }
    v
}

fn seeds_tum() -> Vec<Vec<u8>> {
    let depth = "# depth maps\n# timestamp filename\n1305031102.160407 depth/1305031102.160407.png\n1305031102.194330 depth/1305031102.194330.png\n";
    let gt = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n1305031102.1605 1.3563 0.6305 1.6380 0.6132 0.5962 -0.3311 -0.3986\n1305031102.1942 1.3543 0.6306 1.6360 0.6129 0.5966 -0.3316 -0.3980\n";
    vec![format!("{depth}\0\0{gt}").into_bytes()]
}

fn recovery(data: &[u8]) -> Result<(), String> {
    transport::fuzzing::recovery_script(data)
}

fn seeds_recovery() -> Vec<Vec<u8>> {
    let tag = |op: u8, source: u64, seq: u64| {
        let mut b = vec![op];
        b.extend_from_slice(b"VNTs");
        b.extend_from_slice(&source.to_le_bytes());
        b.extend_from_slice(&seq.to_le_bytes());
        b
    };
    // In order; a gap then its recovery; a heartbeat ahead; a hostile u64::MAX.
    vec![
        [tag(0, 7, 1), tag(0, 7, 2), tag(0, 7, 3)].concat(),
        [tag(0, 7, 1), tag(0, 7, 4), tag(2, 0, 0), tag(0, 7, 5)].concat(),
        [tag(0, 9, 1), tag(1, 9, 3), tag(5, 0, 0)].concat(),
        [tag(0, 9, 1), tag(0, 9, u64::MAX), tag(1, 9, u64::MAX), tag(0, 9, 2)].concat(),
    ]
}

/// A log's bytes, read as `vnt log info`, `vnt play` and `vnt log recover` read a file.
fn mcap(data: &[u8]) -> Result<(), String> {
    let dir = std::env::temp_dir().join(format!("vnt-fuzz-mcap-{}-{:?}", std::process::id(), std::thread::current().id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("tmp: {e}"))?;
    let (input, out) = (dir.join("in.mcap"), dir.join("out.mcap"));
    std::fs::write(&input, data).map_err(|e| format!("tmp: {e}"))?;
    let _ = std::fs::remove_file(&out);
    // The outcome's kind, without the temporary path, is the stable fuzzer's novelty signal.
    let msg = |e: nodes::logger::LogError| match e {
        nodes::logger::LogError::File { msg, .. } => msg,
        other => other.to_string(),
    };
    let read = nodes::logger::info(&input).map_err(msg);
    let _ = nodes::logger::for_each_recorded(&input, |_| Ok(true));
    // Whatever recover salvages is itself a finished log holding what it counted.
    let salvage = nodes::logger::recover(&input, &out);
    if let Ok(s) = &salvage {
        let i = nodes::logger::info(&out).unwrap_or_else(|e| panic!("the salvaged log does not read: {e}"));
        assert!(i.finished && i.messages == s.messages, "salvage {s:?} reads back as {i:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    match (read, salvage) {
        (Err(e), _) => Err(e),
        (Ok(_), Err(e)) => Err(format!("recover: {}", msg(e))),
        (Ok(i), Ok(_)) if !i.finished => Err("a log cut short".into()),
        (Ok(_), Ok(s)) if !s.damaged.is_empty() => Err("a finished log with damaged ranges".into()),
        (Ok(_), Ok(_)) => Ok(()),
    }
}

fn seeds_mcap() -> Vec<Vec<u8>> {
    let mut c = std::io::Cursor::new(Vec::new());
    if let Ok(mut log) = nodes::logger::McapLog::new(&mut c) {
        let mut d = messages::DepthFrameHeader::default();
        (d.intrinsics.width, d.intrinsics.height) = (4, 3);
        for t in 0..3 {
            d.header.seq = t;
            let _ = log.log("camera/depth", &d, &[1.0; 12], t);
            let _ = log.log("planner/goal", &messages::Goal { goal_id: t, ..Default::default() }, &[], t);
        }
        let _ = log.metadata("run", [("stack".to_string(), "fuzz".to_string())].into());
        let _ = log.finish();
    }
    vec![c.into_inner()]
}

/// A planner context file (`--context-file`), for a planner of 4 tokens x 8 features.
fn context(data: &[u8]) -> Result<(), String> {
    nodes::planner_node::parse_context(data, 4, 8).map(|_| ())
}

fn seeds_context() -> Vec<Vec<u8>> {
    let file = |n: u64, end: u64| {
        let mut b = nodes::planner_node::CONTEXT_MAGIC.to_vec();
        b.extend_from_slice(&4u32.to_le_bytes());
        b.extend_from_slice(&8u32.to_le_bytes());
        b.extend_from_slice(&n.to_le_bytes());
        b.extend_from_slice(&end.to_le_bytes());
        for i in 0..n {
            b.extend_from_slice(&(i + 1).to_le_bytes());
            (0..3 + 32).for_each(|k| b.extend_from_slice(&(k as f32 * 0.5).to_le_bytes()));
        }
        b
    };
    vec![file(0, u64::MAX), file(2, 7), file(3, u64::MAX)]
}

/// A world small enough to render in a fuzzer's time, and a camera in it, made once.
fn state_camera() -> &'static std::sync::Mutex<nodes::sim_camera::SimCamera> {
    static CAM: std::sync::OnceLock<std::sync::Mutex<nodes::sim_camera::SimCamera>> = std::sync::OnceLock::new();
    CAM.get_or_init(|| {
        // A 2 m x 1.5 m room with walls round it, at 0.1 m cells.
        let mut g = sim::grid::Grid::new(20, 15, 0.1, [0.0, 0.0], 0.0f32);
        for j in 0..15 {
            for i in 0..20 {
                if i == 0 || j == 0 || i == 19 || j == 14 {
                    *g.at_mut(i, j) = 2.5;
                }
            }
        }
        let world = sim::World { name: "fuzz".into(), height_m: g, ceiling_m: 2.5 };
        let cam = nodes::sim_camera::SimCamera::new(world, sim::Pose2::new(0.5, 0.5, 0.0), sim::CameraConfig::default(), 0, false);
        std::sync::Mutex::new(cam)
    })
}

/// The node state files a restarted node resumes from: a camera's `--state-file` before
/// `\0\0`, a controller's `--results` after it. Whatever the camera state parses to must be
/// a state the camera can render from; whatever results parse to must make a table.
fn state(data: &[u8]) -> Result<(), String> {
    let (camera, results) = two_parts(data);
    let mut cam = state_camera().lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let s = nodes::sim_camera::RobotState::parse(camera, &cam, 3);
    if let Ok(s) = &s {
        s.apply(&mut cam);
        let o = cam.observe(&transport::Clock::Wall);
        assert_eq!(o.depth.header.seq, s.seq + 1, "a resumed camera numbers its next frame after the state's");
    }
    let r = nodes::controller::parse_results(results, &["fuzz-0", "fuzz-1", "fuzz-2"]);
    if let Ok(((results, _), _)) = &r {
        for g in sim::episodes::table(results) {
            assert!(g.episodes == 0 || ((0.0..=100.0).contains(&g.sr) && (0.0..=100.0).contains(&g.spl)), "{g:?} from a resumed results file");
        }
    }
    match (s, r) {
        (Err(e), _) => Err(format!("camera: {e}")),
        (_, Err(e)) => Err(format!("results: {e}")),
        _ => Ok(()),
    }
}

fn seeds_state() -> Vec<Vec<u8>> {
    let state = |x: f64, seq: u64| format!(r#"{{"world":"fuzz","pose":[{x},0.3,1.5],"seq":{seq},"playback_frames":3,"command_stamp_ns":12}}"#);
    let results = r#"{"table":[],"episodes":[{"id":"fuzz-0","success":true,"spl":0.8,"path_length_m":3.5,"steps":20,"final_geodesic_m":0.1,"called_stop":true,"geodesic_m":2.8,"kappa":1.1}],"paths":[[[0.25,0.25,0.0],[0.5,0.25,0.0]]],"bag":0}"#;
    vec![format!("{}\0\0{results}", state(0.3, 40)).into_bytes(), format!("{}\0\0{{\"episodes\":[],\"paths\":[]}}", state(0.45, 0)).into_bytes()]
}

/// A burnpack weights file (`.bpk`) as the planner and encoder load it: every tensor's
/// bytes must be what its dtype and shape say, which the module that takes them relies on.
fn weights(data: &[u8]) -> Result<(), String> {
    let reader = burn_pack::Reader::from_bytes(burn_pack::Bytes::from_bytes_vec(data.to_vec())).map_err(|e| e.to_string())?;
    for t in reader.into_tensors().map_err(|e| e.to_string())? {
        let (name, dtype, shape, _, bytes) = t.into_parts().map_err(|e| e.to_string())?;
        // Quantized tensors pack values and scales: their length is no product.
        if matches!(dtype, burn_pack::DType::QFloat(_)) {
            continue;
        }
        // burn-pack checks this as it reads; a file that passes it unchecked is a finding.
        let want = shape.iter().try_fold(dtype.size(), |n, &d| n.checked_mul(d));
        assert_eq!(want, Some(bytes.len()), "tensor {name}: {} bytes for {dtype:?} x {shape:?} passed burn-pack's reader", bytes.len());
    }
    Ok(())
}

fn seeds_weights() -> Vec<Vec<u8>> {
    let t = |name: &str, shape: Vec<usize>| {
        let n: usize = shape.iter().product();
        let bytes: Vec<u8> = (0..n).flat_map(|i| (i as f32 * 0.25).to_le_bytes()).collect();
        burn_pack::Tensor::new(name.to_string(), burn_pack::DType::F32, burn_pack::Shape::from(shape), Some(7), burn_pack::Bytes::from_bytes_vec(bytes))
    };
    let small = burn_pack::Writer::new(vec![t("layer.weight", vec![3, 4]), t("layer.bias", vec![4])]).into_bytes().map(|b| b.to_vec());
    let mut v: Vec<Vec<u8>> = small.into_iter().collect();
    // The shipped encoder (the planner's weights are megabytes: the encoder stands in).
    let root = Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("../models/weights");
    v.extend(std::fs::read(root.join("encoder-patch-cnn-v1.bpk")).ok().filter(|b| b.len() < 1 << 20));
    v
}

fn seeds_png() -> Vec<Vec<u8>> {
    let dir = std::env::temp_dir().join(format!("vnt-fuzz-png-{}", std::process::id()));
    let frames = vec![(0.0, messages::Pose3::planar(0.0, 0.0, 0.6, 0.0), 8u32, 6u32, (0..48).map(|i| 0.5 + i as f32 * 0.1).collect::<Vec<f32>>())];
    let mut v = vec![];
    if nodes::tum::write_sequence(&dir, &frames).is_ok() {
        if let Ok(rd) = std::fs::read_dir(dir.join("depth")) {
            v.extend(rd.flatten().filter_map(|e| std::fs::read(e.path()).ok()));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    v
}

pub fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "manifest",
            run: manifest,
            seeds: seeds_manifest,
            dict: &[
                b"[stack]",
                b"[[node]]",
                b"name = ",
                b"cmd = ",
                b"after = [\"",
                b"publishes = [\"",
                b"subscribes = [\"",
                b"remap",
                b":Goal",
                b"\"",
                b"\n",
                b"=",
                b"]",
                b"[",
                b"1e309",
                b"-1",
                b"nan",
                b"inf",
                b"restart = \"always\"",
                b"watchdog_s = ",
                b"external = [\"",
            ],
        },
        Target {
            name: "wire",
            run: wire,
            seeds: seeds_wire,
            dict: &[b"\xff\xff\xff\xff", b"\x00\x00\x00\x00", b"\x00\x00\xc0\x7f", b"\x00\x00\x80\x7f", b"\x00\x00\x80\xff", b"\xff\xff\xff\x7f"],
        },
        Target {
            name: "map_server",
            run: map_server,
            seeds: seeds_map,
            dict: &[
                b"resolution: ",
                b"origin: [",
                b"negate: 1",
                b"mode: scale",
                b"mode: raw",
                b"occupied_thresh: ",
                b"free_thresh: ",
                b"P5\n",
                b"P2\n",
                b"65535",
                b"0",
                b"-0.0",
                b"nan",
                b".inf",
                b"99999999",
                b"\0\0",
            ],
        },
        Target {
            name: "tum",
            run: tum,
            seeds: seeds_tum,
            dict: &[b" ", b"\n", b"nan", b"inf", b"-inf", b"1e308", b"0 0 0 0", b"#", b"\0\0", b"../../../etc/passwd"],
        },
        Target { name: "tum_png", run: tum_png, seeds: seeds_png, dict: &[b"IHDR", b"IDAT", b"IEND", b"\xff\xff\xff\xff", b"\x00\x00\x00\x00"] },
        Target {
            name: "recovery",
            run: recovery,
            seeds: seeds_recovery,
            dict: &[b"VNTs", b"\xff\xff\xff\xff\xff\xff\xff\xff", b"\x00\x00\x01\x00\x00\x00\x00\x00"],
        },
        Target {
            name: "context",
            run: context,
            seeds: seeds_context,
            dict: &[b"VNTCTX\x00\x01", b"\xff\xff\xff\xff\xff\xff\xff\xff", b"\x00\x00\xc0\x7f", b"\x04\x00\x00\x00"],
        },
        Target {
            name: "state",
            run: state,
            seeds: seeds_state,
            dict: &[
                b"\"world\":",
                b"\"pose\":[",
                b"\"seq\":",
                b"18446744073709551615",
                b"4611686018427387904",
                b"1e308",
                b"-0.0",
                b"\0\0",
                b"\"spl\":",
                b"\"steps\":",
            ],
        },
        Target {
            name: "weights",
            run: weights,
            seeds: seeds_weights,
            dict: &[b"BURN", b"\xff\xff\xff\xff", b"\x00\x00\x00\x00", b"shape", b"dtype", b"data_offsets", b"F32"],
        },
        Target {
            name: "mcap",
            run: mcap,
            seeds: seeds_mcap,
            dict: &[b"\x89MCAP0\r\n", b"\x06", b"\x05", b"\x0c", b"lz4", b"\xff\xff\xff\xff\xff\xff\xff\xff"],
        },
    ]
}

pub fn target(name: &str) -> Option<Target> {
    targets().into_iter().find(|t| t.name == name)
}

/// Runs target `name` on `data` for a libFuzzer harness (`fuzz/libfuzzer`): a clean error is
/// an ordinary outcome, a panic the finding.
pub fn run_target(name: &str, data: &[u8]) {
    static RUNS: std::sync::OnceLock<Vec<Target>> = std::sync::OnceLock::new();
    let t = RUNS.get_or_init(targets).iter().find(|t| t.name == name).unwrap_or_else(|| panic!("no fuzz target {name}"));
    let _ = (t.run)(data);
}

/// xorshift64*: reproducible runs from a seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const INTERESTING: &[u8] = &[0, 1, 0x7f, 0x80, 0xff, b'0', b'9', b'-', b'.', b'e', b' ', b'\n', b'"', b'#', b'[', b']'];

fn mutate(rng: &mut Rng, input: &[u8], corpus: &[Vec<u8>], dict: &[&[u8]]) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = v.len();
        match rng.below(9) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = INTERESTING[rng.below(INTERESTING.len())];
            }
            2 => {
                let i = rng.below(n + 1);
                let k = 1 + rng.below(8);
                let bytes: Vec<u8> = (0..k).map(|_| rng.next() as u8).collect();
                v.splice(i..i, bytes);
            }
            3 if n > 0 => {
                let i = rng.below(n);
                let k = 1 + rng.below((n - i).min(64));
                v.drain(i..i + k);
            }
            4 if n > 0 => {
                let i = rng.below(n);
                let k = 1 + rng.below((n - i).min(64));
                let piece = v[i..i + k].to_vec();
                let j = rng.below(n + 1);
                v.splice(j..j, piece);
            }
            5 if !corpus.is_empty() => {
                let other = &corpus[rng.below(corpus.len())];
                if !other.is_empty() {
                    let a = rng.below(other.len());
                    let b = a + rng.below(other.len() - a + 1);
                    let at = rng.below(n + 1);
                    v.truncate(at);
                    v.extend_from_slice(&other[a..b]);
                }
            }
            6 if !dict.is_empty() => {
                let t = dict[rng.below(dict.len())];
                let i = rng.below(n + 1);
                v.splice(i..i, t.iter().copied());
            }
            7 if n > 0 => v.truncate(rng.below(n)),
            _ if n > 3 => {
                // Overwrite a little-endian word: sizes and counts in binary formats.
                let i = rng.below(n - 3);
                let w = [0u32, 1, u32::MAX, 0x7fff_ffff, 0x8000_0000, 65535, 1 << 20][rng.below(7)];
                v[i..i + 4].copy_from_slice(&w.to_le_bytes());
            }
            _ => {}
        }
    }
    v.truncate(1 << 20);
    v
}

/// The "kind" of a rejection: its message up to the first quote or number (where inputs
/// get echoed), without the leading file name, so that echoing the input does not make
/// every input new.
pub fn kind(msg: &str) -> String {
    let body = msg.strip_prefix("fuzz").map_or(msg, |m| m.split_once(": ").map_or(m, |(_, rest)| rest));
    let cut = body.find(|c: char| c == '"' || c == '`' || c == '\'' || c.is_ascii_digit()).unwrap_or(body.len());
    body[..cut].split_whitespace().take(6).collect::<Vec<_>>().join(" ")
}

#[derive(Debug, Default)]
pub struct Report {
    pub target: String,
    pub execs: u64,
    pub corpus: usize,
    pub kinds: usize,
    pub accepted: u64,
    pub seconds: f64,
    pub slowest_ms: f64,
    /// The first error kinds seen (what the target rejects, for the report).
    pub sample_kinds: Vec<String>,
    /// Inputs that panicked, with the panic message.
    pub crashes: Vec<(Vec<u8>, String)>,
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned()).unwrap_or_else(|| "panic".into())
}

/// Runs one input; `Err` carries the panic message.
pub fn run_one(t: &Target, input: &[u8]) -> Result<Result<(), String>, String> {
    catch_unwind(AssertUnwindSafe(|| (t.run)(input))).map_err(|p| panic_message(p.as_ref()))
}

/// Fuzzes `t` until `budget` passes or `max_execs` inputs ran. Panics are caught, kept in
/// the report (at most one per panic message) and, with `crash_dir`, written there.
pub fn fuzz(t: &Target, budget: Duration, max_execs: u64, seed: u64, crash_dir: Option<&Path>) -> Report {
    let prev_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut corpus = (t.seeds)();
    if corpus.is_empty() {
        corpus.push(vec![]);
    }
    let mut seen_kinds = HashSet::new();
    let mut seen_panics = HashSet::new();
    let mut r = Report { target: t.name.into(), ..Default::default() };
    let t0 = Instant::now();
    let mut record = |input: &[u8], out: Result<Result<(), String>, String>, r: &mut Report, corpus: &mut Vec<Vec<u8>>| match out {
        Ok(Ok(())) => r.accepted += 1,
        Ok(Err(e)) => {
            let k = kind(&e);
            if seen_kinds.len() < 100_000 && !seen_kinds.contains(&k) {
                if r.sample_kinds.len() < 40 {
                    r.sample_kinds.push(k.clone());
                }
                seen_kinds.insert(k);
            } else {
                return;
            }
            if corpus.len() < 4096 {
                corpus.push(input.to_vec());
            }
        }
        Err(p) => {
            if seen_panics.insert(p.clone()) {
                if let Some(dir) = crash_dir {
                    let _ = std::fs::create_dir_all(dir);
                    let _ = std::fs::write(dir.join(format!("{}-{:016x}", t.name, rng_hash(input))), input);
                }
                r.crashes.push((input.to_vec(), p));
            }
        }
    };
    for s in corpus.clone() {
        let out = run_one(t, &s);
        r.execs += 1;
        record(&s, out, &mut r, &mut corpus);
    }
    while t0.elapsed() < budget && r.execs < max_execs {
        let base = corpus[rng.below(corpus.len())].clone();
        let input = mutate(&mut rng, &base, &corpus, t.dict);
        let ts = Instant::now();
        let out = run_one(t, &input);
        r.slowest_ms = r.slowest_ms.max(ts.elapsed().as_secs_f64() * 1e3);
        r.execs += 1;
        record(&input, out, &mut r, &mut corpus);
    }
    std::panic::set_hook(prev_hook);
    r.corpus = corpus.len();
    r.kinds = seen_kinds.len();
    r.seconds = t0.elapsed().as_secs_f64();
    r
}

fn rng_hash(b: &[u8]) -> u64 {
    b.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &x| (h ^ x as u64).wrapping_mul(0x100_0000_01b3))
}
