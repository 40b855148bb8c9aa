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
    /// When set, attention also rotates values by the key's pose and its output back by the
    /// query's pose (as in GTA, Miyato et al. 2023), so that what a token reads arrives
    /// expressed relative to the reader's own pose. `(cos, sin)` with the identity on the
    /// planes a token lacks (the goal's heading), where q/k rotations are zero instead.
    pub values: Option<(Tensor<4>, Tensor<4>)>,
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
        let (c0, s0) = (angles.clone().cos(), angles.sin());
        let (mut c, mut s) = (c0.clone(), s0.clone());
        let (mut vc, mut vs) = (c0, s0);
        if let Some(m) = mask {
            c = c * m.clone();
            s = s * m.clone();
            vc = vc * m.clone() + m.clone().neg().add_scalar(1.0);
            vs = vs * m;
        }
        let full = |x: Tensor<3>| Tensor::cat(vec![x.clone(), x], 2).unsqueeze_dim::<4>(1);
        Self { cos: full(c), sin: full(s), values: Some((full(vc), full(vs))) }
    }

    /// The same rotation without the value transform (the paper's attention).
    pub fn keys_only(mut self) -> Self {
        self.values = None;
        self
    }

    fn rotate_half(x: Tensor<4>) -> Tensor<4> {
        let half = x.dims()[3] / 2;
        let x1 = x.clone().narrow(3, 0, half);
        let x2 = x.narrow(3, half, half);
        Tensor::cat(vec![x2.neg(), x1], 3)
    }

    /// `x cos + rotate_half(x) sin`: the rotation by the planes' angles.
    fn rotate(x: Tensor<4>, cos: &Tensor<4>, sin: &Tensor<4>) -> Tensor<4> {
        x.clone() * cos.clone() + Self::rotate_half(x) * sin.clone()
    }

    /// Rotates values `[B, H, L, dh]` by their tokens' poses; identity without `values`.
    pub fn apply_values(&self, x: Tensor<4>) -> Tensor<4> {
        match &self.values {
            Some((c, s)) => Self::rotate(x, c, s),
            None => x,
        }
    }

    /// The inverse of [`Rotation::apply_values`] (the rotation by the negated angles).
    pub fn unapply_values(&self, x: Tensor<4>) -> Tensor<4> {
        match &self.values {
            Some((c, s)) => Self::rotate(x, c, &s.clone().neg()),
            None => x,
        }
    }

    /// Rotates `x` `[B, H, L, dh]`.
    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        Self::rotate(x, &self.cos, &self.sin)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::RopeAttention;
    use proptest::prelude::*;

    fn t3(v: Vec<f32>, s: [usize; 3]) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v, s), &crate::cpu_device())
    }

    /// Attention logits `[L, L]` of one head between rotated random q and k.
    fn logits(cfg: &PoseRopeConfig, poses: &[[f32; 3]], heading: &[f32], seed: u64) -> Vec<f32> {
        let dev = crate::cpu_device();
        let l = poses.len();
        let dh = cfg.head_dim();
        let mut rng = seed | 1;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng % 2000) as f32 / 1000.0 - 1.0
        };
        let q: Vec<f32> = (0..l * dh).map(|_| next()).collect();
        let k: Vec<f32> = (0..l * dh).map(|_| next()).collect();
        let q = Tensor::<4>::from_data(TensorData::new(q, [1, 1, l, dh]), &dev);
        let k = Tensor::<4>::from_data(TensorData::new(k, [1, 1, l, dh]), &dev);
        let pose = t3(poses.iter().flatten().copied().collect(), [1, l, 3]);
        let hh = Tensor::<2>::from_data(TensorData::new(heading.to_vec(), [1, l]), &dev);
        let r = Rotation::pose(cfg, pose, hh);
        let s = r.apply(q).matmul(r.apply(k).swap_dims(2, 3));
        s.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        #[test]
        fn logits_are_invariant_to_translating_the_world(tx in -30.0f32..30.0, ty in -30.0f32..30.0, seed in 1u64..1000) {
            let cfg = PoseRopeConfig::paper(4);
            let poses = vec![[0.5, 1.0, 0.3], [3.0, -2.0, 2.0], [-4.0, 6.5, -1.0], [1.0, 1.0, 0.0]];
            let heading = vec![1.0, 1.0, 1.0, 0.0];
            let moved: Vec<[f32; 3]> = poses.iter().map(|p| [p[0] + tx, p[1] + ty, p[2]]).collect();
            let a = logits(&cfg, &poses, &heading, seed);
            let b = logits(&cfg, &moved, &heading, seed);
            for (x, y) in a.iter().zip(&b) {
                prop_assert!((x - y).abs() < 1e-4 * (1.0 + x.abs()) * 10.0, "{} vs {}", x, y);
            }
        }
    }

    #[test]
    fn heading_is_periodic_and_goal_heading_is_ignored() {
        let cfg = PoseRopeConfig::paper(4);
        let two_pi = std::f32::consts::TAU;
        let poses = vec![[0.5, 1.0, 0.3], [3.0, -2.0, 2.0]];
        let wrapped = vec![[0.5, 1.0, 0.3 + two_pi], [3.0, -2.0, 2.0 - 2.0 * two_pi]];
        let a = logits(&cfg, &poses, &[1.0, 1.0], 7);
        let b = logits(&cfg, &wrapped, &[1.0, 1.0], 7);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-3, "{x} vs {y}");
        }
        // A token without heading: its heading value does not matter.
        let c = logits(&cfg, &[[0.5, 1.0, 0.3], [3.0, -2.0, 0.0]], &[1.0, 0.0], 7);
        let d = logits(&cfg, &[[0.5, 1.0, 0.3], [3.0, -2.0, 2.5]], &[1.0, 0.0], 7);
        for (x, y) in c.iter().zip(&d) {
            assert!((x - y).abs() < 1e-5);
        }
        // Longest wavelength for the paper's n = 16: about 120 m.
        let w = PoseRopeConfig::paper(16).longest_wavelength_m();
        assert!((w - 2.0 * std::f64::consts::PI * 0.25 * 100f64.powf(15.0 / 16.0)).abs() < 1e-9 && w > 110.0 && w < 130.0);
    }

    #[test]
    fn attention_output_is_invariant_to_context_order() {
        let dev = crate::cpu_device();
        dev.seed(3);
        let cfg = PoseRopeConfig::paper(2);
        let d = 2 * cfg.head_dim();
        let att = RopeAttention::new(d, 2, 0.0, &dev);
        let l = 5;
        let x: Vec<f32> = (0..l * d).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
        let poses: Vec<f32> = (0..l * 3).map(|i| ((i * 13 % 17) as f32) * 0.4 - 2.0).collect();
        let perm = [3usize, 0, 4, 1, 2];
        let px: Vec<f32> = perm.iter().flat_map(|&j| x[j * d..(j + 1) * d].to_vec()).collect();
        let pp: Vec<f32> = perm.iter().flat_map(|&j| poses[j * 3..j * 3 + 3].to_vec()).collect();
        let run = |x: Vec<f32>, p: Vec<f32>| {
            let xt = t3(x, [1, l, d]);
            let r = Rotation::pose(&cfg, t3(p, [1, l, 3]), Tensor::ones([1, l], &dev));
            att.forward(xt.clone(), xt, Some(&r), Some(&r), None).into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()
        };
        let a = run(x, poses);
        let b = run(px, pp);
        for (i, &j) in perm.iter().enumerate() {
            for c in 0..d {
                assert!((b[i * d + c] - a[j * d + c]).abs() < 1e-4);
            }
        }
    }

    /// With values rotated too, a whole attention layer (not only its logits) is unchanged
    /// when the world frame is translated, and the goal's missing heading stays irrelevant.
    #[test]
    fn value_rotation_keeps_attention_outputs_translation_invariant() {
        let dev = crate::cpu_device();
        dev.seed(5);
        let cfg = PoseRopeConfig::paper(2);
        let d = 2 * cfg.head_dim();
        let att = RopeAttention::new(d, 2, 0.0, &dev);
        let l = 4;
        let x: Vec<f32> = (0..l * d).map(|i| ((i * 29 % 97) as f32 / 48.0) - 1.0).collect();
        let poses = [[0.5f32, 1.0, 0.3], [3.0, -2.0, 2.0], [-4.0, 6.5, -1.0], [1.0, 1.0, 0.9]];
        let run = |shift: [f32; 3], goal_heading: f32, values: bool| {
            let mut p: Vec<f32> = poses.iter().flat_map(|q| [q[0] + shift[0], q[1] + shift[1], q[2]]).collect();
            p[l * 3 - 1] = goal_heading;
            let has = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 1.0, 1.0, 0.0], [1, l]), &dev);
            let mut r = Rotation::pose(&cfg, t3(p, [1, l, 3]), has);
            if !values {
                r = r.keys_only();
            }
            let xt = t3(x.clone(), [1, l, d]);
            att.forward(xt.clone(), xt, Some(&r), Some(&r), None).into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()
        };
        let a = run([0.0, 0.0, 0.0], 0.0, true);
        let b = run([12.5, -7.0, 0.0], 2.0, true);
        for (u, v) in a.iter().zip(&b) {
            assert!((u - v).abs() < 1e-3, "{u} vs {v}");
        }
        // Rotating values changes what is read (else the option would do nothing).
        let c = run([0.0, 0.0, 0.0], 0.0, false);
        assert!(a.iter().zip(&c).any(|(u, v)| (u - v).abs() > 1e-3));
    }
}
