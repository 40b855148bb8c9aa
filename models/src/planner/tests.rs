use super::*;
use crate::decode::{DecodeGuard, StopCheck};
use burn::module::Module;

#[test]
fn guarded_decoding_is_greedy_by_default_and_masks_stop() {
    let dev = crate::cpu_device();
    let cfg = PlannerConfig { l_map: 1, l_read: 1, ..PlannerConfig::cpu() };
    let m = VntPa::new(&cfg, &dev);
    let z = Tensor::<2>::random([16, cfg.d_model], burn::tensor::Distribution::Normal(0.0, 3.0), &dev);
    assert_eq!(m.decode_guarded(z.clone(), DecodeGuard::default()), m.decode_greedy(z.clone()));
    // Goal 1 m ahead: STOP is allowed only right after the 4th forward step.
    let check = StopCheck { robot: [0.0, 0.0, 0.0], goal: [1.0, 0.0], success_radius_m: 0.2, forward_step_m: 0.25, turn_rad: std::f64::consts::FRAC_PI_6 };
    let masked = m.decode_guarded(z.clone(), DecodeGuard { revisits: 0, stop: Some(check) });
    for c in &masked {
        assert!(!c.is_empty() && !c.contains(&0), "no STOP is in reach before the 4th step, and a later one cuts the chunk: {c:?}");
        if c.len() < cfg.horizon {
            assert!(check.allows_stop(c), "a chunk cut where STOP is out of reach: {c:?}");
        }
    }
    // At the goal STOP may come first; it is then the whole chunk's first action.
    let there = StopCheck { goal: [0.1, 0.0], ..check };
    for c in m.decode_guarded(z.clone(), DecodeGuard { revisits: 0, stop: Some(there) }) {
        assert!(c.iter().skip(1).all(|&a| a != 0), "{c:?}");
    }
    let again = m.decode_guarded(z.clone(), DecodeGuard { revisits: 1, stop: None });
    for (g, r) in m.decode_greedy(z).iter().zip(&again) {
        assert_ne!(r[0], 0);
        if g[0] != 0 {
            assert_ne!(r[0], g[0], "a revisit repeated the greedy first action");
        }
    }
}

#[test]
fn configs_validate_and_paper_parameter_count_is_close_to_74m() {
    for name in PlannerConfig::NAMES {
        PlannerConfig::by_name(name).expect(name).validate().expect(name);
    }
    PlannerConfig::paper().validate().expect("paper");
    let dev = crate::cpu_device();
    let m = VntPa::new(&PlannerConfig::paper(), &dev);
    let n = m.num_params();
    // The paper reports 74.3 M trainable parameters; the model card explains ours.
    eprintln!("paper config: {n} parameters");
    assert!((70_000_000..80_000_000).contains(&n), "paper config has {n} parameters");
}

#[test]
fn building_rope_covers_twice_the_largest_building_and_keeps_cpu_rv_parameters() {
    let (rv, bld) = (PlannerConfig::cpu_rv(), PlannerConfig::cpu_rv_bld());
    assert!(rv.rope.longest_wavelength_m() < 50.0);
    assert!(bld.rope.longest_wavelength_m() >= 2.0 * 90.0, "{}", bld.rope.longest_wavelength_m());
    assert_eq!(rv.rope.position_freqs()[0], bld.rope.position_freqs()[0]);
    assert!(bld.same_parameters(&rv) && rv.same_parameters(&bld));
    assert!(!bld.same_parameters(&PlannerConfig::cpu_scan()), "rope_values differs");
    assert!(!bld.same_parameters(&PlannerConfig { rope: PoseRopeConfig { n: 8, ..bld.rope }, ..bld.clone() }));
    let dev = crate::cpu_device();
    assert_eq!(VntPa::new(&rv, &dev).num_params(), VntPa::new(&bld, &dev).num_params());
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 tensor")
}

/// A small random context of `n` keyframes (the last `pad` of them padding) with `q`
/// queries; `tweak` perturbs the tokens of keyframes at and after that index.
fn inputs(cfg: &PlannerConfig, n: usize, pad: usize, q: usize, tweak: Option<usize>, dev: &Device) -> (ContextInput, QueryInput) {
    let t = crate::encoder::GRID * crate::encoder::GRID;
    let f = |i: usize, k: usize| (((i * 7919 + k * 104729) % 1000) as f32 / 500.0) - 1.0;
    let tokens: Vec<f32> = (0..n * t * cfg.d_token)
        .map(|i| {
            let kf = i / (t * cfg.d_token);
            let v = if kf >= n - pad { 0.0 } else { f(i, 1) };
            if tweak.is_some_and(|j| kf >= j && kf < n - pad) {
                v + 0.5
            } else {
                v
            }
        })
        .collect();
    let poses: Vec<f32> = (0..n * 3).map(|i| f(i, 2) * 4.0).collect();
    let order: Vec<f32> = (0..n).map(|j| j as f32).collect();
    let padv: Vec<bool> = (0..n).map(|j| j >= n - pad).collect();
    let robot: Vec<f32> = (0..q * 3).map(|i| f(i, 3) * 3.0).collect();
    let feats: Vec<f32> = (0..q).flat_map(|i| query_features([robot[i * 3] as f64, robot[i * 3 + 1] as f64, robot[i * 3 + 2] as f64], [1.5, -2.0])).collect();
    let ctx = ContextInput {
        tokens: Tensor::from_data(TensorData::new(tokens, [n, t, cfg.d_token]), dev),
        poses: Tensor::from_data(TensorData::new(poses, [1, n, 3]), dev),
        order: Tensor::from_data(TensorData::new(order, [1, n]), dev),
        pad: Tensor::from_data(TensorData::new(padv, [1, n]), dev),
        goal: Tensor::from_data(TensorData::new(vec![1.5f32, -2.0], [1, 2]), dev),
    };
    let qi =
        QueryInput { robot: Tensor::from_data(TensorData::new(robot, [1, q, 3]), dev), features: Tensor::from_data(TensorData::new(feats, [1, q, 3]), dev) };
    (ctx, qi)
}

fn small(arch: Arch) -> PlannerConfig {
    PlannerConfig {
        arch,
        positional: if arch == Arch::Causal { Positional::Temporal } else { Positional::Pose },
        l_map: 2,
        l_read: 1,
        pose_encoding: PoseEncoding::Fourier,
        ..PlannerConfig::cpu_rv()
    }
}

#[test]
fn baselines_have_about_as_many_parameters_as_vnt_pa() {
    let dev = crate::cpu_device();
    let reference = VntPa::new(&PlannerConfig::cpu_rv(), &dev).num_params() as f64;
    for arch in [Arch::Causal, Arch::Lstm, Arch::Sru] {
        let cfg = PlannerConfig { arch, ..PlannerConfig::cpu_rv() };
        let n = VntPa::new(&cfg, &dev).num_params() as f64;
        eprintln!("cpu-rv {arch:?}: {n} parameters (VNT-PA {reference})");
        assert!((n / reference - 1.0).abs() < 0.2, "{arch:?}: {n} parameters vs VNT-PA's {reference}");
    }
    // Fourier pose features add (6n - 4) x d weights: a fraction of a percent.
    for positional in [Positional::Temporal, Positional::Feature] {
        let lin = VntPa::new(&PlannerConfig { positional, ..PlannerConfig::cpu_rv() }, &dev).num_params();
        let cfg = PlannerConfig { positional, pose_encoding: PoseEncoding::Fourier, ..PlannerConfig::cpu_rv() };
        let four = VntPa::new(&cfg, &dev).num_params();
        assert_eq!(four - lin, (6 * cfg.rope.n - 4) * cfg.d_model, "{positional:?}");
        assert!((four as f64 / reference - 1.0).abs() < 0.05, "{positional:?}: {four} vs {reference}");
    }
}

/// The inner product of two poses' Fourier features is a sum of cosines of their
/// differences: unchanged by a translation of the world frame or psi + 2 pi, so a
/// baseline's attention can read relative pose from absolute features.
#[test]
fn fourier_pose_features_relate_two_poses_through_their_difference() {
    let dev = crate::cpu_device();
    let rope = PoseRopeConfig::paper(4);
    let feats = |p: [f32; 3], heading: bool| -> Vec<f32> {
        let t = |v: f32| Tensor::<3>::from_data(TensorData::new(vec![v], [1, 1, 1]), &dev);
        let f = fourier_pose_features(&rope, t(p[0]), t(p[1]), heading.then(|| t(p[2])));
        assert_eq!(f.dims(), [1, 1, 24]);
        f.into_data().convert::<f32>().try_to_vec::<f32>().expect("features")
    };
    let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    let (p, q) = ([3.2f32, -1.5, 0.7], [-4.1f32, 6.3, 2.9]);
    let omega = rope.position_freqs();
    let expected: f64 = omega.iter().map(|w| (w * (p[0] - q[0]) as f64).cos() + (w * (p[1] - q[1]) as f64).cos()).sum::<f64>()
        + (1..=4).map(|m| (m as f64 * (p[2] - q[2]) as f64).cos()).sum::<f64>();
    let d0 = dot(&feats(p, true), &feats(q, true));
    assert!((d0 as f64 - expected).abs() < 1e-4, "{d0} vs {expected}");
    let shift = |r: [f32; 3]| [r[0] + 7.5, r[1] - 2.25, r[2] + std::f32::consts::TAU];
    let d1 = dot(&feats(shift(p), true), &feats(shift(q), true));
    assert!((d1 - d0).abs() < 1e-4, "translated: {d1} vs {d0}");
    // No heading: its 2n features are zero.
    let g = feats(p, false);
    assert!(g[16..].iter().all(|&v| v == 0.0) && g[..16].iter().any(|&v| v != 0.0), "{g:?}");
}

/// The summarizer's folded products (key projection folded into the query, values
/// projected after pooling, positional embeddings pooled apart) give the attention pool
/// written out: every token projected to keys and values, scored, pooled.
#[test]
fn folded_summarizer_equals_the_attention_pool_written_out() {
    let dev = crate::cpu_device();
    dev.seed(31);
    let cfg = PlannerConfig::cpu_rv();
    assert!(cfg.summarizer_pos);
    let m = VntPa::new(&cfg, &dev);
    let (ctx, _) = inputs(&cfg, 3, 0, 1, None, &dev);
    let fast = vals(m.summarize(ctx.tokens.clone()));
    let [bn, t, de] = ctx.tokens.dims();
    let (d, hs) = (cfg.d_model, cfg.summarizer_heads);
    let dhs = d / hs;
    let pos = m.pool_pos.as_ref().expect("summarizer_pos").val();
    let x = (ctx.tokens.clone() + pos.unsqueeze_dim::<3>(0)).reshape([bn * t, de]);
    let keys = x.clone().matmul(m.pool_wk.val()).reshape([bn, t, hs, dhs]);
    let values = (x.matmul(m.pool_wv.val()) + m.pool_bv.val().unsqueeze_dim::<2>(0)).reshape([bn, t, hs, dhs]);
    let logits = (keys * m.pool_query.val().reshape([1, 1, hs, dhs])).sum_dim(3).mul_scalar(1.0 / (dhs as f64).sqrt()); // [bn, t, hs, 1]
    let attn = softmax(logits, 1);
    let pooled = (attn * values).sum_dim(1).reshape([bn, d]);
    let slow = vals(m.pool_out.forward(gelu(pooled)));
    assert_eq!(fast.len(), slow.len());
    for (a, b) in fast.iter().zip(&slow) {
        assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
    }
}

/// The read-out from cached keys and values is the read-out from the memory, on padded
/// contexts, for every positional scheme of VNT.
#[test]
fn cached_read_equals_the_read_from_memory() {
    let dev = crate::cpu_device();
    for (seed, positional) in [(21, Positional::Pose), (22, Positional::Temporal), (23, Positional::Feature)] {
        dev.seed(seed);
        let cfg = PlannerConfig { positional, l_read: 2, ..small(Arch::Vnt) };
        let m = VntPa::new(&cfg, &dev);
        let (ctx, q) = inputs(&cfg, 6, 2, 4, None, &dev);
        let gc = m.goal_context(&ctx);
        let plain = vals(m.read(&gc, &q));
        let cached = m.with_read_cache(gc);
        assert_eq!(cached.read_kv.len(), 2);
        let fast = vals(m.read(&cached, &q));
        assert_eq!(plain.len(), fast.len());
        for (a, b) in plain.iter().zip(&fast) {
            assert!((a - b).abs() < 1e-5, "{positional:?}: {a} vs {b}");
        }
    }
}

/// The Causal Transformer's read-out of Q queries at once equals running each query as
/// the last token of its own causal sequence, and no keyframe sees a later one.
#[test]
fn causal_read_equals_the_query_appended_last() {
    let dev = crate::cpu_device();
    dev.seed(11);
    let cfg = small(Arch::Causal);
    let m = VntPa::new(&cfg, &dev);
    let (ctx, q) = inputs(&cfg, 5, 0, 3, None, &dev);
    let gc = m.goal_context(&ctx);
    let fast = vals(m.read(&gc, &q));
    let d = cfg.d_model;
    // The full sequence: goal, keyframes, query; one query at a time.
    let e = m.summarize(ctx.tokens.clone()).reshape([1, 5, d]);
    let p = &ctx.poses;
    let e = e + m.pose_feat(p.clone().narrow(2, 0, 1), p.clone().narrow(2, 1, 1), Some(p.clone().narrow(2, 2, 1))).expect("pose features");
    let g = ctx.goal.clone().reshape([1, 1, 2]);
    let goal = m.goal_token.val().reshape([1, 1, d]) + m.pose_feat(g.clone().narrow(2, 0, 1), g.narrow(2, 1, 1), None).expect("goal feature");
    for qi in 0..3 {
        let r = q.robot.clone().narrow(1, qi, 1);
        let z = m.query_hidden.forward(gelu(m.query_in.forward(q.features.clone().narrow(1, qi, 1))))
            + m.pose_feat(r.clone().narrow(2, 0, 1), r.clone().narrow(2, 1, 1), Some(r.narrow(2, 2, 1))).expect("robot feature");
        let mut x = Tensor::cat(vec![goal.clone(), e.clone(), z], 1);
        let t = Tensor::<2>::from_data(TensorData::new((0..7).map(|i| i as f32).collect::<Vec<_>>(), [1, 7]), &dev);
        let rot = m.value_mode(Rotation::temporal(3 * cfg.rope.n, 100.0, t));
        for blk in &m.map_blocks {
            x = blk.forward_causal(x, Some(&rot), None, true).0;
        }
        let slow = vals(m.read_norm.forward(x.narrow(1, 6, 1)));
        for (a, b) in fast[qi * d..(qi + 1) * d].iter().zip(&slow) {
            assert!((a - b).abs() < 1e-4, "query {qi}: {a} vs {b}");
        }
    }
    // Causality: changing keyframes from index 3 on leaves the goal and keyframes 0..3 alone.
    let (ctx2, _) = inputs(&cfg, 5, 0, 3, Some(3), &dev);
    let (a, b) = (vals(gc.memory.clone()), vals(m.goal_context(&ctx2).memory));
    assert!(a[..4 * d].iter().zip(&b[..4 * d]).all(|(u, v)| (u - v).abs() < 1e-5), "an earlier token saw a later keyframe");
    assert!(a[4 * d..].iter().zip(&b[4 * d..]).any(|(u, v)| (u - v).abs() > 1e-4), "the changed keyframes changed nothing");
}

/// Under poses only the summarizer's weights stay out of autodiff through everything a
/// training run does to them: construction, a replica's fork, a checkpoint's reload.
#[test]
fn poses_only_leaves_the_summarizer_untracked() {
    let dev = crate::cpu_device().autodiff();
    let summarizer = |m: &VntPa| {
        let mut w = vec![m.pool_query.val(), m.pool_wk.val(), m.pool_wv.val(), m.pool_out.weight.val()];
        w.extend(m.pool_pos.as_ref().map(|p| p.val()));
        (w, m.pool_bv.val().is_tracked(), m.goal_token.val().is_tracked())
    };
    let cfg = PlannerConfig { l_map: 1, l_read: 1, poses_only: true, ..PlannerConfig::cpu_rv() };
    let path = std::env::temp_dir().join(format!("vnt-poses-only-{}.bpk", std::process::id()));
    let m = VntPa::new(&cfg, &dev);
    m.clone().save_file(&path).unwrap();
    let reloaded = VntPa::new(&cfg, &dev).try_load_file(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    for (what, model) in [("new", m.clone()), ("forked", m.fork(&dev)), ("reloaded", reloaded)] {
        let (w, bv, goal) = summarizer(&model);
        assert!(w.iter().all(|t| !t.is_tracked()) && !bv, "{what}: a summarizer weight is tracked");
        assert!(goal, "{what}: the goal token must still train");
    }
    let full = VntPa::new(&PlannerConfig { poses_only: false, ..cfg }, &dev);
    assert!(summarizer(&full).0.iter().all(|t| t.is_tracked()), "the full model trains its summarizer");
}

/// A batch of two contexts, the second half padding: the real keyframes get the
/// summaries of `summarize`, the padded ones none (zero), so skipping them is exact.
#[test]
fn summarize_context_summarizes_only_real_keyframes() {
    let dev = crate::cpu_device();
    dev.seed(5);
    let cfg = small(Arch::Vnt);
    let m = VntPa::new(&cfg, &dev);
    let (a, _) = inputs(&cfg, 4, 0, 1, None, &dev);
    let (b, _) = inputs(&cfg, 4, 2, 1, Some(0), &dev);
    let ctx = ContextInput {
        tokens: Tensor::cat(vec![a.tokens.clone(), b.tokens.clone()], 0),
        poses: Tensor::cat(vec![a.poses.clone(), b.poses.clone()], 0),
        order: Tensor::cat(vec![a.order.clone(), b.order.clone()], 0),
        pad: Tensor::cat(vec![a.pad.clone(), b.pad.clone()], 0),
        goal: Tensor::cat(vec![a.goal.clone(), b.goal.clone()], 0),
    };
    let d = cfg.d_model;
    let packed = vals(m.summarize_context(&ctx));
    let all = vals(m.summarize(ctx.tokens.clone()));
    assert_eq!(packed.len(), 8 * d);
    for row in 0..8 {
        let (p, f) = (&packed[row * d..(row + 1) * d], &all[row * d..(row + 1) * d]);
        if row >= 6 {
            assert!(p.iter().all(|&x| x == 0.0), "padded row {row} was summarized");
        } else {
            let diff = p.iter().zip(f).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(diff < 1e-5, "row {row}: {diff}");
            assert!(f.iter().any(|&x| x != 0.0));
        }
    }
}

/// Padding keyframes changes nothing for any architecture; the recurrent and causal
/// baselines depend on the context's order, VNT-PA does not.
#[test]
fn padding_is_ignored_and_only_the_baselines_depend_on_context_order() {
    let dev = crate::cpu_device();
    for arch in [Arch::Vnt, Arch::Causal, Arch::Lstm, Arch::Sru] {
        dev.seed(13);
        let cfg = small(arch);
        let m = VntPa::new(&cfg, &dev);
        let out = |ctx: &ContextInput, q: &QueryInput| vals(m.read(&m.goal_context(ctx), q));
        let (ctx, q) = inputs(&cfg, 4, 0, 2, None, &dev);
        let base = out(&ctx, &q);
        let (padded, q2) = inputs(&cfg, 6, 2, 2, None, &dev);
        // The padded context's first four keyframes are the same as `ctx`'s.
        let padded = ContextInput {
            tokens: Tensor::cat(vec![ctx.tokens.clone(), padded.tokens.narrow(0, 4, 2)], 0),
            poses: Tensor::cat(vec![ctx.poses.clone(), padded.poses.narrow(1, 4, 2)], 1),
            ..padded
        };
        let with_pad = out(&padded, &q2);
        assert!(base.iter().zip(&with_pad).all(|(a, b)| (a - b).abs() < 1e-4), "{arch:?}: padding changed the read-out");
        // Reverse the context (tokens, poses and exploration order together).
        let rev = [3usize, 2, 1, 0];
        let t = ctx.tokens.dims()[1];
        let tokens = Tensor::cat(rev.iter().map(|&j| ctx.tokens.clone().narrow(0, j, 1)).collect(), 0);
        let poses = Tensor::cat(rev.iter().map(|&j| ctx.poses.clone().narrow(1, j, 1)).collect(), 1);
        assert_eq!(tokens.dims()[1], t);
        let reversed = out(&ContextInput { tokens, poses, ..ctx.clone() }, &q);
        let moved = base.iter().zip(&reversed).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        if arch == Arch::Vnt {
            assert!(moved < 1e-4, "VNT-PA depends on context order: {moved}");
        } else {
            assert!(moved > 1e-3, "{arch:?} ignores the exploration order: {moved}");
        }
    }
}

#[test]
fn damaged_weights_fail_their_load_with_the_file_named_and_never_panic() {
    let dir = std::env::temp_dir().join(format!("vnt-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights");
    let good = std::fs::read(shipped.join("vnt-pa-cpu.bpk")).expect("shipped weights");
    std::fs::copy(shipped.join("vnt-pa-cpu.json"), dir.join("w.json")).expect("sidecar");
    let path = dir.join("w.bpk");
    std::fs::write(&path, &good).expect("write");
    VntPa::load(&path, &crate::cpu_device()).expect("the shipped weights load");
    // burn-pack checks each tensor's byte range against its shape and dtype and the file's
    // length (the `weights` fuzz target holds it to that); what is left to the loader is
    // a file it cannot parse, or one of another model.
    let mut flipped = good.clone();
    flipped[1] ^= 0x40;
    let encoder = std::fs::read(shipped.join("encoder-patch-cnn-v1.bpk")).expect("encoder weights");
    let cases = [
        ("a truncated file", good[..good.len() / 2].to_vec()),
        ("a header byte flipped", flipped),
        ("an empty file", vec![]),
        ("the encoder's weights", encoder),
    ];
    for (what, bytes) in cases {
        std::fs::write(&path, &bytes).expect("write");
        let r = std::panic::catch_unwind(|| VntPa::load(&path, &crate::cpu_device()).map(|_| ()));
        let err = r.unwrap_or_else(|_| panic!("{what}: the load panicked")).expect_err(what).to_string();
        assert!(err.contains("w.bpk"), "{what}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
