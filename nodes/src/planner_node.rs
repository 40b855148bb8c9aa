//! VNT-PA in the stack: the spatial context grows with every keyframe embedding received;
//! each goal request is answered with an action chunk planned from the robot's latest pose.
//! The goal-aware context is computed once per (goal, context size) and reused for every
//! query while neither changes (paper Sec. III-D).

use crate::learner::ContextSnapshot;
use models::burn::prelude::*;
use models::decode::beam::Decoding;
use models::decode::{DecodeGuard, LoopGuard};
use models::planner::{query_features, ContextInput, GoalContext, QueryInput, VntPa};
use std::collections::VecDeque;
use std::sync::Arc;

pub struct PlannerCore {
    model: VntPa,
    dev: Device,
    tokens: usize,
    dim: usize,
    // Shared with the learner's labelled queries (`ContextSnapshot`): a change copies them
    // only while a snapshot still holds the old context.
    poses: Arc<Vec<[f32; 3]>>,
    features: Arc<Vec<f32>>,
    frame_seqs: Vec<u64>,
    /// (goal id, goal, context size, ensemble size) and the goal-aware context(s).
    cached: Option<(u64, [f64; 2], usize, usize, GoalContext)>,
    /// Goal-aware contexts computed (for tests and logs).
    pub contexts_built: usize,
    /// A goal farther than this from every keyframe lies outside what the robot has seen:
    /// the planner reports it instead of guessing (the validation goals are at most 5.6 m
    /// from their nearest keyframe).
    pub max_goal_distance_m: f64,
    /// Decode under `DecodeGuard` (as `vnt eval` does by default): loops broken, STOP masked
    /// where the goal is out of reach.
    pub decode_guard: bool,
    /// Greedy decoding, a rotation ensemble (`models::decode::ensemble`) or a beam (`models::decode::beam`).
    pub decoding: Decoding,
    /// The query poses of the current goal, for the loop rule.
    loops: Option<(u64, [f64; 2], LoopGuard)>,
    /// The last request answered by [`PlannerCore::answer`] and its chunk.
    answered: Option<(Request, Vec<u8>)>,
    /// Requests answered again from `answered` (for tests and logs).
    pub repeated_requests: usize,
    /// The context each recent request was planned in, by (goal id, request number), so that
    /// a teacher's label of the request trains with what the planner saw.
    asked: VecDeque<(u64, u64, ContextSnapshot)>,
    /// Weight updates taken (`swap_model`).
    pub weight_updates: usize,
}

/// Requests whose contexts are kept for labels that arrive later.
const ASKED: usize = 4096;

/// One goal request as the controller numbers it; a retried request repeats all of it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Request {
    seq: u64,
    goal_id: u64,
    goal: [f64; 2],
    robot: [f64; 3],
}

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("embedding of {got} floats, the planner takes {tokens} tokens x {dim}")]
    EmbeddingSize { got: usize, tokens: usize, dim: usize },
    #[error("the spatial context is empty: no keyframe embedding received yet")]
    EmptyContext,
    #[error("context file {path}: {msg}")]
    ContextFile { path: String, msg: String },
    #[error("goal ({:.2}, {:.2}) is {nearest_m:.1} m from the nearest keyframe, beyond {limit_m} m: outside the explored area", goal[0], goal[1])]
    GoalOutsideContext { goal: [f64; 2], nearest_m: f64, limit_m: f64 },
    #[error("{what} is not finite: {values:?}")]
    NotFinite { what: &'static str, values: Vec<f64> },
}

pub const CONTEXT_MAGIC: &[u8; 8] = b"VNTCTX\x00\x01";
/// Marks the frame numbers of shared keyframes (another robot's camera counts on its own).
const SHARED: u64 = 1 << 63;

impl PlannerCore {
    pub fn new(model: VntPa, dev: Device, tokens: usize) -> Self {
        let dim = model.config.d_token;
        Self {
            model,
            dev,
            tokens,
            dim,
            poses: Arc::new(vec![]),
            features: Arc::new(vec![]),
            frame_seqs: vec![],
            cached: None,
            contexts_built: 0,
            max_goal_distance_m: 10.0,
            decode_guard: true,
            decoding: Decoding::default(),
            loops: None,
            answered: None,
            repeated_requests: 0,
            asked: VecDeque::new(),
            weight_updates: 0,
        }
    }

    /// Patch tokens per keyframe.
    pub fn tokens(&self) -> usize {
        self.tokens
    }

    pub fn model(&self) -> &VntPa {
        &self.model
    }

    /// Plans with `model` from the next query on. Only called between queries, so no
    /// answer mixes two sets of weights; the goal-aware contexts of the old ones are dropped.
    pub fn swap_model(&mut self, model: VntPa) {
        self.model = model;
        self.cached = None;
        self.weight_updates += 1;
    }

    /// The context request `seq` of goal `goal_id` was planned in (`None` when it is not
    /// one of the last few thousand this planner answered).
    pub fn asked_in(&self, goal_id: u64, seq: u64) -> Option<ContextSnapshot> {
        self.asked.iter().rev().find(|(g, s, _)| *g == goal_id && *s == seq).map(|(_, _, c)| c.clone())
    }

    pub fn context_len(&self) -> usize {
        self.poses.len()
    }

    /// This robot's keyframes of its exploration, camera frames `1..=last_seq`.
    pub fn exploration_len(&self, last_seq: u64) -> usize {
        self.frame_seqs.iter().filter(|&&s| s & SHARED == 0 && s <= last_seq).count()
    }

    /// Keyframes that came from other robots.
    pub fn shared_len(&self) -> usize {
        self.frame_seqs.iter().filter(|&&s| s & SHARED != 0).count()
    }

    /// Adds another robot's keyframe (shared experience, paper Sec. IV-C across robots). Its
    /// frame number lives in its own space: the robot's own exploration bound never drops it.
    pub fn add_shared_keyframe(&mut self, frame_seq: u64, pose: [f32; 3], tokens: &[f32]) -> Result<(), PlanError> {
        self.add_keyframe(frame_seq | SHARED, pose, tokens)
    }

    /// Adds one keyframe (the camera frame's sequence number, its pose `x, y, heading` and
    /// its patch tokens) to the context.
    pub fn add_keyframe(&mut self, frame_seq: u64, pose: [f32; 3], tokens: &[f32]) -> Result<(), PlanError> {
        if tokens.len() != self.tokens * self.dim {
            return Err(PlanError::EmbeddingSize { got: tokens.len(), tokens: self.tokens, dim: self.dim });
        }
        // A restored context meets the same keyframes again when the exploration is replayed.
        if self.frame_seqs.iter().zip(self.poses.iter()).any(|(&s, p)| s == frame_seq && *p == pose) {
            return Ok(());
        }
        Arc::make_mut(&mut self.poses).push(pose);
        Arc::make_mut(&mut self.features).extend_from_slice(tokens);
        self.frame_seqs.push(frame_seq);
        Ok(())
    }

    /// Keeps only the keyframes of camera frames `1..=last_seq` (the exploration), dropping
    /// views the robot took since. Returns how many were dropped.
    pub fn keep_frames_up_to(&mut self, last_seq: u64) -> usize {
        let per = self.tokens * self.dim;
        let keep: Vec<usize> = (0..self.poses.len()).filter(|&i| self.frame_seqs[i] <= last_seq || self.frame_seqs[i] & SHARED != 0).collect();
        let dropped = self.poses.len() - keep.len();
        if dropped > 0 {
            self.poses = Arc::new(keep.iter().map(|&i| self.poses[i]).collect());
            self.features = Arc::new(keep.iter().flat_map(|&i| self.features[i * per..(i + 1) * per].to_vec()).collect());
            self.frame_seqs = keep.iter().map(|&i| self.frame_seqs[i]).collect();
            self.cached = None;
        }
        dropped
    }

    /// Writes the context (and where the exploration ended, if known) to `path`, atomically:
    /// a crash mid-write leaves the previous file.
    pub fn save(&self, path: &std::path::Path, exploration_end: Option<u64>) -> Result<(), PlanError> {
        let err = |e: std::io::Error| PlanError::ContextFile { path: path.display().to_string(), msg: e.to_string() };
        crate::write_atomic(path, &self.context_bytes(exploration_end)).map_err(err)
    }

    /// The context as [`Self::save`] writes it and [`Self::load`] reads it.
    pub fn context_bytes(&self, exploration_end: Option<u64>) -> Vec<u8> {
        let mut b = Vec::with_capacity(32 + self.features.len() * 4 + self.poses.len() * 20);
        b.extend_from_slice(CONTEXT_MAGIC);
        b.extend_from_slice(&(self.tokens as u32).to_le_bytes());
        b.extend_from_slice(&(self.dim as u32).to_le_bytes());
        b.extend_from_slice(&(self.poses.len() as u64).to_le_bytes());
        b.extend_from_slice(&exploration_end.unwrap_or(u64::MAX).to_le_bytes());
        let per = self.tokens * self.dim;
        for i in 0..self.poses.len() {
            b.extend_from_slice(&self.frame_seqs[i].to_le_bytes());
            self.poses[i].iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
            self.features[i * per..(i + 1) * per].iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
        }
        b
    }

    /// Replaces the context by the one saved in `path`; returns the saved exploration end.
    pub fn load(&mut self, path: &std::path::Path) -> Result<Option<u64>, PlanError> {
        let bad = |msg: String| PlanError::ContextFile { path: path.display().to_string(), msg };
        let b = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
        let c = parse_context(&b, self.tokens, self.dim).map_err(bad)?;
        (self.poses, self.features, self.frame_seqs, self.cached) = (Arc::new(c.poses), Arc::new(c.features), c.frame_seqs, None);
        Ok(c.exploration_end)
    }

    fn goal_context(&mut self, goal_id: u64, goal: [f64; 2]) -> Result<GoalContext, PlanError> {
        let n = self.poses.len();
        if let Some((id, g, len, copies, gc)) = &self.cached {
            if *id == goal_id && *g == goal && *len == n && *copies == self.decoding.copies() {
                return Ok(gc.clone());
            }
        }
        let dev = &self.dev;
        let ctx = ContextInput {
            tokens: Tensor::from_data(TensorData::new(self.features.to_vec(), [n, self.tokens, self.dim]), dev),
            poses: Tensor::from_data(TensorData::new(self.poses.iter().flatten().copied().collect::<Vec<f32>>(), [1, n, 3]), dev),
            order: Tensor::from_data(TensorData::new((0..n).map(|i| i as f32).collect::<Vec<f32>>(), [1, n]), dev),
            pad: Tensor::from_data(TensorData::new(vec![false; n], [1, n]), dev),
            goal: Tensor::from_data(TensorData::new(vec![goal[0] as f32, goal[1] as f32], [1, 2]), dev),
        };
        let gc = self.model.goal_context_ensemble(&ctx, self.decoding.copies());
        self.contexts_built += 1;
        self.cached = Some((goal_id, goal, n, self.decoding.copies(), gc.clone()));
        Ok(gc)
    }

    /// [`PlannerCore::plan`] for the goal request numbered `seq`. A request repeated from the
    /// same pose (the controller retries when a chunk is late or lost) gets the chunk it was
    /// given before: planning again would count the pose twice in the loop guard and steer
    /// the rest of the episode away from what the same queries give in `vnt eval`.
    pub fn answer(&mut self, seq: u64, goal_id: u64, goal: [f64; 2], robot: [f64; 3]) -> Result<Vec<u8>, PlanError> {
        let req = Request { seq, goal_id, goal, robot };
        if let Some((r, chunk)) = &self.answered {
            if *r == req {
                self.repeated_requests += 1;
                return Ok(chunk.clone());
            }
        }
        let chunk = self.plan(goal_id, goal, robot)?;
        self.answered = Some((req, chunk.clone()));
        self.asked.push_back((goal_id, seq, ContextSnapshot { poses: self.poses.clone(), features: self.features.clone() }));
        if self.asked.len() > ASKED {
            self.asked.pop_front();
        }
        Ok(chunk)
    }

    /// The next chunk of H actions (indices of `sim::Action`) from `robot` towards `goal`.
    pub fn plan(&mut self, goal_id: u64, goal: [f64; 2], robot: [f64; 3]) -> Result<Vec<u8>, PlanError> {
        if !goal.iter().all(|v| v.is_finite()) {
            return Err(PlanError::NotFinite { what: "goal", values: goal.to_vec() });
        }
        if !robot.iter().all(|v| v.is_finite()) {
            return Err(PlanError::NotFinite { what: "robot pose", values: robot.to_vec() });
        }
        if self.poses.is_empty() {
            return Err(PlanError::EmptyContext);
        }
        let nearest_m = self.poses.iter().map(|p| (p[0] as f64 - goal[0]).hypot(p[1] as f64 - goal[1])).fold(f64::INFINITY, f64::min);
        if nearest_m > self.max_goal_distance_m {
            return Err(PlanError::GoalOutsideContext { goal, nearest_m, limit_m: self.max_goal_distance_m });
        }
        let gc = self.goal_context(goal_id, goal)?;
        let f = query_features(robot, goal);
        let q = QueryInput {
            robot: Tensor::from_data(TensorData::new(vec![robot[0] as f32, robot[1] as f32, robot[2] as f32], [1, 1, 3]), &self.dev),
            features: Tensor::from_data(TensorData::new(f.to_vec(), [1, 1, 3]), &self.dev),
        };
        let z = self.model.read_ensemble(&gc, &q, self.decoding.copies());
        let guard = match self.decode_guard {
            true => {
                // A new goal starts a fresh history.
                if !matches!(&self.loops, Some((id, g, _)) if *id == goal_id && *g == goal) {
                    self.loops = None;
                }
                let (_, _, loops) = self.loops.get_or_insert_with(|| (goal_id, goal, LoopGuard::default()));
                loops.decode_guard(robot, goal, sim::episodes::STOP_RADIUS_M, sim::robot::FORWARD_STEP_M, sim::robot::TURN_ANGLE_RAD)
            }
            false => DecodeGuard::default(),
        };
        let chunk = self.model.decode_chunks(z, guard, self.decoding);
        Ok(chunk.into_iter().next().unwrap_or_default().into_iter().map(|a| a as u8).collect())
    }
}

/// A planner context file's contents (see [`PlannerCore::save`]).
#[derive(Debug)]
pub struct SavedContext {
    pub poses: Vec<[f32; 3]>,
    pub features: Vec<f32>,
    pub frame_seqs: Vec<u64>,
    pub exploration_end: Option<u64>,
}

/// Parses a context file for a planner that takes `tokens` x `dim` features per keyframe.
/// Every size comes from the file, so all of it is checked before anything is allocated.
pub fn parse_context(b: &[u8], tokens: usize, dim: usize) -> Result<SavedContext, String> {
    if b.len() < 32 || &b[..8] != CONTEXT_MAGIC {
        return Err("not a planner context file (bad magic)".into());
    }
    let u32_at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]) as usize;
    let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]));
    let (t, d, n, end) = (u32_at(8), u32_at(12), u64_at(16), u64_at(24));
    if (t, d) != (tokens, dim) {
        return Err(format!("{t} tokens x {d}, the planner takes {tokens} x {dim}"));
    }
    let per = tokens * dim;
    let rec = 8 + 12 + per * 4;
    let want = usize::try_from(n).ok().and_then(|n| n.checked_mul(rec)).and_then(|x| x.checked_add(32));
    if want != Some(b.len()) {
        return Err(format!("{} bytes, which {n} keyframes of {rec} bytes do not fill", b.len()));
    }
    let n = n as usize;
    let f32_at = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
    let (mut poses, mut features, mut frame_seqs) = (Vec::with_capacity(n), Vec::with_capacity(n * per), Vec::with_capacity(n));
    for i in 0..n {
        let o = 32 + i * rec;
        frame_seqs.push(u64_at(o));
        poses.push([f32_at(o + 8), f32_at(o + 12), f32_at(o + 16)]);
        features.extend((0..per).map(|k| f32_at(o + 20 + 4 * k)));
    }
    if features.iter().chain(poses.iter().flatten()).any(|v| !v.is_finite()) {
        return Err("non-finite values".into());
    }
    Ok(SavedContext { poses, features, frame_seqs, exploration_end: (end != u64::MAX).then_some(end) })
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_context_file_whose_keyframe_count_overflows_is_an_error() {
        let mut b = super::CONTEXT_MAGIC.to_vec();
        b.extend_from_slice(&4u32.to_le_bytes());
        b.extend_from_slice(&8u32.to_le_bytes());
        // n x 148 bytes wraps to 0 in 64 bits: the old size check passed it and sized
        // vectors for 2^62 keyframes.
        b.extend_from_slice(&(u64::MAX / 148 * 4 + 1).to_le_bytes());
        b.extend_from_slice(&u64::MAX.to_le_bytes());
        let e = super::parse_context(&b, 4, 8).expect_err("an impossible count");
        assert!(e.contains("do not fill"), "{e}");
        assert!(super::parse_context(&b[..20], 4, 8).is_err());
    }

    use super::*;

    fn core() -> PlannerCore {
        let dev = models::cpu_device();
        let cfg = models::config::PlannerConfig { l_map: 1, l_read: 1, ..models::config::PlannerConfig::cpu() };
        PlannerCore::new(VntPa::new(&cfg, &dev), dev, 256)
    }

    #[test]
    fn plans_need_context_and_reuse_the_goal_context() {
        let mut p = core();
        assert!(matches!(p.plan(1, [1.0, 1.0], [0.0, 0.0, 0.0]), Err(PlanError::EmptyContext)));
        assert!(matches!(p.add_keyframe(1, [0.0; 3], &[0.0; 5]), Err(PlanError::EmbeddingSize { got: 5, .. })));
        p.add_keyframe(1, [0.0, 0.0, 0.0], &vec![0.1; 256 * 32]).expect("keyframe");
        p.decode_guard = false;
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

    /// The model's inputs for a context of one keyframe and one query, as the core builds them.
    fn one_keyframe_query(tokens: Vec<f32>, pose: [f32; 3], goal: [f64; 2], robot: [f64; 3], dev: &Device) -> (ContextInput, QueryInput) {
        let ctx = ContextInput {
            tokens: Tensor::from_data(TensorData::new(tokens, [1, 256, 32]), dev),
            poses: Tensor::from_data(TensorData::new(pose.to_vec(), [1, 1, 3]), dev),
            order: Tensor::from_data(TensorData::new(vec![0.0f32], [1, 1]), dev),
            pad: Tensor::from_data(TensorData::new(vec![false], [1, 1]), dev),
            goal: Tensor::from_data(TensorData::new(vec![goal[0] as f32, goal[1] as f32], [1, 2]), dev),
        };
        let q = QueryInput {
            robot: Tensor::from_data(TensorData::new(vec![robot[0] as f32, robot[1] as f32, robot[2] as f32], [1, 1, 3]), dev),
            features: Tensor::from_data(TensorData::new(query_features(robot, goal).to_vec(), [1, 1, 3]), dev),
        };
        (ctx, q)
    }

    #[test]
    fn the_rotation_ensemble_decodes_as_the_model_does_and_keeps_its_contexts() {
        let mut p = core();
        let tokens: Vec<f32> = (0..256 * 32).map(|i| (i % 13) as f32 * 0.02).collect();
        p.add_keyframe(1, [0.5, 0.2, 0.3], &tokens).expect("keyframe");
        p.decode_guard = false;
        p.decoding = Decoding::Ensemble { copies: 3 };
        let (goal, robot) = ([2.0, 1.0], [0.0, 0.0, 0.5]);
        let got = p.plan(1, goal, robot).expect("plan");
        let (ctx, q) = one_keyframe_query(tokens, [0.5, 0.2, 0.3], goal, robot, &p.dev);
        let z = p.model.read_ensemble(&p.model.goal_context_ensemble(&ctx, 3), &q, 3);
        let want: Vec<u8> = p.model.decode_ensemble(z, DecodeGuard::default(), 3).remove(0).into_iter().map(|a| a as u8).collect();
        assert_eq!(got, want);
        p.plan(1, goal, [0.25, 0.0, 0.5]).expect("plan");
        assert_eq!(p.contexts_built, 1, "one ensemble of contexts per goal and context");
        // Another ensemble size needs its own contexts.
        p.decoding = Decoding::default();
        assert_eq!(p.plan(1, goal, robot).expect("plan").len(), 8);
        assert_eq!(p.contexts_built, 2);
    }

    #[test]
    fn a_beam_decodes_as_the_model_does_under_the_guard() {
        let mut p = core();
        let tokens: Vec<f32> = (0..256 * 32).map(|i| (i % 11) as f32 * 0.03).collect();
        p.add_keyframe(1, [0.5, 0.2, 0.3], &tokens).expect("keyframe");
        p.decoding = Decoding::Beam { width: 4 };
        let (goal, robot) = ([1.0, 0.5], [0.0, 0.0, 0.5]);
        let got = p.plan(1, goal, robot).expect("plan");
        let (ctx, q) = one_keyframe_query(tokens, [0.5, 0.2, 0.3], goal, robot, &p.dev);
        let z = p.model.read(&p.model.goal_context(&ctx), &q).squeeze_dim::<2>(1);
        let guard = LoopGuard::default().decode_guard(robot, goal, sim::episodes::STOP_RADIUS_M, sim::robot::FORWARD_STEP_M, sim::robot::TURN_ANGLE_RAD);
        let want: Vec<u8> = p.model.decode_beam(z, guard, 4).remove(0).into_iter().map(|a| a as u8).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn the_guard_changes_a_repeated_query_and_never_stops_out_of_reach() {
        let mut p = core();
        p.add_keyframe(1, [0.0, 0.0, 0.0], &vec![0.1; 256 * 32]).expect("keyframe");
        let goal = [3.0, 0.0];
        let a = p.plan(1, goal, [0.0, 0.0, 0.0]).expect("plan");
        // 3 m from the goal: at least 12 forward steps before a STOP could succeed.
        assert!(a.iter().all(|&x| x != 0), "STOP in a chunk that cannot reach the goal: {a:?}");
        let b = p.plan(1, goal, [0.0, 0.0, 0.0]).expect("plan");
        assert_ne!(a[0], b[0], "a revisit must not repeat the first action");
        assert_ne!(b[0], 0);
        // A new goal starts a fresh history: the first query is plain greedy again.
        let c = p.plan(2, goal, [0.0, 0.0, 0.0]).expect("plan");
        assert_eq!(c[0], a[0]);
    }

    #[test]
    fn a_retried_request_gets_its_chunk_again_without_touching_the_loop_guard() {
        let setup = || {
            let mut p = core();
            p.add_keyframe(1, [0.0, 0.0, 0.0], &vec![0.1; 256 * 32]).expect("keyframe");
            p
        };
        let (goal, robot) = ([3.0, 0.0], [0.0, 0.0, 0.0]);
        let mut once = setup();
        let mut retried = PlannerCore { model: once.model.clone(), ..setup() };
        let first = once.answer(1, 1, goal, robot).expect("plan");
        assert_eq!(retried.answer(1, 1, goal, robot).expect("plan"), first);
        assert_eq!(retried.answer(1, 1, goal, robot).expect("retry"), first, "a retry is answered with the same chunk");
        assert_eq!((retried.repeated_requests, retried.contexts_built), (1, 1));
        // The next request from the same pose is a revisit for both: the retry was not counted.
        let next = once.answer(2, 1, goal, robot).expect("plan");
        assert_eq!(retried.answer(2, 1, goal, robot).expect("plan"), next);
        assert_ne!(next[0], first[0], "the second request is a revisit under the guard");
    }

    #[test]
    fn new_weights_plan_from_the_next_query_on_with_the_context_each_query_was_asked_in() {
        let mut p = core();
        p.decode_guard = false;
        let tokens: Vec<f32> = (0..256 * 32).map(|i| (i % 19) as f32 * 0.02).collect();
        p.add_keyframe(1, [0.5, 0.2, 0.3], &tokens).expect("keyframe");
        let (goal, robot) = ([2.0, 1.0], [0.0, 0.0, 0.5]);
        let first = p.answer(1, 1, goal, robot).expect("plan");
        let asked = p.asked_in(1, 1).expect("the first query's context");
        assert_eq!((asked.len(), p.asked_in(1, 2).is_none()), (1, true));
        // Another model (other weights): the goal context is rebuilt for it and its plan is
        // what it computes alone.
        let dev = models::cpu_device();
        let cfg = models::config::PlannerConfig { l_map: 1, l_read: 1, ..models::config::PlannerConfig::cpu() };
        let other = VntPa::new(&cfg, &dev);
        let mut alone = PlannerCore { model: other.clone(), dev: dev.clone(), ..core() };
        alone.decode_guard = false;
        alone.add_keyframe(1, [0.5, 0.2, 0.3], &tokens).expect("keyframe");
        let built = p.contexts_built;
        p.swap_model(other);
        let next = p.answer(2, 1, goal, robot).expect("plan");
        assert_eq!((p.contexts_built, p.weight_updates), (built + 1, 1));
        assert_eq!(next, alone.plan(1, goal, robot).expect("plan"));
        // The first query's context is still the one it was asked in after the context grew.
        p.add_keyframe(2, [1.5, 0.2, 0.3], &tokens).expect("keyframe");
        p.answer(3, 1, goal, robot).expect("plan");
        assert_eq!((p.asked_in(1, 1).expect("kept").len(), p.asked_in(1, 3).expect("new").len()), (1, 2));
        assert_eq!(first.len(), next.len());
    }

    #[test]
    fn goals_outside_the_explored_area_and_non_finite_inputs_are_reported() {
        let mut p = core();
        p.add_keyframe(1, [0.0, 0.0, 0.0], &vec![0.1; 256 * 32]).expect("keyframe");
        let e = p.plan(1, [30.0, 0.0], [0.0, 0.0, 0.0]).expect_err("far goal");
        assert!(matches!(e, PlanError::GoalOutsideContext { nearest_m, .. } if (nearest_m - 30.0).abs() < 1e-6), "{e}");
        assert!(e.to_string().contains("outside the explored area"));
        assert!(matches!(p.plan(1, [f64::NAN, 0.0], [0.0; 3]), Err(PlanError::NotFinite { what: "goal", .. })));
        assert!(matches!(p.plan(1, [1.0, 0.0], [0.0, f64::INFINITY, 0.0]), Err(PlanError::NotFinite { what: "robot pose", .. })));
        assert_eq!(p.contexts_built, 0, "nothing was computed for bad requests");
        p.plan(1, [9.0, 0.0], [0.0; 3]).expect("within 10 m of a keyframe");
    }

    #[test]
    fn a_saved_context_restores_the_same_plans_and_bad_files_are_named() {
        let mut p = core();
        p.add_keyframe(3, [0.5, -0.25, 1.0], &(0..256 * 32).map(|i| (i % 17) as f32 * 0.01).collect::<Vec<_>>()).expect("keyframe");
        p.add_keyframe(9, [1.5, 0.75, -2.0], &vec![0.3; 256 * 32]).expect("keyframe");
        let path = std::env::temp_dir().join(format!("vnt-ctx-{}.bin", std::process::id()));
        p.save(&path, Some(42)).expect("save");
        let mut q = PlannerCore { model: p.model.clone(), dev: p.dev.clone(), ..core() };
        assert_eq!(q.load(&path).expect("load"), Some(42));
        assert_eq!(q.context_len(), 2);
        q.add_keyframe(9, [1.5, 0.75, -2.0], &vec![0.3; 256 * 32]).expect("duplicate");
        assert_eq!(q.context_len(), 2, "a keyframe already in the context is not added twice");
        assert_eq!(q.plan(5, [3.0, 1.0], [0.0, 0.0, 0.3]).expect("plan"), p.plan(5, [3.0, 1.0], [0.0, 0.0, 0.3]).expect("plan"));
        std::fs::write(&path, b"garbage").expect("write");
        let e = q.load(&path).expect_err("garbage").to_string();
        assert!(e.contains(&path.display().to_string()) && e.contains("bad magic"), "{e}");
        assert_eq!(q.context_len(), 2, "a failed load keeps the context");
        let _ = std::fs::remove_file(&path);
    }
}
