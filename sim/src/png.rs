//! PNG files, through the `png` crate alone: the RGB pictures the project draws, the map images
//! map_server reads (any colour type and depth, with transparency), and 16-bit grey depth (TUM).

use std::fs::File;
use std::io::{BufReader, BufWriter, Cursor};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PngError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: PNG: {source}")]
    Decode { path: PathBuf, source: png::DecodingError },
    #[error("{path}: cannot write PNG: {source}")]
    Encode { path: PathBuf, source: png::EncodingError },
    #[error("{path}: {color:?} image with {bits} bits per sample, expected {expected}")]
    Format { path: PathBuf, color: png::ColorType, bits: u8, expected: &'static str },
    #[error("{path}: {width}x{height} image given {len} samples")]
    Size { path: PathBuf, width: u32, height: u32, len: usize },
}

/// An 8-bit RGB picture, row 0 at the top.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl RgbImage {
    /// A black picture.
    pub fn new(width: u32, height: u32) -> Self {
        Self::from_pixel(width, height, [0, 0, 0])
    }

    pub fn from_pixel(width: u32, height: u32, rgb: [u8; 3]) -> Self {
        Self { width, height, data: rgb.repeat(width as usize * height as usize) }
    }

    pub fn dimensions(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn index(&self, x: u32, y: u32) -> usize {
        assert!(x < self.width && y < self.height, "pixel ({x}, {y}) outside a {}x{} image", self.width, self.height);
        3 * (y as usize * self.width as usize + x as usize)
    }

    pub fn put_pixel(&mut self, x: u32, y: u32, rgb: [u8; 3]) {
        let k = self.index(x, y);
        self.data[k..k + 3].copy_from_slice(&rgb);
    }

    pub fn get_pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let k = self.index(x, y);
        [self.data[k], self.data[k + 1], self.data[k + 2]]
    }

    pub fn save(&self, path: &Path) -> Result<(), PngError> {
        write(path, self.width, self.height, png::ColorType::Rgb, png::BitDepth::Eight, &self.data)
    }

    /// Reads any PNG as RGB (transparency dropped).
    pub fn open(path: &Path) -> Result<Self, PngError> {
        let (width, height, rgba) = read_rgba8(path)?;
        Ok(Self { width, height, data: rgba.iter().flat_map(|p| [p[0], p[1], p[2]]).collect() })
    }
}

/// Any PNG (grey, grey + alpha, RGB, RGBA, palette; 1 to 16 bits, tRNS transparency) as 8-bit RGBA.
pub fn read_rgba8(path: &Path) -> Result<(u32, u32, Vec<[u8; 4]>), PngError> {
    let file = File::open(path).map_err(|source| PngError::Io { path: path.into(), source })?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let (width, height, color, buf) = decode(path, decoder)?;
    let px: Vec<[u8; 4]> = match color {
        png::ColorType::Grayscale => buf.iter().map(|&g| [g, g, g, 255]).collect(),
        png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).map(|c| [c[0], c[0], c[0], c[1]]).collect(),
        png::ColorType::Rgb => buf.chunks_exact(3).map(|c| [c[0], c[1], c[2], 255]).collect(),
        png::ColorType::Rgba => buf.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
        png::ColorType::Indexed => return Err(PngError::Format { path: path.into(), color, bits: 8, expected: "a palette expanded to RGB" }),
    };
    Ok((width, height, px))
}

/// A 16-bit grey PNG (TUM RGB-D depth), as read from `bytes` (`path` names it in errors).
pub fn decode_grey16(path: &Path, bytes: &[u8]) -> Result<(u32, u32, Vec<u16>), PngError> {
    let decoder = png::Decoder::new(Cursor::new(bytes));
    let (width, height, color, buf) = decode(path, decoder)?;
    if color != png::ColorType::Grayscale || buf.len() != 2 * width as usize * height as usize {
        let bits = (8 * buf.len() / (width as usize * height as usize).max(1) / color.samples()) as u8;
        return Err(PngError::Format { path: path.into(), color, bits, expected: "16-bit grey" });
    }
    // PNG stores 16-bit samples big-endian.
    Ok((width, height, buf.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect()))
}

/// Writes a 16-bit grey PNG.
pub fn write_grey16(path: &Path, width: u32, height: u32, samples: &[u16]) -> Result<(), PngError> {
    if samples.len() != width as usize * height as usize {
        return Err(PngError::Size { path: path.into(), width, height, len: samples.len() });
    }
    let bytes: Vec<u8> = samples.iter().flat_map(|s| s.to_be_bytes()).collect();
    write(path, width, height, png::ColorType::Grayscale, png::BitDepth::Sixteen, &bytes)
}

/// The largest image read (8192 x 8192: a 400 m building at 5 cm); a header may claim any size.
const MAX_PIXELS: u64 = 1 << 26;

fn decode<R: std::io::BufRead + std::io::Seek>(path: &Path, decoder: png::Decoder<R>) -> Result<(u32, u32, png::ColorType, Vec<u8>), PngError> {
    let err = |source| PngError::Decode { path: path.into(), source };
    let mut reader = decoder.read_info().map_err(err)?;
    let (w, h) = reader.info().size();
    if w as u64 * h as u64 > MAX_PIXELS {
        return Err(err(png::DecodingError::LimitsExceeded));
    }
    let size = reader.output_buffer_size().ok_or_else(|| err(png::DecodingError::LimitsExceeded))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(err)?;
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, info.color_type, buf))
}

fn write(path: &Path, width: u32, height: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Result<(), PngError> {
    let file = File::create(path).map_err(|source| PngError::Io { path: path.into(), source })?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    let err = |source| PngError::Encode { path: path.into(), source };
    let mut writer = encoder.write_header().map_err(err)?;
    writer.write_image_data(data).map_err(err)?;
    writer.finish().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("vnt-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn an_rgb_picture_reads_back_pixel_for_pixel() {
        let mut img = RgbImage::from_pixel(5, 3, [255, 255, 255]);
        img.put_pixel(4, 2, [10, 20, 30]);
        img.put_pixel(0, 0, [200, 0, 0]);
        let p = tmp("rgb.png");
        img.save(&p).unwrap();
        let back = RgbImage::open(&p).unwrap();
        assert_eq!(back, img);
        assert_eq!(back.get_pixel(4, 2), [10, 20, 30]);
        let (w, h, rgba) = read_rgba8(&p).unwrap();
        assert_eq!((w, h, rgba[0]), (5, 3, [200, 0, 0, 255]));
    }

    #[test]
    fn sixteen_bit_grey_round_trips_and_other_kinds_are_refused_by_name() {
        let p = tmp("depth.png");
        let samples = [0u16, 1, 5000, 65535, 256, 4];
        write_grey16(&p, 3, 2, &samples).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(decode_grey16(&p, &bytes).unwrap(), (3, 2, samples.to_vec()));
        // An 8-bit picture is not depth.
        let q = tmp("rgb8.png");
        RgbImage::new(3, 2).save(&q).unwrap();
        let e = decode_grey16(&q, &std::fs::read(&q).unwrap()).unwrap_err().to_string();
        assert!(e.contains("rgb8.png") && e.contains("expected 16-bit grey"), "{e}");
        assert!(matches!(write_grey16(&p, 3, 3, &samples), Err(PngError::Size { len: 6, .. })));
        let e = decode_grey16(&p, b"not a png").unwrap_err().to_string();
        assert!(e.contains("depth.png"), "{e}");
    }

    #[test]
    fn grey_with_transparency_reads_as_rgba() {
        // A 2x1 8-bit grey + alpha image, written directly.
        let p = tmp("ga.png");
        write(&p, 2, 1, png::ColorType::GrayscaleAlpha, png::BitDepth::Eight, &[100, 255, 7, 0]).unwrap();
        assert_eq!(read_rgba8(&p).unwrap(), (2, 1, vec![[100, 100, 100, 255], [7, 7, 7, 0]]));
    }
}
