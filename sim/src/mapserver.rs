//! ROS map_server maps (YAML + PGM/PNG) extruded into 2.5-D worlds.
//!
//! Semantics follow ROS 1 `image_loader.cpp` (trinary mode by default, strict comparisons):
//! `occ = (255 - mean(rgb)) / 255` (after `negate`), occupied if `occ > occupied_thresh`,
//! free if `occ < free_thresh`, unknown otherwise. Occupied and unknown cells both become
//! full-height walls: the robot never enters space nobody has seen. Image row 0 is the top
//! of the map (max y). A non-zero origin yaw is rejected rather than silently ignored.

use crate::grid::Grid;
use crate::world::World;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum MapError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: line {line}: {msg}")]
    Syntax { path: PathBuf, line: usize, msg: String },
    #[error("{path}: field `{field}`: {msg}")]
    Field { path: PathBuf, field: &'static str, msg: String },
    #[error("{path}: image: {msg}")]
    Image { path: PathBuf, msg: String },
    #[error(transparent)]
    Png(#[from] crate::png::PngError),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MapMode {
    Trinary,
    Scale,
    Raw,
}

/// The parsed YAML metadata.
#[derive(Clone, Debug, PartialEq)]
pub struct MapMeta {
    pub image: PathBuf,
    pub resolution_m: f64,
    pub origin: [f64; 3],
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
    pub mode: MapMode,
}

/// Cell classes of an occupancy map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Occupancy {
    Free,
    Occupied,
    Unknown,
}

/// Parses the YAML file (the flat `key: value` subset map_server writes).
pub fn read_meta(yaml: &Path) -> Result<MapMeta, MapError> {
    let text = std::fs::read_to_string(yaml).map_err(|source| MapError::Io { path: yaml.into(), source })?;
    parse_meta(&text, yaml)
}

pub fn parse_meta(text: &str, yaml: &Path) -> Result<MapMeta, MapError> {
    let mut kv = std::collections::HashMap::new();
    for (n, raw) in text.lines().enumerate() {
        let line = match raw.find('#') {
            Some(p) => &raw[..p],
            None => raw,
        };
        if line.trim().is_empty() {
            continue;
        }
        let Some((k, v)) = line.split_once(':') else {
            return Err(MapError::Syntax { path: yaml.into(), line: n + 1, msg: format!("expected `key: value`, got `{}`", raw.trim()) });
        };
        kv.insert(k.trim().to_string(), v.trim().trim_matches('"').trim_matches('\'').to_string());
    }
    let field_err = |field: &'static str, msg: String| MapError::Field { path: yaml.into(), field, msg };
    let get = |field: &'static str| kv.get(field).cloned().ok_or_else(|| field_err(field, "missing".into()));
    let num = |field: &'static str| -> Result<f64, MapError> {
        let s = get(field)?;
        s.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| field_err(field, format!("not a number: `{s}`")))
    };
    let image_s = get("image")?;
    if image_s.is_empty() {
        return Err(field_err("image", "empty".into()));
    }
    let image = {
        let p = PathBuf::from(&image_s);
        if p.is_absolute() {
            p
        } else {
            yaml.parent().unwrap_or(Path::new(".")).join(p)
        }
    };
    let resolution_m = num("resolution")?;
    if resolution_m <= 0.0 {
        return Err(field_err("resolution", format!("must be > 0, got {resolution_m}")));
    }
    let origin_s = get("origin")?;
    let inner = origin_s.trim().strip_prefix('[').and_then(|s| s.strip_suffix(']'));
    let origin_v: Vec<f64> = match inner {
        Some(s) => s.split(',').map(|t| t.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| field_err("origin", format!("`{origin_s}`: {e}")))?,
        None => return Err(field_err("origin", format!("expected `[x, y, yaw]`, got `{origin_s}`"))),
    };
    if origin_v.len() != 3 || origin_v.iter().any(|v| !v.is_finite()) {
        return Err(field_err("origin", format!("expected three finite numbers, got `{origin_s}`")));
    }
    if origin_v[2].abs() > 1e-9 {
        return Err(field_err("origin", format!("a rotated map (yaw {}) is not supported", origin_v[2])));
    }
    let negate = match get("negate")?.as_str() {
        "0" | "false" | "False" => false,
        "1" | "true" | "True" => true,
        other => return Err(field_err("negate", format!("expected 0 or 1, got `{other}`"))),
    };
    let occupied_thresh = num("occupied_thresh")?;
    let free_thresh = num("free_thresh")?;
    if !(0.0..=1.0).contains(&occupied_thresh) || !(0.0..=1.0).contains(&free_thresh) || free_thresh > occupied_thresh {
        return Err(field_err("free_thresh", format!("need 0 <= free_thresh ({free_thresh}) <= occupied_thresh ({occupied_thresh}) <= 1")));
    }
    let mode = match kv.get("mode").map(|s| s.as_str()) {
        None | Some("trinary") => MapMode::Trinary,
        Some("scale") => MapMode::Scale,
        Some("raw") => MapMode::Raw,
        Some(other) => return Err(field_err("mode", format!("expected trinary, scale or raw, got `{other}`"))),
    };
    Ok(MapMeta { image, resolution_m, origin: [origin_v[0], origin_v[1], origin_v[2]], negate, occupied_thresh, free_thresh, mode })
}

/// A grey image: width, height, values 0-255 (16-bit PGMs are scaled down).
pub struct GreyImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
    /// Alpha per pixel if the image had one.
    pub alpha: Option<Vec<u8>>,
}

/// Reads a binary (P5) or ASCII (P2) PGM.
pub fn read_pgm(path: &Path) -> Result<GreyImage, MapError> {
    let bytes = std::fs::read(path).map_err(|source| MapError::Io { path: path.into(), source })?;
    parse_pgm(&bytes).map_err(|msg| MapError::Image { path: path.into(), msg })
}

pub fn parse_pgm(bytes: &[u8]) -> Result<GreyImage, String> {
    let mut pos = 0usize;
    let mut token = || -> Result<String, String> {
        loop {
            while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos < bytes.len() && bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
                continue;
            }
            break;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err("unexpected end of header".into());
        }
        Ok(String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let magic = token()?;
    let num = |s: String, what: &str| s.parse::<usize>().map_err(|_| format!("bad {what} `{s}`"));
    let width = num(token()?, "width")?;
    let height = num(token()?, "height")?;
    let maxval = num(token()?, "maxval")?;
    if width == 0 || height == 0 || width.saturating_mul(height) > 400_000_000 {
        return Err(format!("bad size {width}x{height}"));
    }
    if maxval == 0 || maxval > 65535 {
        return Err(format!("bad maxval {maxval}"));
    }
    let n = width * height;
    let scale = |v: usize| ((v * 255 + maxval / 2) / maxval).min(255) as u8;
    let pixels = match magic.as_str() {
        "P5" => {
            let data = &bytes[(pos + 1).min(bytes.len())..];
            let bpp = if maxval < 256 { 1 } else { 2 };
            if data.len() < n * bpp {
                return Err(format!("truncated: {} of {} pixel bytes", data.len(), n * bpp));
            }
            if bpp == 1 {
                data[..n].iter().map(|&v| if maxval == 255 { v } else { scale(v as usize) }).collect()
            } else {
                data[..2 * n].chunks(2).map(|c| scale(((c[0] as usize) << 8) | c[1] as usize)).collect()
            }
        }
        "P2" => {
            // Every ASCII pixel takes at least two bytes: a header cannot make us reserve
            // more than the file could hold.
            let mut px = Vec::with_capacity(n.min(bytes.len() / 2 + 1));
            for _ in 0..n {
                let t = token()?;
                px.push(scale(t.parse::<usize>().map_err(|_| format!("bad pixel `{t}`"))?.min(maxval)));
            }
            px
        }
        other => return Err(format!("not a PGM (magic `{other}`)")),
    };
    Ok(GreyImage { width, height, pixels, alpha: None })
}

fn read_image(path: &Path) -> Result<GreyImage, MapError> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if ext == "pgm" {
        return read_pgm(path);
    }
    let (w, h, rgba) = crate::png::read_rgba8(path)?;
    let mut pixels = Vec::with_capacity(rgba.len());
    let mut alpha = Vec::with_capacity(rgba.len());
    for p in &rgba {
        pixels.push(((p[0] as u32 + p[1] as u32 + p[2] as u32) / 3) as u8);
        alpha.push(p[3]);
    }
    Ok(GreyImage { width: w as usize, height: h as usize, pixels, alpha: Some(alpha) })
}

/// Classifies the pixels of a map image (returned bottom row first, like `OccupancyGrid`).
pub fn classify(meta: &MapMeta, img: &GreyImage) -> Grid<Occupancy> {
    let mut g = Grid::new(img.width, img.height, meta.resolution_m, [meta.origin[0], meta.origin[1]], Occupancy::Unknown);
    for r in 0..img.height {
        for c in 0..img.width {
            let k = r * img.width + c;
            let mut v = img.pixels[k] as f64;
            if meta.negate {
                v = 255.0 - v;
            }
            let occ = (255.0 - v) / 255.0;
            let transparent = img.alpha.as_ref().is_some_and(|a| a[k] == 0);
            let class = match meta.mode {
                MapMode::Raw => {
                    // Raw values are occupancy percentages; 255 (or > 100) means unknown.
                    let raw = img.pixels[k];
                    if raw == 0 {
                        Occupancy::Free
                    } else if raw <= 100 && raw as f64 / 100.0 > meta.occupied_thresh {
                        Occupancy::Occupied
                    } else if raw <= 100 && (raw as f64 / 100.0) < meta.free_thresh {
                        Occupancy::Free
                    } else {
                        Occupancy::Unknown
                    }
                }
                _ if transparent && meta.mode == MapMode::Scale => Occupancy::Unknown,
                _ if occ > meta.occupied_thresh => Occupancy::Occupied,
                _ if occ < meta.free_thresh => Occupancy::Free,
                _ => Occupancy::Unknown,
            };
            *g.at_mut(c, img.height - 1 - r) = class;
        }
    }
    g
}

/// Loads a map_server map as a world: free cells are floor, occupied and unknown cells are
/// walls up to the ceiling.
pub fn load_world(yaml: &Path, ceiling_m: f32) -> Result<World, MapError> {
    let meta = read_meta(yaml)?;
    let img = read_image(&meta.image)?;
    let occ = classify(&meta, &img);
    let mut height = occ.like(0.0f32);
    for (h, o) in height.data.iter_mut().zip(&occ.data) {
        *h = if *o == Occupancy::Free { 0.0 } else { ceiling_m };
    }
    let name = yaml.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "map".into());
    Ok(World { name, height_m: height, ceiling_m })
}

/// Writes `free` as a map_server map: `yaml` and a PGM beside it (white free, black
/// occupied, row 0 the top), in the trinary thresholds map_saver uses.
pub fn write_map(free: &Grid<bool>, yaml: &Path) -> Result<(), MapError> {
    let pgm = yaml.with_extension("pgm");
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| MapError::Io { path, source }
    };
    let mut bytes = format!("P5\n{} {}\n255\n", free.width, free.height).into_bytes();
    for r in 0..free.height {
        bytes.extend((0..free.width).map(|c| if *free.at(c, free.height - 1 - r) { 254u8 } else { 0 }));
    }
    std::fs::write(&pgm, bytes).map_err(io(&pgm))?;
    let name = pgm.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let text = format!(
        "image: {name}\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        free.resolution_m, free.origin_m[0], free.origin_m[1]
    );
    std::fs::write(yaml, text).map_err(io(yaml))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_map_reads_back_cell_for_cell() {
        let world = crate::procgen::generate(crate::procgen::Split::Val, 0, &Default::default());
        let nav = world.nav_grid(crate::ROBOT_RADIUS_M);
        let dir = std::env::temp_dir().join(format!("vnt-mapwrite-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let yaml = dir.join("nav.yaml");
        write_map(&nav.free, &yaml).expect("written");
        let back = load_world(&yaml, 2.0).expect("reads back");
        assert_eq!((back.height_m.width, back.height_m.height, back.height_m.origin_m), (nav.free.width, nav.free.height, nav.free.origin_m));
        assert!((back.height_m.resolution_m - nav.free.resolution_m).abs() < 1e-12);
        let same = back.height_m.data.iter().zip(&nav.free.data).all(|(h, f)| (*h == 0.0) == *f);
        assert!(same, "free cells are floor, the rest wall");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn yaml_errors_name_the_field() {
        let p = Path::new("/maps/x.yaml");
        let ok = "image: a.pgm\nresolution: 0.05\norigin: [-1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";
        let m = parse_meta(ok, p).expect("valid yaml");
        assert_eq!(m.image, PathBuf::from("/maps/a.pgm"));
        assert_eq!(m.origin, [-1.0, 2.0, 0.0]);
        for (bad, field) in [
            (ok.replace("resolution: 0.05", "resolution: -1"), "resolution"),
            (ok.replace("origin: [-1.0, 2.0, 0.0]", "origin: [1, 2]"), "origin"),
            (ok.replace("negate: 0", "negate: maybe"), "negate"),
            (ok.replace("image: a.pgm\n", ""), "image"),
            (ok.replace("free_thresh: 0.196", "free_thresh: 0.9"), "free_thresh"),
        ] {
            let e = parse_meta(&bad, p).expect_err(field).to_string();
            assert!(e.contains(field) && e.contains("x.yaml"), "{e}");
        }
    }

    #[test]
    fn pgm_thresholds_and_row_flip() {
        // 3x2: top row white, black, map_saver grey 205; bottom row black, white, white.
        let mut bytes = b"P5\n# c\n3 2\n255\n".to_vec();
        bytes.extend_from_slice(&[254, 0, 205, 0, 254, 254]);
        let img = parse_pgm(&bytes).expect("pgm");
        let meta = MapMeta {
            image: "x".into(),
            resolution_m: 0.1,
            origin: [0.0; 3],
            negate: false,
            occupied_thresh: 0.65,
            free_thresh: 0.196,
            mode: MapMode::Trinary,
        };
        let g = classify(&meta, &img);
        assert_eq!(*g.at(0, 1), Occupancy::Free);
        assert_eq!(*g.at(1, 1), Occupancy::Occupied);
        assert_eq!(*g.at(2, 1), Occupancy::Unknown, "205 is unknown with free_thresh 0.196");
        assert_eq!(*g.at(0, 0), Occupancy::Occupied);
        assert!(parse_pgm(b"P5\n3 2\n255\n\x00").is_err());
        assert!(parse_pgm(b"P6\n3 2\n255\n").is_err());
    }

    #[test]
    fn a_png_map_reads_as_the_same_pgm_would() {
        let dir = std::env::temp_dir().join(format!("vnt-map-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut img = crate::png::RgbImage::new(3, 2);
        for (k, v) in [254u8, 0, 205, 0, 254, 254].into_iter().enumerate() {
            img.put_pixel(k as u32 % 3, k as u32 / 3, [v, v, v]);
        }
        img.save(&dir.join("m.png")).unwrap();
        let png = read_image(&dir.join("m.png")).expect("png map");
        let mut bytes = b"P5\n3 2\n255\n".to_vec();
        bytes.extend_from_slice(&[254, 0, 205, 0, 254, 254]);
        let pgm = parse_pgm(&bytes).expect("pgm");
        assert_eq!((png.width, png.height, &png.pixels), (pgm.width, pgm.height, &pgm.pixels));
        assert_eq!(png.alpha.as_deref(), Some(&[255u8; 6][..]));
        std::fs::write(dir.join("bad.png"), b"\x89PNG\r\n\x1a\n garbage").unwrap();
        let Err(e) = read_image(&dir.join("bad.png")) else { panic!("garbage read as a PNG") };
        let e = e.to_string();
        assert!(e.contains("bad.png"), "{e}");
    }
}
