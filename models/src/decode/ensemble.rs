//! Test-time rotation ensemble.
//!
//! Pose RoPE makes the planner exactly invariant to translations of the world frame, but
//! invariance to its rotations is only learned, from training's augmentation of the whole
//! world frame by gamma ~ U[0, 2 pi) (paper Sec. III-E). So the same scene, seen in world
//! frames rotated by different angles, gives slightly different action distributions, and
//! their errors are partly independent. The ensemble plans in `copies` frames rotated by
//! `2 pi k / copies` about the world origin (copy 0 is the frame itself) and decodes each
//! chunk from the mean of the copies' log-probabilities ([`VntPa::decode_ensemble`]).
//! Nothing but the frame changes: the same weights, keyframes, goal and robot pose.
//!
//! The keyframes are summarized once and the summaries shared by every copy; the map and
//! read-out blocks run `copies` times.

use crate::planner::{ContextInput, GoalContext, QueryInput, VntPa};
use burn::prelude::*;

/// The ensemble size the planner node and `vnt eval` use unless told otherwise.
pub const DEFAULT_COPIES: usize = 1;

/// The angles of the ensemble's frames: `2 pi k / copies`, k = 0..copies.
pub fn angles(copies: usize) -> Vec<f64> {
    let copies = copies.max(1);
    (0..copies).map(|k| std::f64::consts::TAU * k as f64 / copies as f64).collect()
}

/// `[B, M, C]` points or poses (x, y first; with C = 3 the heading third) seen in each of
/// `copies` rotated frames: `[B * copies, M, C]`, the copies of each batch row together.
pub fn rotate(points: Tensor<3>, copies: usize) -> Tensor<3> {
    let [b, m, c] = points.dims();
    if copies <= 1 {
        return points;
    }
    let dev = points.device();
    let gammas = angles(copies);
    let (cos, sin): (Vec<f32>, Vec<f32>) = gammas.iter().map(|g| (g.cos() as f32, g.sin() as f32)).unzip();
    let col = |v: Vec<f32>| Tensor::<4>::from_data(TensorData::new(v, [1, copies, 1, 1]), &dev);
    let (cos, sin) = (col(cos), col(sin));
    let p = points.reshape([b, 1, m, c]).expand([b, copies, m, c]);
    let x = p.clone().narrow(3, 0, 1);
    let y = p.clone().narrow(3, 1, 1);
    let mut parts = vec![x.clone() * cos.clone() - y.clone() * sin.clone(), x * sin + y * cos];
    if c > 2 {
        parts.push(p.clone().narrow(3, 2, 1) + col(gammas.iter().map(|&g| g as f32).collect()));
    }
    if c > 3 {
        parts.push(p.narrow(3, 3, c - 3));
    }
    Tensor::cat(parts, 3).reshape([b * copies, m, c])
}

/// `[B, N]` with every batch row repeated `copies` times in place: `[B * copies, N]`.
fn repeat_rows<K: burn::tensor::kind::Basic>(t: Tensor<2, K>, copies: usize) -> Tensor<2, K> {
    let [b, n] = t.dims();
    t.reshape([b, 1, n]).expand([b, copies, n]).reshape([b * copies, n])
}

impl VntPa {
    /// The goal-aware contexts of `ctx` in the ensemble's `copies` frames, `B * copies`
    /// of them (the copies of each context together), with their read-out keys and values
    /// cached ([`VntPa::with_read_cache`]): what a planner keeps for every query of a goal.
    /// One copy is [`VntPa::goal_context`].
    pub fn goal_context_ensemble(&self, ctx: &ContextInput, copies: usize) -> GoalContext {
        if copies <= 1 {
            return self.with_read_cache(self.goal_context(ctx));
        }
        let [b, n, _] = ctx.poses.dims();
        let d = self.config.d_model;
        let e = self.summarize_context(ctx).reshape([b, 1, n, d]).expand([b, copies, n, d]).reshape([b * copies, n, d]);
        let rotated = ContextInput {
            // Already summarized: `goal_context_from` does not read them.
            tokens: ctx.tokens.clone(),
            poses: rotate(ctx.poses.clone(), copies),
            order: repeat_rows(ctx.order.clone(), copies),
            pad: repeat_rows(ctx.pad.clone(), copies),
            goal: rotate(ctx.goal.clone().reshape([b, 1, 2]), copies).reshape([b * copies, 2]),
        };
        self.with_read_cache(self.goal_context_from(e, &rotated))
    }

    /// The read-outs of `q` against contexts from [`VntPa::goal_context_ensemble`], as
    /// `[B * Q * copies, d]` rows, the copies of each query together: the layout
    /// [`VntPa::decode_ensemble`] takes.
    pub fn read_ensemble(&self, gc: &GoalContext, q: &QueryInput, copies: usize) -> Tensor<2> {
        let [b, nq, c] = q.features.dims();
        let copies = copies.max(1);
        // The query features are in the robot's frame: the same in every world frame.
        let rq = QueryInput {
            robot: rotate(q.robot.clone(), copies),
            features: q.features.clone().reshape([b, 1, nq, c]).expand([b, copies, nq, c]).reshape([b * copies, nq, c]),
        };
        let z = self.read(gc, &rq);
        let d = z.dims()[2];
        z.reshape([b, copies, nq, d]).swap_dims(1, 2).reshape([b * nq * copies, d])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;
    use crate::decode::DecodeGuard;

    fn scene(dev: &Device, cfg: &PlannerConfig) -> (ContextInput, QueryInput) {
        let n = 5;
        let t = crate::encoder::GRID * crate::encoder::GRID;
        let tokens = Tensor::<3>::random([n, t, cfg.d_token], burn::tensor::Distribution::Normal(0.0, 1.0), dev);
        let poses: Vec<f32> = (0..n).flat_map(|i| [i as f32 * 0.7 - 1.0, (i as f32 * 1.3).sin() * 2.0, i as f32 * 0.9]).collect();
        let ctx = ContextInput {
            tokens,
            poses: Tensor::from_data(TensorData::new(poses, [1, n, 3]), dev),
            order: Tensor::from_data(TensorData::new((0..n).map(|i| i as f32).collect::<Vec<f32>>(), [1, n]), dev),
            pad: Tensor::from_data(TensorData::new(vec![false; n], [1, n]), dev),
            goal: Tensor::from_data(TensorData::new(vec![2.5f32, -1.0], [1, 2]), dev),
        };
        let robot = [0.3f64, 0.4, 1.0];
        let f = crate::planner::query_features(robot, [2.5, -1.0]);
        let q = QueryInput {
            robot: Tensor::from_data(TensorData::new(robot.iter().map(|&v| v as f32).collect::<Vec<f32>>(), [1, 1, 3]), dev),
            features: Tensor::from_data(TensorData::new(f.to_vec(), [1, 1, 3]), dev),
        };
        (ctx, q)
    }

    #[test]
    fn rotation_turns_points_and_headings_by_each_angle() {
        let dev = crate::cpu_device();
        let p = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 0.0, 0.5, 0.0, 2.0, -0.5], [1, 2, 3]), &dev);
        let r: Vec<f32> = rotate(p, 4).into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
        let pi = std::f32::consts::PI;
        #[rustfmt::skip]
        let want = [
            1.0, 0.0, 0.5, 0.0, 2.0, -0.5,                     // 0
            0.0, 1.0, 0.5 + pi / 2.0, -2.0, 0.0, -0.5 + pi / 2.0, // 90 degrees
            -1.0, 0.0, 0.5 + pi, 0.0, -2.0, -0.5 + pi,           // 180
            0.0, -1.0, 0.5 + 1.5 * pi, 2.0, 0.0, -0.5 + 1.5 * pi, // 270
        ];
        assert_eq!(r.len(), want.len());
        for (i, (a, b)) in r.iter().zip(want).enumerate() {
            assert!((a - b).abs() < 1e-5, "element {i}: {a} vs {b}");
        }
        // Points without a heading only turn.
        let g = Tensor::<3>::from_data(TensorData::new(vec![3.0f32, 4.0], [1, 1, 2]), &dev);
        let r: Vec<f32> = rotate(g, 2).into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
        assert!(r.iter().zip([3.0, 4.0, -3.0, -4.0]).all(|(a, b)| (a - b).abs() < 1e-5), "{r:?}");
    }

    #[test]
    fn one_copy_is_the_plain_planner_and_each_copy_is_its_rotated_frame() {
        let dev = crate::cpu_device();
        let cfg = PlannerConfig { l_map: 1, l_read: 1, ..PlannerConfig::cpu_rv() };
        let m = VntPa::new(&cfg, &dev);
        let (ctx, q) = scene(&dev, &cfg);
        let plain = m.read(&m.goal_context(&ctx), &q).reshape([1, cfg.d_model]);
        let one = m.read_ensemble(&m.goal_context_ensemble(&ctx, 1), &q, 1);
        assert!((plain.clone() - one).abs().max().into_scalar::<f32>() < 1e-6);
        assert_eq!(m.decode_ensemble(plain.clone(), DecodeGuard::default(), 1), m.decode_greedy(plain.clone()));

        // Copy k of the ensemble is the planner run on the scene rotated by hand.
        let copies = 3;
        let z = m.read_ensemble(&m.goal_context_ensemble(&ctx, copies), &q, copies);
        assert_eq!(z.dims(), [copies, cfg.d_model]);
        for (k, g) in angles(copies).into_iter().enumerate() {
            let turn = |p: Tensor<3>| {
                let v: Vec<f32> = p.clone().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
                let [b, n, c] = p.dims();
                let (cg, sg) = (g.cos() as f32, g.sin() as f32);
                let out: Vec<f32> = v
                    .chunks(c)
                    .flat_map(|r| {
                        let mut o = vec![cg * r[0] - sg * r[1], sg * r[0] + cg * r[1]];
                        if c > 2 {
                            o.push(r[2] + g as f32);
                        }
                        o
                    })
                    .collect();
                Tensor::<3>::from_data(TensorData::new(out, [b, n, c]), &dev)
            };
            let rctx = ContextInput { poses: turn(ctx.poses.clone()), goal: turn(ctx.goal.clone().reshape([1, 1, 2])).reshape([1, 2]), ..ctx.clone() };
            let rq = QueryInput { robot: turn(q.robot.clone()), features: q.features.clone() };
            let zk = m.read(&m.goal_context(&rctx), &rq).reshape([1, cfg.d_model]);
            let diff = (z.clone().narrow(0, k, 1) - zk).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-4, "copy {k}: {diff}");
        }
        // The ensemble decodes one chunk per group of copies.
        let chunks = m.decode_ensemble(z, DecodeGuard::default(), copies);
        assert_eq!(chunks.len(), 1);
        assert_eq!(chunks[0].len(), cfg.horizon);
    }

    #[test]
    fn ensemble_decoding_follows_the_mean_log_probability() {
        let dev = crate::cpu_device();
        let cfg = PlannerConfig { l_map: 1, l_read: 1, ..PlannerConfig::cpu() };
        let m = VntPa::new(&cfg, &dev);
        // Identical copies: the mean is each copy's own distribution, so the chunk is the
        // greedy chunk of one copy.
        let z = Tensor::<2>::random([3, cfg.d_model], burn::tensor::Distribution::Normal(0.0, 3.0), &dev);
        let tripled = z.clone().reshape([3, 1, cfg.d_model]).expand([3, 4, cfg.d_model]).reshape([12, cfg.d_model]);
        assert_eq!(m.decode_ensemble(tripled, DecodeGuard::default(), 4), m.decode_greedy(z.clone()));
        // Two different copies: the first action is the argmax of their mean log-probability.
        let pair = z.narrow(0, 0, 2);
        let lp = burn::tensor::activation::log_softmax(
            m.head.forward(
                m.gru.forward(m.action_embed.forward(Tensor::<2, Int>::full([2, 1], crate::config::START_TOKEN, &dev)).squeeze_dim::<2>(1), pair.clone()),
            ),
            1,
        );
        let mean: Vec<f32> = lp.mean_dim(0).into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
        let best = (0..mean.len()).max_by(|&a, &b| mean[a].total_cmp(&mean[b])).unwrap();
        assert_eq!(m.decode_ensemble(pair, DecodeGuard::default(), 2)[0][0], best);
    }
}
