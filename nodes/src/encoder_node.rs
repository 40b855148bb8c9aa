//! The frozen depth encoder as a stream stage: keyframes in, patch-token embeddings out.
//! Frames of another resolution (a real sensor) are resampled to the encoder's 160 x 272
//! input, nearest neighbour so that no depth is invented across edges.

use messages::{DepthFrameHeader, KeyframeEmbeddingHeader, Name32};
use models::encoder::{EncoderError, FrameEncoder, FRAME_H, FRAME_W};

/// Nearest-neighbour resampling of a `w x h` depth image to the encoder's input size.
pub fn resample(depth_m: &[f32], w: usize, h: usize) -> Vec<f32> {
    if w == FRAME_W && h == FRAME_H {
        return depth_m.to_vec();
    }
    let mut out = vec![0.0; FRAME_W * FRAME_H];
    for v in 0..FRAME_H {
        let sv = ((v as f64 + 0.5) * h as f64 / FRAME_H as f64) as usize;
        for u in 0..FRAME_W {
            let su = ((u as f64 + 0.5) * w as f64 / FRAME_W as f64) as usize;
            out[v * FRAME_W + u] = depth_m[sv.min(h - 1) * w + su.min(w - 1)];
        }
    }
    out
}

/// Encodes a batch of keyframes into embedding messages.
pub fn embed(enc: &dyn FrameEncoder, frames: &[(DepthFrameHeader, Vec<f32>)], seq0: u64) -> Result<Vec<(KeyframeEmbeddingHeader, Vec<f32>)>, EncoderError> {
    let inputs: Vec<Vec<f32>> = frames.iter().map(|(h, d)| resample(d, h.intrinsics.width as usize, h.intrinsics.height as usize)).collect();
    let refs: Vec<&[f32]> = inputs.iter().map(|v| v.as_slice()).collect();
    let tokens = enc.encode(&refs)?;
    Ok(frames
        .iter()
        .zip(tokens)
        .enumerate()
        .map(|(i, ((h, _), t))| {
            let header = KeyframeEmbeddingHeader {
                header: messages::Header { seq: seq0 + i as u64, ..h.header },
                frame_seq: h.header.seq,
                world_from_camera: h.world_from_camera,
                tokens: enc.tokens_per_frame() as u32,
                dim: enc.token_dim() as u32,
                encoder: Name32::new(enc.name()),
            };
            (header, t)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_keeps_the_native_size_and_maps_corners() {
        let native: Vec<f32> = (0..FRAME_W * FRAME_H).map(|i| i as f32).collect();
        assert_eq!(resample(&native, FRAME_W, FRAME_H), native);
        // A 2 x 2 image becomes four constant quadrants.
        let r = resample(&[1.0, 2.0, 3.0, 4.0], 2, 2);
        assert_eq!(r[0], 1.0);
        assert_eq!(r[FRAME_W - 1], 2.0);
        assert_eq!(r[(FRAME_H - 1) * FRAME_W], 3.0);
        assert_eq!(r[FRAME_W * FRAME_H - 1], 4.0);
    }
}
