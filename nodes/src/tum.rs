//! Recorded depth sequences in the TUM RGB-D layout, the contract for plugging in a real
//! sensor without writing a node: `depth/*.png` (16-bit, metres x 5000, 0 = no reading),
//! `depth.txt` (`timestamp filename`), `groundtruth.txt` (`timestamp tx ty tz qx qy qz qw`,
//! the optical frame in the world: z forward, x right, y down). `#` lines are comments.

use messages::Pose3;
use std::path::{Path, PathBuf};

pub const DEPTH_SCALE: f64 = 5000.0;
/// Largest stamp difference for a depth frame and a ground-truth pose to be associated.
pub const MAX_DT_S: f64 = 0.02;

#[derive(Debug, thiserror::Error)]
pub enum TumError {
    #[error("{path}:{line}: {msg}")]
    Parse { path: String, line: usize, msg: String },
    #[error("{path}: {msg}")]
    File { path: String, msg: String },
    #[error(transparent)]
    Png(#[from] sim::png::PngError),
}

#[derive(Clone, Debug)]
pub struct TumFrame {
    pub stamp_s: f64,
    pub depth: PathBuf,
    /// The camera in the world, REP 103 body convention (x forward, z up), as the stack's
    /// `DepthFrameHeader::world_from_camera`.
    pub world_from_camera: Pose3,
}

pub use crate::frames::{body_from_optical_pose, optical_from_body_pose};

fn read_text(path: &Path) -> Result<String, TumError> {
    std::fs::read_to_string(path).map_err(|e| TumError::File { path: path.display().to_string(), msg: e.to_string() })
}

fn lines(text: &str) -> Vec<(usize, Vec<String>)> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.split_whitespace().map(|s| s.to_string()).collect()))
        .collect()
}

/// Reads a sequence: every depth frame with the ground-truth pose nearest in time (within
/// 20 ms; frames without one are skipped, as TUM's `associate.py` does).
pub fn read_sequence(dir: &Path) -> Result<Vec<TumFrame>, TumError> {
    let (dpath, gpath) = (dir.join("depth.txt"), dir.join("groundtruth.txt"));
    parse_sequence(dir, &read_text(&dpath)?, &read_text(&gpath)?)
}

/// [`read_sequence`] on the texts of `depth.txt` and `groundtruth.txt` (errors name the
/// files in `dir`).
pub fn parse_sequence(dir: &Path, depth_txt: &str, groundtruth_txt: &str) -> Result<Vec<TumFrame>, TumError> {
    let dpath = dir.join("depth.txt");
    let gpath = dir.join("groundtruth.txt");
    let num = |path: &Path, line: usize, s: &str, field: &str| -> Result<f64, TumError> {
        s.parse::<f64>().map_err(|_| TumError::Parse { path: path.display().to_string(), line, msg: format!("{field} {s:?} is not a number") })
    };
    let mut gt = vec![];
    for (line, f) in lines(groundtruth_txt) {
        if f.len() != 8 {
            return Err(TumError::Parse {
                path: gpath.display().to_string(),
                line,
                msg: format!("{} fields, expected `timestamp tx ty tz qx qy qz qw`", f.len()),
            });
        }
        let v: Vec<f64> =
            f.iter().zip(["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"]).map(|(s, n)| num(&gpath, line, s, n)).collect::<Result<_, _>>()?;
        let p = Pose3 { position_m: [v[1], v[2], v[3]], orientation_xyzw: [v[4], v[5], v[6], v[7]] };
        p.validate().map_err(|e| TumError::Parse { path: gpath.display().to_string(), line, msg: e.to_string() })?;
        if !v[0].is_finite() {
            return Err(TumError::Parse { path: gpath.display().to_string(), line, msg: format!("timestamp {} is not finite", v[0]) });
        }
        gt.push((v[0], p));
    }
    gt.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![];
    for (line, f) in lines(depth_txt) {
        if f.len() != 2 {
            return Err(TumError::Parse { path: dpath.display().to_string(), line, msg: format!("{} fields, expected `timestamp filename`", f.len()) });
        }
        let t = num(&dpath, line, &f[0], "timestamp")?;
        if !t.is_finite() {
            return Err(TumError::Parse { path: dpath.display().to_string(), line, msg: format!("timestamp {t} is not finite") });
        }
        let i = gt.partition_point(|g| g.0 < t);
        let best = [i.checked_sub(1), Some(i)].into_iter().flatten().filter_map(|j| gt.get(j)).min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()));
        if let Some((tg, p)) = best {
            if (tg - t).abs() <= MAX_DT_S {
                out.push(TumFrame { stamp_s: t, depth: dir.join(&f[1]), world_from_camera: body_from_optical_pose(p) });
            }
        }
    }
    Ok(out)
}

/// A 16-bit depth PNG in metres (0 = no reading).
pub fn read_depth_png(path: &Path) -> Result<(u32, u32, Vec<f32>), TumError> {
    let bytes = std::fs::read(path).map_err(|e| TumError::File { path: path.display().to_string(), msg: e.to_string() })?;
    decode_depth_png(path, &bytes)
}

/// [`read_depth_png`] on the file's bytes (`path` names it in errors).
pub fn decode_depth_png(path: &Path, bytes: &[u8]) -> Result<(u32, u32, Vec<f32>), TumError> {
    let (w, h, samples) = sim::png::decode_grey16(path, bytes)?;
    Ok((w, h, samples.iter().map(|&s| (s as f64 / DEPTH_SCALE) as f32).collect()))
}

/// Writes frames (stamp, camera pose in the body convention, depth image) as a TUM sequence.
pub fn write_sequence(dir: &Path, frames: &[(f64, Pose3, u32, u32, Vec<f32>)]) -> Result<(), TumError> {
    let io = |p: &Path, e: std::io::Error| TumError::File { path: p.display().to_string(), msg: e.to_string() };
    std::fs::create_dir_all(dir.join("depth")).map_err(|e| io(dir, e))?;
    let mut depth_txt = String::from("# depth maps\n# timestamp filename\n");
    let mut gt_txt = String::from("# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n");
    for (t, pose, w, h, d) in frames {
        let name = format!("depth/{t:.6}.png");
        let px: Vec<u16> = d.iter().map(|&m| if m.is_finite() && m > 0.0 { (m as f64 * DEPTH_SCALE).round().min(65535.0) as u16 } else { 0 }).collect();
        sim::png::write_grey16(&dir.join(&name), *w, *h, &px)?;
        depth_txt.push_str(&format!("{t:.6} {name}\n"));
        let o = optical_from_body_pose(pose);
        let [x, y, z] = o.position_m;
        let [qx, qy, qz, qw] = o.orientation_xyzw;
        gt_txt.push_str(&format!("{t:.6} {x:.6} {y:.6} {z:.6} {qx:.9} {qy:.9} {qz:.9} {qw:.9}\n"));
    }
    std::fs::write(dir.join("depth.txt"), depth_txt).map_err(|e| io(dir, e))?;
    std::fs::write(dir.join("groundtruth.txt"), gt_txt).map_err(|e| io(dir, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optical_convention_looks_along_body_x() {
        // The optical z axis of a camera with body heading 0 points along world +x.
        let o = optical_from_body_pose(&Pose3::planar(0.0, 0.0, 0.6, 0.0));
        let q = o.orientation_xyzw;
        let rot = |v: [f64; 3]| {
            let p = crate::frames::rotation(q) * nalgebra::Vector3::new(v[0], v[1], v[2]);
            [p[0], p[1], p[2]]
        };
        let z = rot([0.0, 0.0, 1.0]);
        let x = rot([1.0, 0.0, 0.0]);
        let y = rot([0.0, 1.0, 0.0]);
        for (got, want) in [(z, [1.0, 0.0, 0.0]), (x, [0.0, -1.0, 0.0]), (y, [0.0, 0.0, -1.0])] {
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() < 1e-12, "{got:?} vs {want:?}");
            }
        }
        let back = body_from_optical_pose(&optical_from_body_pose(&Pose3::planar(1.0, 2.0, 0.6, 0.7)));
        assert!((back.yaw() - 0.7).abs() < 1e-12);
    }

    #[test]
    fn a_written_sequence_reads_back_to_the_millimetre() {
        let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
        let r = sim::DepthRenderer::new(sim::CameraConfig::default());
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let comp = nav.largest_component().expect("component");
        let mut rng = sim::rng::Rng::new(4);
        let frames: Vec<_> = (0..3)
            .map(|i| {
                let (x, y) = sim::episodes::random_free_point(&nav, comp, &mut rng).expect("free");
                let img = r.render(&world, x, y, i as f64, None);
                (100.0 + i as f64 / 30.0, Pose3::planar(x, y, 0.6, i as f64), img.width, img.height, img.depth_m)
            })
            .collect();
        let dir = std::env::temp_dir().join(format!("vnt-tum-{}", std::process::id()));
        write_sequence(&dir, &frames).expect("write");
        let seq = read_sequence(&dir).expect("read");
        assert_eq!(seq.len(), 3);
        for (f, (t, pose, w, h, d)) in seq.iter().zip(&frames) {
            assert!((f.stamp_s - t).abs() < 1e-6);
            assert!((f.world_from_camera.yaw() - pose.yaw()).abs() < 1e-6);
            assert!((f.world_from_camera.position_m[0] - pose.position_m[0]).abs() < 1e-5);
            let (rw, rh, rd) = read_depth_png(&f.depth).expect("png");
            assert_eq!((rw, rh), (*w, *h));
            let worst = rd.iter().zip(d).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst <= 1.0 / DEPTH_SCALE as f32, "quantisation error {worst}");
        }
        // Bad input names the file and line.
        std::fs::write(dir.join("groundtruth.txt"), "# header\n1.0 0 0 0 0 0 0\n").expect("write");
        let e = read_sequence(&dir).expect_err("7 fields").to_string();
        assert!(e.contains("groundtruth.txt:2") && e.contains("7 fields"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
