//! VNT-PA in the stack: the spatial context grows with every keyframe embedding received;
//! each goal request is answered with an action chunk planned from the robot's latest pose.
//! The goal-aware context is computed once per (goal, context size) and reused for every
//! query while neither changes (paper Sec. III-D).

use models::burn::prelude::*;
use models::planner::{query_features, ContextInput, GoalContext, QueryInput, VntPa};

pub struct PlannerCore {
    model: VntPa,
    dev: Device,
    tokens: usize,
    dim: usize,
    poses: Vec<[f32; 3]>,
    features: Vec<f32>,
    frame_seqs: Vec<u64>,
    cached: Option<(u64, [f64; 2], usize, GoalContext)>,
    /// Goal-aware contexts computed (for tests and logs).
    pub contexts_built: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("embedding of {got} floats, the planner takes {tokens} tokens x {dim}")]
    EmbeddingSize { got: usize, tokens: usize, dim: usize },
    #[error("the spatial context is empty: no keyframe embedding received yet")]
    EmptyContext,
}

impl PlannerCore {
    pub fn new(model: VntPa, dev: Device, tokens: usize) -> Self {
        let dim = model.config.d_token;
        Self { model, dev, tokens, dim, poses: vec![], features: vec![], frame_seqs: vec![], cached: None, contexts_built: 0 }
    }

    pub fn context_len(&self) -> usize {
        self.poses.len()
    }

    /// Adds one keyframe (the camera frame's sequence number, its pose `x, y, heading` and
    /// its patch tokens) to the context.
    pub fn add_keyframe(&mut self, frame_seq: u64, pose: [f32; 3], tokens: &[f32]) -> Result<(), PlanError> {
        if tokens.len() != self.tokens * self.dim {
            return Err(PlanError::EmbeddingSize { got: tokens.len(), tokens: self.tokens, dim: self.dim });
        }
        self.poses.push(pose);
        self.features.extend_from_slice(tokens);
        self.frame_seqs.push(frame_seq);
        Ok(())
    }

    /// Keeps only the keyframes of camera frames `1..=last_seq` (the exploration), dropping
    /// views the robot took since. Returns how many were dropped.
    pub fn keep_frames_up_to(&mut self, last_seq: u64) -> usize {
        let per = self.tokens * self.dim;
        let keep: Vec<usize> = (0..self.poses.len()).filter(|&i| self.frame_seqs[i] <= last_seq).collect();
        let dropped = self.poses.len() - keep.len();
        if dropped > 0 {
            self.poses = keep.iter().map(|&i| self.poses[i]).collect();
            self.features = keep.iter().flat_map(|&i| self.features[i * per..(i + 1) * per].to_vec()).collect();
            self.frame_seqs = keep.iter().map(|&i| self.frame_seqs[i]).collect();
            self.cached = None;
        }
        dropped
    }

    fn goal_context(&mut self, goal_id: u64, goal: [f64; 2]) -> Result<GoalContext, PlanError> {
        let n = self.poses.len();
        if n == 0 {
            return Err(PlanError::EmptyContext);
        }
        if let Some((id, g, len, gc)) = &self.cached {
            if *id == goal_id && *g == goal && *len == n {
                return Ok(gc.clone());
            }
        }
        let dev = &self.dev;
        let ctx = ContextInput {
            tokens: Tensor::from_data(TensorData::new(self.features.clone(), [n, self.tokens, self.dim]), dev),
            poses: Tensor::from_data(TensorData::new(self.poses.iter().flatten().copied().collect::<Vec<f32>>(), [1, n, 3]), dev),
            order: Tensor::from_data(TensorData::new((0..n).map(|i| i as f32).collect::<Vec<f32>>(), [1, n]), dev),
            pad: Tensor::from_data(TensorData::new(vec![false; n], [1, n]), dev),
            goal: Tensor::from_data(TensorData::new(vec![goal[0] as f32, goal[1] as f32], [1, 2]), dev),
        };
        let gc = self.model.goal_context(&ctx);
        self.contexts_built += 1;
        self.cached = Some((goal_id, goal, n, gc.clone()));
        Ok(gc)
    }

    /// The next chunk of H actions (indices of `sim::Action`) from `robot` towards `goal`.
    pub fn plan(&mut self, goal_id: u64, goal: [f64; 2], robot: [f64; 3]) -> Result<Vec<u8>, PlanError> {
        let gc = self.goal_context(goal_id, goal)?;
        let f = query_features(robot, goal);
        let q = QueryInput {
            robot: Tensor::from_data(TensorData::new(vec![robot[0] as f32, robot[1] as f32, robot[2] as f32], [1, 1, 3]), &self.dev),
            features: Tensor::from_data(TensorData::new(f.to_vec(), [1, 1, 3]), &self.dev),
        };
        let z = self.model.read(&gc, &q);
        let d = z.dims()[2];
        let chunk = self.model.decode_greedy(z.reshape([1, d]));
        Ok(chunk.into_iter().next().unwrap_or_default().into_iter().map(|a| a as u8).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core() -> PlannerCore {
        let dev = models::cpu_device();
        let cfg = models::planner::PlannerConfig { l_map: 1, l_read: 1, ..models::planner::PlannerConfig::cpu() };
        PlannerCore::new(VntPa::new(&cfg, &dev), dev, 256)
    }

    #[test]
    fn plans_need_context_and_reuse_the_goal_context() {
        let mut p = core();
        assert!(matches!(p.plan(1, [1.0, 1.0], [0.0, 0.0, 0.0]), Err(PlanError::EmptyContext)));
        assert!(matches!(p.add_keyframe(1, [0.0; 3], &[0.0; 5]), Err(PlanError::EmbeddingSize { got: 5, .. })));
        p.add_keyframe(1, [0.0, 0.0, 0.0], &vec![0.1; 256 * 32]).expect("keyframe");
        let a = p.plan(1, [2.0, 0.0], [0.0, 0.0, 0.0]).expect("plan");
        assert_eq!(a.len(), 8);
        assert!(a.iter().all(|&x| x < 4));
        // Same goal, same context: no new goal-aware context. Same query: same chunk.
        let b = p.plan(1, [2.0, 0.0], [0.0, 0.0, 0.0]).expect("plan");
        assert_eq!((a.clone(), p.contexts_built), (b, 1));
        // A new keyframe or a new goal rebuilds it.
        p.add_keyframe(7, [1.0, 0.0, 0.0], &vec![0.2; 256 * 32]).expect("keyframe");
        p.plan(1, [2.0, 0.0], [0.5, 0.0, 0.0]).expect("plan");
        p.plan(2, [2.0, 1.0], [0.5, 0.0, 0.0]).expect("plan");
        assert_eq!(p.contexts_built, 3);
        // Dropping the robot's own views restores the exploration context and its plan.
        assert_eq!(p.keep_frames_up_to(5), 1);
        assert_eq!(p.context_len(), 1);
        assert_eq!(p.plan(1, [2.0, 0.0], [0.0, 0.0, 0.0]).expect("plan"), a);
    }
}
