//! Rotary position embeddings over poses (paper Eq. 2-4).
//!
//! A head of dimension `6n` holds `3n` rotation planes in the rotate-half layout: plane `m`
//! pairs dimensions `m` and `m + 3n`. Planes `0..n` rotate by `omega_m * x`, `n..2n` by
//! `omega_m * y` and `2n..3n` by `nu_m * psi`, with `omega_m = s^-1 b^-(m-1)/n` and integer
//! `nu_m = m`, so `psi` and `psi + 2 pi` give the same rotation. Tokens without a heading
//! (the goal) have their heading planes zeroed in both queries and keys.

use burn::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseRopeConfig {
    /// Rotation planes per pose component (head dim = 6n).
    pub n: usize,
    /// Scale s (m): the highest frequency advances one radian per s metres.
    pub scale_m: f64,
    /// Frequency base b.
    pub base: f64,
}

impl PoseRopeConfig {
    pub fn paper(n: usize) -> Self {
        Self { n, scale_m: 0.25, base: 100.0 }
    }

    pub fn head_dim(&self) -> usize {
        6 * self.n
    }

    /// Position frequencies omega_m (rad / m).
    pub fn position_freqs(&self) -> Vec<f64> {
        (0..self.n).map(|m| 1.0 / self.scale_m * self.base.powf(-(m as f64) / self.n as f64)).collect()
    }

    /// Longest wavelength lambda_max = 2 pi s b^((n-1)/n) (m).
    pub fn longest_wavelength_m(&self) -> f64 {
        std::f64::consts::TAU * self.scale_m * self.base.powf((self.n as f64 - 1.0) / self.n as f64)
    }

    /// The `[3, 3n]` matrix mapping (x, y, psi) to plane angles.
    pub fn freq_matrix(&self) -> Vec<f32> {
        let n = self.n;
        let mut f = vec![0.0f32; 3 * 3 * n];
        let w = self.position_freqs();
        for m in 0..n {
            f[m] = w[m] as f32; // row 0 (x), column m
            f[3 * n + n + m] = w[m] as f32; // row 1 (y), column n + m
            f[2 * 3 * n + 2 * n + m] = (m + 1) as f32; // row 2 (psi), column 2n + m
        }
        f
    }
}

/// Precomputed rotation for one set of tokens: `[B, 1, L, dh]` cos and sin, with the
/// heading mask folded in.
#[derive(Clone, Debug)]
pub struct Rotation {
    pub cos: Tensor<4>,
    pub sin: Tensor<4>,
}

impl Rotation {
    /// Pose rotation. `pose` is `[B, L, 3]` (x, y, psi); `has_heading` is `[B, L]` with 1 for
    /// tokens that have a heading and 0 for those that do not.
    pub fn pose(cfg: &PoseRopeConfig, pose: Tensor<3>, has_heading: Tensor<2>) -> Self {
        let [b, l, _] = pose.dims();
        let n = cfg.n;
        let dev = pose.device();
        let freq = Tensor::<2>::from_data(TensorData::new(cfg.freq_matrix(), [3, 3 * n]), &dev);
        let angles = pose.reshape([b * l, 3]).matmul(freq).reshape([b, l, 3 * n]);
        // Mask: 1 on position planes, has_heading on heading planes.
        let ones = Tensor::<3>::ones([b, l, 2 * n], &dev);
        let hmask = has_heading.reshape([b, l, 1]).expand([b, l, n]);
        let mask = Tensor::cat(vec![ones, hmask], 2);
        Self::from_angles(angles, Some(mask))
    }

    /// Temporal RoPE (Eq. 2): a scalar index `t` `[B, L]` over all `3n` planes with
    /// frequencies `b^-(m-1)/(3n)`.
    pub fn temporal(planes: usize, base: f64, t: Tensor<2>) -> Self {
        let [b, l] = t.dims();
        let dev = t.device();
        let f: Vec<f32> = (0..planes).map(|m| base.powf(-(m as f64) / planes as f64) as f32).collect();
        let freq = Tensor::<2>::from_data(TensorData::new(f, [1, planes]), &dev);
        let angles = t.reshape([b * l, 1]).matmul(freq).reshape([b, l, planes]);
        Self::from_angles(angles, None)
    }

    fn from_angles(angles: Tensor<3>, mask: Option<Tensor<3>>) -> Self {
        let (mut c, mut s) = (angles.clone().cos(), angles.sin());
        if let Some(m) = mask {
            c = c * m.clone();
            s = s * m;
        }
        let cos = Tensor::cat(vec![c.clone(), c], 2).unsqueeze_dim::<4>(1);
        let sin = Tensor::cat(vec![s.clone(), s], 2).unsqueeze_dim::<4>(1);
        Self { cos, sin }
    }

    /// Rotates `x` `[B, H, L, dh]`.
    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        let half = x.dims()[3] / 2;
        let x1 = x.clone().narrow(3, 0, half);
        let x2 = x.clone().narrow(3, half, half);
        let rotated = Tensor::cat(vec![x2.neg(), x1], 3);
        x * self.cos.clone() + rotated * self.sin.clone()
    }
}
