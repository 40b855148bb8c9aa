//! One imitation-learning batch on the host and its loss (paper Eq. 6 plus the auxiliary
//! geodesic terms): what `pipeline::train` optimises offline and the planner node's learner
//! online. Plain slices in, so that neither caller's data structures reach the model.

use crate::burn::prelude::*;
use crate::config::SCAN_RAYS;
use crate::planner::{AuxTargets, ContextInput, QueryInput, VntPa};

/// A batch on the host, ready to become tensors.
#[derive(Clone, Debug)]
pub struct HostBatch {
    pub b: usize,
    pub n: usize,
    pub q: usize,
    pub tokens: Vec<f32>,
    pub poses: Vec<f32>,
    pub order: Vec<f32>,
    pub pad: Vec<bool>,
    pub goal: Vec<f32>,
    pub robot: Vec<f32>,
    pub features: Vec<f32>,
    pub actions: Vec<i64>,
    pub horizon: usize,
    /// Auxiliary targets (geodesic / 10 m) and weights, `[B, N]` and `[B, Q]`.
    pub kf_geo: Vec<f32>,
    pub kf_w: Vec<f32>,
    pub q_geo: Vec<f32>,
    pub q_w: Vec<f32>,
    /// Scan targets / range `[B, Q, SCAN_RAYS]` and weights `[B, Q]`.
    pub q_scan: Vec<f32>,
    pub q_scan_w: Vec<f32>,
}

impl HostBatch {
    /// `b` contexts of `n` keyframes (`per` floats of tokens each), all padding, and `q`
    /// queries of `h` actions each, every target and weight zero: what a batch is filled into.
    pub fn zeros(b: usize, n: usize, q: usize, h: usize, per: usize) -> Self {
        HostBatch {
            b,
            n,
            q,
            tokens: vec![0.0; b * n * per],
            poses: vec![0.0; b * n * 3],
            order: vec![0.0; b * n],
            pad: vec![true; b * n],
            goal: vec![0.0; b * 2],
            robot: vec![0.0; b * q * 3],
            features: vec![0.0; b * q * 3],
            actions: vec![0; b * q * h],
            horizon: h,
            kf_geo: vec![0.0; b * n],
            kf_w: vec![0.0; b * n],
            q_geo: vec![0.0; b * q],
            q_w: vec![0.0; b * q],
            q_scan: vec![0.0; b * q * SCAN_RAYS],
            q_scan_w: vec![0.0; b * q],
        }
    }

    /// Keyframes of context `c` (its unpadded length).
    pub fn context_len(&self, c: usize) -> usize {
        self.pad[c * self.n..(c + 1) * self.n].iter().filter(|&&p| !p).count()
    }

    /// The contexts `ids` of this batch as a batch of their own, padded only to the longest of
    /// them. Padded keyframes are masked everywhere, so a context's outputs do not depend on
    /// how far it is padded (up to float summation order).
    pub fn group(&self, ids: &[usize]) -> HostBatch {
        let n = ids.iter().map(|&c| self.context_len(c)).max().unwrap_or(1).max(1);
        let per = self.tokens.len() / (self.b * self.n).max(1);
        let (q, h, r) = (self.q, self.horizon, SCAN_RAYS);
        let ctx = |v: &[f32], w: usize| -> Vec<f32> { ids.iter().flat_map(|&c| v[c * self.n * w..(c * self.n + n) * w].iter().copied()).collect() };
        let per_q = |v: &[f32], w: usize| -> Vec<f32> { ids.iter().flat_map(|&c| v[c * q * w..(c + 1) * q * w].iter().copied()).collect() };
        HostBatch {
            b: ids.len(),
            n,
            q,
            tokens: ctx(&self.tokens, per),
            poses: ctx(&self.poses, 3),
            order: ctx(&self.order, 1),
            pad: ids.iter().flat_map(|&c| self.pad[c * self.n..c * self.n + n].iter().copied()).collect(),
            goal: ids.iter().flat_map(|&c| self.goal[c * 2..c * 2 + 2].iter().copied()).collect(),
            robot: per_q(&self.robot, 3),
            features: per_q(&self.features, 3),
            actions: ids.iter().flat_map(|&c| self.actions[c * q * h..(c + 1) * q * h].iter().copied()).collect(),
            horizon: h,
            kf_geo: ctx(&self.kf_geo, 1),
            kf_w: ctx(&self.kf_w, 1),
            q_geo: per_q(&self.q_geo, 1),
            q_w: per_q(&self.q_w, 1),
            q_scan: per_q(&self.q_scan, r),
            q_scan_w: per_q(&self.q_scan_w, 1),
        }
    }

    /// This part's [`PartShare`] of `whole`, the batch it was grouped from. Each auxiliary
    /// term is a weighted mean divided by its weights' sum (at least 1); rescaled by the
    /// part's sum over the whole's, the parts' terms add up to the whole's term.
    pub fn share(&self, whole: &HostBatch) -> PartShare {
        // A normaliser is the weights' sum times `per` (the scan's rays), at least 1.
        let norm = |part: &[f32], all: &[f32], per: f64| {
            let n = |w: &[f32]| (w.iter().sum::<f32>() as f64 * per).max(1.0);
            n(part) / n(all)
        };
        PartShare {
            actions: self.b as f64 / whole.b as f64,
            map: norm(&self.kf_w, &whole.kf_w, 1.0),
            query: norm(&self.q_w, &whole.q_w, 1.0),
            scan: norm(&self.q_scan_w, &whole.q_scan_w, SCAN_RAYS as f64),
        }
    }

    /// Splits the batch into at most `k` groups of consecutive lengths (shortest first), cut
    /// where the costliest group is cheapest: a group costs its contexts times its padded
    /// length, and the groups run side by side, so the step waits for the costliest one.
    pub fn split_by_length(&self, k: usize) -> Vec<HostBatch> {
        let len: Vec<usize> = (0..self.b).map(|c| self.context_len(c)).collect();
        let mut ids: Vec<usize> = (0..self.b).collect();
        ids.sort_by_key(|&c| (len[c], c));
        let lens: Vec<usize> = ids.iter().map(|&c| len[c].max(1)).collect();
        balanced_cuts(&lens, k).windows(2).map(|w| self.group(&ids[w[0]..w[1]])).collect()
    }

    /// Consumes the batch: its buffers move into the tensors instead of being copied.
    pub fn tensors(self, dev: &Device, tokens: usize, dim: usize) -> (ContextInput, QueryInput, Tensor<2, Int>, AuxTargets) {
        let (b, n, q) = (self.b, self.n, self.q);
        let ctx = ContextInput {
            tokens: Tensor::from_data(TensorData::new(self.tokens, [b * n, tokens, dim]), dev),
            poses: Tensor::from_data(TensorData::new(self.poses, [b, n, 3]), dev),
            order: Tensor::from_data(TensorData::new(self.order, [b, n]), dev),
            pad: Tensor::from_data(TensorData::new(self.pad, [b, n]), dev),
            goal: Tensor::from_data(TensorData::new(self.goal, [b, 2]), dev),
        };
        let qi = QueryInput {
            robot: Tensor::from_data(TensorData::new(self.robot, [b, q, 3]), dev),
            features: Tensor::from_data(TensorData::new(self.features, [b, q, 3]), dev),
        };
        let actions = Tensor::from_data(TensorData::new(self.actions, [b * q, self.horizon]), dev);
        let aux = AuxTargets {
            map: Tensor::from_data(TensorData::new(self.kf_geo, [b, n]), dev),
            map_weight: Tensor::from_data(TensorData::new(self.kf_w, [b, n]), dev),
            query: Tensor::from_data(TensorData::new(self.q_geo, [b, q]), dev),
            query_weight: Tensor::from_data(TensorData::new(self.q_w, [b, q]), dev),
            scan: Tensor::from_data(TensorData::new(self.q_scan, [b, q, SCAN_RAYS]), dev),
            scan_weight: Tensor::from_data(TensorData::new(self.q_scan_w, [b, q]), dev),
        };
        (ctx, qi, actions, aux)
    }
}

/// Cut points `0 = c_0 < c_1 < ... < c_g = len` of ascending `lens` into at most `k` runs,
/// minimising the largest `(c_i+1 - c_i) * lens[c_i+1 - 1]` (ties: the earliest cuts).
fn balanced_cuts(lens: &[usize], k: usize) -> Vec<usize> {
    let b = lens.len();
    let k = k.clamp(1, b.max(1));
    if b == 0 {
        return vec![0];
    }
    let cost = |i: usize, j: usize| (j - i) * lens[j - 1];
    // best[g][j]: the least worst cost of the first j lengths in g runs, and its last cut.
    let mut best = vec![vec![(usize::MAX, 0); b + 1]; k + 1];
    best[0][0] = (0, 0);
    for g in 1..=k {
        for j in g..=b {
            for i in (g - 1)..j {
                let prev = best[g - 1][i].0;
                if prev == usize::MAX {
                    continue;
                }
                let c = prev.max(cost(i, j));
                if c < best[g][j].0 {
                    best[g][j] = (c, i);
                }
            }
        }
    }
    // Fewer runs only where more would not lower the cost.
    let g = (1..=k).min_by_key(|&g| (best[g][b].0, g)).unwrap_or(1);
    let mut cuts = vec![b];
    let (mut g, mut j) = (g, b);
    while g > 0 {
        j = best[g][j].1;
        cuts.push(j);
        g -= 1;
    }
    cuts.reverse();
    cuts
}

/// The loss of one training batch, and what is logged of it.
pub struct StepLoss {
    /// Eq. 6 plus `aux_weight` times the auxiliary losses: what is differentiated.
    pub loss: Tensor<1>,
    /// Eq. 6 alone, logged as the run's loss so that runs with and without aux heads compare.
    pub cross_entropy: f32,
    pub aux: f32,
    pub accuracy: f32,
}

/// How a part of a batch weighs its losses so that the parts' sum is the whole batch's loss:
/// each mean is rescaled from the part's normaliser to the batch's (see [`HostBatch::share`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartShare {
    /// Of Eq. 6's actions (a context's share of the contexts: each has Q x H).
    pub actions: f64,
    /// Of the weights of the keyframe geodesic, query geodesic and scan targets.
    pub map: f64,
    pub query: f64,
    pub scan: f64,
}

/// The forward pass of a training step: one goal-aware context per goal, read by all its
/// queries, teacher-forced decoding, Eq. 6 and the auxiliary losses. With a `share`, the batch
/// is one part of a step's batch and every loss is rescaled to its share of that batch.
pub fn step_loss(
    model: &VntPa,
    ctx: &ContextInput,
    q: &QueryInput,
    actions: Tensor<2, Int>,
    aux: &AuxTargets,
    aux_weight: f64,
    share: Option<PartShare>,
) -> StepLoss {
    let gc = model.goal_context(ctx);
    let z = model.read(&gc, q);
    let [b, nq, d] = z.dims();
    let aux_loss = match share {
        None => model.aux_loss(&gc, &z, aux),
        Some(s) => {
            let t = model.aux_terms(&gc, &z, aux);
            [t.map.map(|m| m.mul_scalar(s.map)), t.query.map(|m| m.mul_scalar(s.query)), t.scan.map(|m| m.mul_scalar(s.scan))]
                .into_iter()
                .flatten()
                .reduce(|a, b| a + b)
        }
    };
    let logits = model.decode_teacher(z.reshape([b * nq, d]), actions.clone());
    let [n, h, _] = logits.dims();
    let logp = crate::burn::tensor::activation::log_softmax(logits.clone(), 2);
    let mut ce = logp.gather(2, actions.clone().reshape([n, h, 1])).mean().neg();
    if let Some(s) = share {
        ce = ce.mul_scalar(s.actions);
    }
    let cross_entropy = ce.clone().into_scalar::<f32>();
    let (loss, aux) = match aux_loss {
        Some(a) => {
            let av = a.clone().into_scalar::<f32>();
            (ce + a.mul_scalar(aux_weight), av)
        }
        None => (ce, 0.0),
    };
    let accuracy = model.accuracy(logits.detach(), actions) * share.map_or(1.0, |s| s.actions as f32);
    StepLoss { loss, cross_entropy, aux, accuracy }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A batch of contexts with `lens` keyframes, padded to the longest; every value names
    /// its context so that a regrouping can be checked.
    fn batch(lens: &[usize]) -> HostBatch {
        let (b, n, q, h, per) = (lens.len(), *lens.iter().max().unwrap(), 2, 3, 4);
        let mut hb = HostBatch {
            b,
            n,
            q,
            tokens: vec![0.0; b * n * per],
            poses: vec![0.0; b * n * 3],
            order: vec![0.0; b * n],
            pad: vec![true; b * n],
            goal: (0..b * 2).map(|i| (i / 2) as f32).collect(),
            robot: (0..b * q * 3).map(|i| (i / (q * 3)) as f32).collect(),
            features: (0..b * q * 3).map(|i| (i / (q * 3)) as f32).collect(),
            actions: (0..b * q * h).map(|i| (i / (q * h)) as i64).collect(),
            horizon: h,
            kf_geo: vec![0.0; b * n],
            kf_w: vec![0.0; b * n],
            q_geo: (0..b * q).map(|i| (i / q) as f32).collect(),
            q_w: vec![1.0; b * q],
            q_scan: (0..b * q * SCAN_RAYS).map(|i| (i / (q * SCAN_RAYS)) as f32).collect(),
            q_scan_w: vec![1.0; b * q],
        };
        for (c, &len) in lens.iter().enumerate() {
            for j in 0..len {
                let k = c * n + j;
                hb.pad[k] = false;
                hb.order[k] = j as f32;
                hb.kf_geo[k] = c as f32;
                hb.kf_w[k] = 1.0;
                hb.tokens[k * per..(k + 1) * per].fill(c as f32 + 0.5);
                hb.poses[k * 3..k * 3 + 3].fill(c as f32);
            }
        }
        hb
    }

    #[test]
    fn groups_are_contexts_by_length_padded_to_their_own_longest() {
        let hb = batch(&[7, 2, 5, 3, 9]);
        let groups = hb.split_by_length(2);
        // Shortest first, 2 3 5 | 7 9 costs max(3 x 5, 2 x 9) = 18, against 28 for
        // 2 3 5 7 | 9 and 27 for 2 3 | 5 7 9.
        assert_eq!(groups.iter().map(|g| (g.b, g.n)).collect::<Vec<_>>(), vec![(3, 5), (2, 9)]);
        let ids = [vec![1, 3, 2], vec![0, 4]];
        for (g, ids) in groups.iter().zip(&ids) {
            for (i, &c) in ids.iter().enumerate() {
                let len = [7, 2, 5, 3, 9][c];
                let pad = &g.pad[i * g.n..(i + 1) * g.n];
                assert_eq!(pad.iter().filter(|&&p| !p).count(), len, "context {c} keeps its keyframes");
                assert!(pad[..len].iter().all(|&p| !p) && pad[len..].iter().all(|&p| p));
                assert!(g.tokens[i * g.n * 4..(i * g.n + len) * 4].iter().all(|&t| t == c as f32 + 0.5));
                assert!(g.poses[i * g.n * 3..(i * g.n + len) * 3].iter().all(|&p| p == c as f32));
                assert_eq!(&g.goal[i * 2..i * 2 + 2], &[c as f32, c as f32]);
                assert!(g.actions[i * 6..(i + 1) * 6].iter().all(|&a| a == c as i64));
                assert!(g.q_scan[i * 2 * SCAN_RAYS..(i + 1) * 2 * SCAN_RAYS].iter().all(|&s| s == c as f32));
                assert!(g.robot[i * 6..(i + 1) * 6].iter().all(|&r| r == c as f32));
            }
            assert_eq!(g.tokens.len(), g.b * g.n * 4);
            assert_eq!(g.q_geo.len(), g.b * g.q);
        }
        // More workers than contexts: one context each, none empty.
        assert_eq!(batch(&[4, 1]).split_by_length(5).iter().map(|g| g.b).collect::<Vec<_>>(), vec![1, 1]);
        assert_eq!(batch(&[4, 1, 2]).split_by_length(1)[0].n, 4);
        // Equal lengths: two halves.
        assert_eq!(balanced_cuts(&[5, 5, 5, 5], 2), vec![0, 2, 4]);
        // One long context: it runs alone, the rest together.
        assert_eq!(balanced_cuts(&[1, 1, 1, 1, 1, 1, 1, 50], 2), vec![0, 7, 8]);
        assert_eq!(balanced_cuts(&[3, 4, 6, 8], 3), vec![0, 2, 3, 4]);
        assert_eq!(balanced_cuts(&[], 2), vec![0]);
    }

    #[test]
    fn parts_of_a_batch_share_its_losses_exactly() {
        let mut hb = batch(&[7, 2, 5, 3, 9]);
        hb.kf_w.iter_mut().step_by(3).for_each(|w| *w = 0.0);
        hb.q_w[0] = 0.0;
        let parts = hb.split_by_length(3);
        let sum = |f: fn(&PartShare) -> f64| parts.iter().map(|p| f(&p.share(&hb))).sum::<f64>();
        for (name, total) in [("actions", sum(|s| s.actions)), ("map", sum(|s| s.map)), ("query", sum(|s| s.query)), ("scan", sum(|s| s.scan))] {
            assert!((total - 1.0).abs() < 1e-9, "{name} shares sum to {total}");
        }
    }
}
