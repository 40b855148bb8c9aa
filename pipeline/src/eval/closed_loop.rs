//! Closed-loop evaluation on a fixed episode set, exactly as the paper runs it: the robot
//! executes the first h actions of each decoded chunk in the simulator and queries the
//! planner again from where it ends up; STOP ends the episode; T = 500 steps. The
//! goal-aware context is computed once per episode (its context and goal never change).

use crate::bags::{BagSet, EpisodeSet};
use crate::cache::FeatureCache;
use models::burn::prelude::*;
use models::decode::{DecodeGuard, LoopGuard};
use models::encoder::FrameEncoder;
use models::planner::{query_features, ContextInput, QueryInput, VntPa};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sim::episodes::{EpisodeResult, MAX_EPISODE_STEPS, STOP_RADIUS_M};
use sim::robot::{step, Action, FORWARD_STEP_M};
use sim::{DistanceField, Pose2, ROBOT_RADIUS_M};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalOptions {
    /// Uniform pose noise on context and robot poses at every query (Sec. IV-E).
    pub pose_noise_m: f64,
    pub heading_noise_rad: f64,
    pub seed: u64,
    /// VNT-PA: decode under `models::decode::DecodeGuard` (loops broken, STOP masked where
    /// it cannot succeed), as the planner node does; false: plain greedy decoding.
    pub guard: bool,
    /// VNT-PA: greedy, a rotation ensemble (`models::decode::ensemble`) or a beam (`models::decode::beam`);
    /// recorded as the `rotations` and `beam` flags.
    #[serde(flatten)]
    pub decoding: models::decode::beam::Decoding,
    /// VNT-PA, an ablation: plan every episode over another world's exploration
    /// ([`BagSet::foreign_bag`]). A planner that reads its context fails; one that
    /// scores as before never used it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub foreign_context: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self { pose_noise_m: 0.0, heading_noise_rad: 0.0, seed: 0, guard: true, decoding: models::decode::beam::Decoding::default(), foreign_context: false }
    }
}

impl EvalOptions {
    /// `p` with this query's localization error (x, y, then heading, drawn from `rng`).
    pub fn jitter(&self, rng: &mut sim::rng::Rng, p: Pose2) -> Pose2 {
        Pose2::new(
            p.x + rng.range(-self.pose_noise_m, self.pose_noise_m),
            p.y + rng.range(-self.pose_noise_m, self.pose_noise_m),
            p.heading + rng.range(-self.heading_noise_rad, self.heading_noise_rad),
        )
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeTrace {
    pub result: EpisodeResult,
    pub path: Vec<Pose2>,
}

/// The context tensors of one bag (B = 1), with `extra` frames (tokens, logged pose) after
/// the bag's own.
pub fn context_of(
    cache: &FeatureCache,
    bag: usize,
    goal: [f64; 2],
    dev: &Device,
    noise: Option<(&mut sim::rng::Rng, f64, f64)>,
    extra: &[(Vec<f32>, [f32; 3])],
) -> ContextInput {
    let (first, n_bag) = cache.index.bags[bag];
    let per = cache.index.tokens * cache.index.dim;
    let n = n_bag + extra.len();
    let n1 = n.max(1);
    let mut tokens = vec![0.0f32; n1 * per];
    let mut poses = vec![0.0f32; n1 * 3];
    let mut pad = vec![true; n1];
    let mut order = vec![0.0f32; n1];
    let mut noise = noise;
    for j in 0..n {
        let (t, mut p) = match j.checked_sub(n_bag) {
            None => (cache.entry(first + j), cache.index.poses[first + j]),
            Some(k) => (extra[k].0.as_slice(), extra[k].1),
        };
        tokens[j * per..(j + 1) * per].copy_from_slice(t);
        // Extra frames come with the pose the robot believed it had: already noisy.
        if let (Some((rng, m, r)), true) = (noise.as_mut(), j < n_bag) {
            p[0] += rng.range(-*m, *m) as f32;
            p[1] += rng.range(-*m, *m) as f32;
            p[2] += rng.range(-*r, *r) as f32;
        }
        poses[j * 3..j * 3 + 3].copy_from_slice(&p);
        pad[j] = false;
        order[j] = j as f32;
    }
    ContextInput {
        tokens: Tensor::from_data(TensorData::new(tokens, [n1, cache.index.tokens, cache.index.dim]), dev),
        poses: Tensor::from_data(TensorData::new(poses, [1, n1, 3]), dev),
        order: Tensor::from_data(TensorData::new(order, [1, n1]), dev),
        pad: Tensor::from_data(TensorData::new(pad, [1, n1]), dev),
        goal: Tensor::from_data(TensorData::new(vec![goal[0] as f32, goal[1] as f32], [1, 2]), dev),
    }
}

/// Runs every episode closed-loop; returns the results in episode order.
pub fn evaluate(
    model: &VntPa,
    episodes: &EpisodeSet,
    bags: &BagSet,
    cache: &FeatureCache,
    opts: &EvalOptions,
    dev: &Device,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<EpisodeTrace> {
    evaluate_with_views(model, episodes, bags, cache, opts, None, dev, progress)
}

/// The robot's current views as extra context (paper Table II): at every query the frame
/// the robot sees is rendered, encoded and appended to the context at its (logged) pose.
#[derive(Clone, Copy)]
pub struct Views<'a> {
    pub encoder: &'a (dyn FrameEncoder + Sync),
    pub world: &'a sim::World,
    pub renderer: &'a sim::DepthRenderer,
}

/// `evaluate`, optionally with the robot's current views added to the context.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_with_views(
    model: &VntPa,
    episodes: &EpisodeSet,
    bags: &BagSet,
    cache: &FeatureCache,
    opts: &EvalOptions,
    encoder: Option<&(dyn FrameEncoder + Sync)>,
    dev: &Device,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<EpisodeTrace> {
    let renderer = sim::DepthRenderer::new(sim::CameraConfig::default());
    by_world(
        episodes,
        bags,
        progress,
        |_| (),
        |_, world, nav, i| {
            let ep = &episodes.episodes[i];
            let mut rng = sim::rng::Rng::derive(opts.seed, i as u64);
            let field = DistanceField::compute(nav, (ep.goal[0], ep.goal[1]));
            let views = encoder.map(|encoder| Views { encoder, world, renderer: &renderer });
            let bag = match opts.foreign_context {
                true => bags.foreign_bag(ep.bag).unwrap_or(ep.bag),
                false => ep.bag,
            };
            let r = policy_rollout(model, cache, bag, ep.goal, nav, ep.start, opts, views, &mut rng, dev);
            let end = r.final_pose();
            EpisodeTrace { result: EpisodeResult::new(ep, r.called_stop, field.at(end.x, end.y), r.length_m, r.steps), path: r.path }
        },
    )
}

/// Runs `run(state, world, nav, episode index)` for every episode, worlds in parallel, each
/// world, its navigability grid and `init(world)` built once; results in episode order.
pub fn by_world<S>(
    episodes: &EpisodeSet,
    bags: &BagSet,
    progress: &(dyn Fn(usize) + Sync),
    init: impl Fn(&sim::World) -> S + Sync,
    run: impl Fn(&mut S, &sim::World, &sim::NavGrid, usize) -> EpisodeTrace + Sync,
) -> Vec<EpisodeTrace> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let mut worlds: Vec<String> = episodes.episodes.iter().map(|e| e.world.clone()).collect();
    worlds.dedup();
    let mut out: Vec<(usize, EpisodeTrace)> = worlds
        .par_iter()
        .flat_map_iter(|wname| {
            let idx: Vec<usize> = (0..episodes.episodes.len()).filter(|&i| &episodes.episodes[i].world == wname).collect();
            let world = bags.world(bags.bags[episodes.episodes[idx[0]].bag].world_index);
            let nav = world.nav_grid(ROBOT_RADIUS_M);
            let mut state = init(&world);
            let mut res = vec![];
            for i in idx {
                res.push((i, run(&mut state, &world, &nav, i)));
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            }
            res
        })
        .collect();
    out.sort_by_key(|(i, _)| *i);
    out.into_iter().map(|(_, t)| t).collect()
}

/// One closed-loop run of the planner from `start`.
pub struct PolicyRollout {
    /// Every pose, the start first.
    pub path: Vec<Pose2>,
    /// The true pose at each planner query.
    pub queries: Vec<Pose2>,
    pub steps: usize,
    pub length_m: f64,
    pub called_stop: bool,
}

impl PolicyRollout {
    pub fn new(start: Pose2) -> Self {
        Self { path: vec![start], queries: vec![], steps: 0, length_m: 0.0, called_stop: false }
    }

    pub fn final_pose(&self) -> Pose2 {
        self.path[self.path.len() - 1]
    }

    /// Counts and executes one action (STOP included, as the metrics count it) and tells
    /// whether the episode goes on: every planner, learned or not, ends a run by the same
    /// rules (STOP, or T = `MAX_EPISODE_STEPS` actions).
    pub fn act(&mut self, nav: &sim::NavGrid, a: Action) -> bool {
        self.steps += 1;
        if a == Action::Stop {
            self.called_stop = true;
            return false;
        }
        let s = step(nav, self.final_pose(), a);
        self.length_m += s.moved_m;
        self.path.push(s.pose);
        self.steps < MAX_EPISODE_STEPS
    }
}

/// Runs the planner closed loop as the paper does: the first h actions of each decoded
/// chunk are executed, then the planner is queried again; STOP or T steps end the run.
/// With pose noise the context and the query pose are perturbed afresh at every query.
#[allow(clippy::too_many_arguments)]
pub fn policy_rollout(
    model: &VntPa,
    cache: &FeatureCache,
    bag: usize,
    goal: [f64; 2],
    nav: &sim::NavGrid,
    start: Pose2,
    opts: &EvalOptions,
    views: Option<Views<'_>>,
    rng: &mut sim::rng::Rng,
    dev: &Device,
) -> PolicyRollout {
    let h = model.config.execute;
    let noisy = opts.pose_noise_m > 0.0 || opts.heading_noise_rad > 0.0;
    let mut seen: Vec<(Vec<f32>, [f32; 3])> = vec![];
    let mut gc = model.goal_context_ensemble(&context_of(cache, bag, goal, dev, None, &seen), opts.decoding.copies());
    let mut out = PolicyRollout::new(start);
    let mut guard = LoopGuard::default();
    'episode: while out.steps < MAX_EPISODE_STEPS {
        let pose = out.final_pose();
        out.queries.push(pose);
        let mut qpose = pose;
        if noisy {
            // With views the context is rebuilt (and perturbed) once, after this query's view.
            if views.is_none() {
                gc = model.goal_context_ensemble(
                    &context_of(cache, bag, goal, dev, Some((&mut *rng, opts.pose_noise_m, opts.heading_noise_rad)), &seen),
                    opts.decoding.copies(),
                );
            }
            qpose = opts.jitter(rng, pose);
        }
        if let Some(v) = views {
            // The camera sees from the true pose; the frame is filed at the believed one.
            let frame = v.renderer.render(v.world, pose.x, pose.y, pose.heading, None);
            let view = v.encoder.encode(&[frame.depth_m.as_slice()]).ok().and_then(|mut t| t.pop());
            let added = view.is_some();
            if let Some(t) = view {
                seen.push((t, [qpose.x as f32, qpose.y as f32, qpose.heading as f32]));
            }
            if added || noisy {
                let noise = noisy.then_some((&mut *rng, opts.pose_noise_m, opts.heading_noise_rad));
                gc = model.goal_context_ensemble(&context_of(cache, bag, goal, dev, noise, &seen), opts.decoding.copies());
            }
        }
        let f = query_features([qpose.x, qpose.y, qpose.heading], goal);
        let q = QueryInput {
            robot: Tensor::from_data(TensorData::new(vec![qpose.x as f32, qpose.y as f32, qpose.heading as f32], [1, 1, 3]), dev),
            features: Tensor::from_data(TensorData::new(f.to_vec(), [1, 1, 3]), dev),
        };
        let z = model.read_ensemble(&gc, &q, opts.decoding.copies());
        let dg = match opts.guard {
            true => guard.decode_guard([qpose.x, qpose.y, qpose.heading], goal, STOP_RADIUS_M, FORWARD_STEP_M, sim::robot::TURN_ANGLE_RAD),
            false => DecodeGuard::default(),
        };
        let chunk = model.decode_chunks(z, dg, opts.decoding);
        for &a in chunk[0].iter().take(h) {
            if !out.act(nav, Action::from_index(a).unwrap_or(Action::Stop)) {
                break 'episode;
            }
        }
    }
    out
}

/// Draws episodes with their paths into `dir/<id>.png`, building each world and its
/// navigability grid once for all its episodes.
pub fn draw_episodes(bags: &BagSet, eps: &[&sim::Episode], paths: &[&[Pose2]], dir: &std::path::Path) -> crate::Result<()> {
    let mut cached: Option<(u32, sim::World, sim::NavGrid)> = None;
    for (ep, path) in eps.iter().zip(paths) {
        let bag = &bags.bags[ep.bag];
        if cached.as_ref().map(|c| c.0) != Some(bag.world_index) {
            let world = bags.world(bag.world_index);
            let nav = world.nav_grid(ROBOT_RADIUS_M);
            cached = Some((bag.world_index, world, nav));
        }
        if let Some((_, world, nav)) = &cached {
            draw_episode(world, nav, bag, ep, path, &dir.join(format!("{}.png", ep.id)))?;
        }
    }
    Ok(())
}

/// Draws one episode top-down: the bag's keyframes (blue), the expert's path (orange) and
/// `path` (magenta), start and goal.
pub fn draw_episode(
    world: &sim::World,
    nav: &sim::NavGrid,
    bag: &crate::bags::Bag,
    ep: &sim::Episode,
    path: &[Pose2],
    png: &std::path::Path,
) -> crate::Result<()> {
    let field = DistanceField::compute(nav, (ep.goal[0], ep.goal[1]));
    let expert = sim::expert::rollout(nav, &field, ep.start, MAX_EPISODE_STEPS).poses;
    let kfs: Vec<Pose2> = bag.keyframes.iter().map(|&i| bag.pose(i)).collect();
    let ov = sim::render::Overlay {
        exploration: None,
        keyframes: Some(&kfs),
        paths: vec![(expert.as_slice(), [230, 150, 40]), (path, [200, 30, 160])],
        start: Some(ep.start),
        goal: Some(ep.goal),
    };
    Ok(sim::render::top_down(world, nav, &ov, 2).save(png)?)
}
