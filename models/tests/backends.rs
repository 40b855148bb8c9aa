//! The two CPU backends give the same planner: the same weights, loaded on flex (the
//! default) and on burn-ndarray (behind the `ndarray` feature), must produce the same
//! goal-aware context, read-out and action logits. CI runs this with
//! `cargo test --workspace --features models/ndarray --test backends`.
#![cfg(feature = "ndarray")]

use burn::module::Module;
use burn::prelude::*;
use models::config::PlannerConfig;
use models::device::BackendChoice;
use models::planner::{query_features, ContextInput, QueryInput, VntPa};

/// A deterministic pseudo-random stream (no backend RNG, so both devices see the same input).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

struct Host {
    b: usize,
    n: usize,
    q: usize,
    tokens: Vec<f32>,
    poses: Vec<f32>,
    pad: Vec<bool>,
    goal: Vec<f32>,
    robot: Vec<f32>,
    features: Vec<f32>,
    actions: Vec<i64>,
}

fn host(cfg: &PlannerConfig) -> Host {
    let (b, n, q, t) = (2, 9, 5, models::encoder::GRID * models::encoder::GRID);
    let mut r = Lcg(7);
    let tokens = (0..b * n * t * cfg.d_token).map(|_| r.next()).collect();
    let poses = (0..b * n).flat_map(|_| [r.next() * 8.0, r.next() * 8.0, r.next() * 3.1]).collect();
    // The second context is shorter: its last three keyframes are padding.
    let pad = (0..b * n).map(|k| k / n == 1 && k % n >= n - 3).collect();
    let goal: Vec<f32> = (0..b * 2).map(|_| r.next() * 6.0).collect();
    let mut robot = vec![];
    let mut features = vec![];
    for bi in 0..b {
        for _ in 0..q {
            let p = [r.next() as f64 * 6.0, r.next() as f64 * 6.0, r.next() as f64 * 3.1];
            robot.extend(p.iter().map(|&v| v as f32));
            features.extend(query_features(p, [goal[bi * 2] as f64, goal[bi * 2 + 1] as f64]));
        }
    }
    let actions = (0..b * q * cfg.horizon).map(|k| (k * 7 % 4) as i64).collect();
    Host { b, n, q, tokens, poses, pad, goal, robot, features, actions }
}

/// Logits `[B * Q, H, 4]` and the goal-aware context, as host vectors.
fn run(model: &VntPa, h: &Host, dev: &Device) -> (Vec<f32>, Vec<f32>) {
    let cfg = &model.config;
    let t = models::encoder::GRID * models::encoder::GRID;
    let ctx = ContextInput {
        tokens: Tensor::from_data(TensorData::new(h.tokens.clone(), [h.b * h.n, t, cfg.d_token]), dev),
        poses: Tensor::from_data(TensorData::new(h.poses.clone(), [h.b, h.n, 3]), dev),
        order: Tensor::from_data(TensorData::new((0..h.b * h.n).map(|k| (k % h.n) as f32).collect::<Vec<_>>(), [h.b, h.n]), dev),
        pad: Tensor::from_data(TensorData::new(h.pad.clone(), [h.b, h.n]), dev),
        goal: Tensor::from_data(TensorData::new(h.goal.clone(), [h.b, 2]), dev),
    };
    let q = QueryInput {
        robot: Tensor::from_data(TensorData::new(h.robot.clone(), [h.b, h.q, 3]), dev),
        features: Tensor::from_data(TensorData::new(h.features.clone(), [h.b, h.q, 3]), dev),
    };
    let gc = model.goal_context(&ctx);
    let z = model.read(&gc, &q);
    let d = cfg.d_model;
    let actions = Tensor::from_data(TensorData::new(h.actions.clone(), [h.b * h.q, cfg.horizon]), dev);
    let logits = model.decode_teacher(z.reshape([h.b * h.q, d]), actions);
    let v = |x: Tensor<3>| x.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 data");
    (v(logits), v(gc.memory))
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn flex_and_ndarray_give_the_same_planner_outputs() {
    for cfg in [PlannerConfig::cpu(), PlannerConfig::cpu_rv()] {
        let flex = BackendChoice::Flex.device();
        flex.seed(11);
        let model = VntPa::new(&cfg, &flex);
        let dir = std::env::temp_dir().join(format!("vnt-backends-{}-{}", cfg.name, std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let file = dir.join("model.bpk");
        model.clone().save_file(&file).expect("save");
        let nd = BackendChoice::NdArray.device();
        let model_nd = VntPa::new(&cfg, &nd).try_load_file(&file).expect("load on ndarray");
        let h = host(&cfg);
        let (logits_f, mem_f) = run(&model, &h, &flex);
        let (logits_n, mem_n) = run(&model_nd, &h, &nd);
        let _ = std::fs::remove_dir_all(&dir);
        // Padded context rows are masked keys but still computed; compare every row.
        let dm = max_abs_diff(&mem_f, &mem_n);
        let dl = max_abs_diff(&logits_f, &logits_n);
        assert!(dm < 1e-3, "{}: goal-aware context differs by {dm}", cfg.name);
        assert!(dl < 1e-3, "{}: action logits differ by {dl}", cfg.name);
        // The comparison means something only if the outputs vary.
        let spread = logits_f.iter().cloned().fold(f32::MIN, f32::max) - logits_f.iter().cloned().fold(f32::MAX, f32::min);
        assert!(spread > 1e-2, "{}: logits are constant ({spread})", cfg.name);
    }
}
