//! Data generation, training and closed-loop evaluation, end to end on a small set.

use models::burn::module::Module;
use models::encoder::{PatchCnn, PatchEncoder, PatchEncoderConfig};
use models::planner::{PlannerConfig, VntPa};
use pipeline::bags::generate_episodes;
use pipeline::cache::build_cache;
use pipeline::samples::{generate_samples, SampleConfig};
use pipeline::train::{train, TrainConfig};

fn encoder() -> PatchEncoder {
    let shipped = tests::weights_dir().join("encoder-patch-cnn-v1.bpk");
    if shipped.exists() {
        return PatchEncoder::load(&shipped, models::cpu_device()).expect("shipped encoder loads");
    }
    let dev = models::cpu_device();
    dev.seed(5);
    PatchEncoder::from_model(PatchCnn::new(&PatchEncoderConfig::default(), &dev), PatchEncoderConfig::default(), dev)
}

#[test]
fn training_learns_resumes_exactly_and_evaluation_is_deterministic() {
    let bags = tests::small_bags(2);
    assert!(bags.bags.iter().all(|b| !b.keyframes.is_empty()));
    let cache = build_cache(&bags, &encoder(), false, &|_| {}).expect("cache");
    assert_eq!(cache.index.bags.len(), bags.bags.len());
    let samples = generate_samples(&bags, &SampleConfig { goals_per_bag: 6, ..Default::default() }, 1, &|_| {});
    assert!(samples.queries() > 20);
    let planner = PlannerConfig { l_map: 2, l_read: 1, ..PlannerConfig::cpu_aux() };
    let cfg = TrainConfig { steps: 40, contexts_per_batch: 4, queries_per_context: 4, warmup_steps: 5, peak_lr: 2e-3, checkpoint_every: 20, ..Default::default() };
    let dev = models::cpu_device().autodiff();
    let tmp = std::env::temp_dir().join(format!("vnt-train-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let mut losses = vec![];
    train(&planner, &cfg, &samples, &cache, &tmp.join("full"), &dev, None, &mut |_, l, _, _| losses.push(l)).expect("train");
    let first: f32 = losses[..5].iter().sum::<f32>() / 5.0;
    let last: f32 = losses[losses.len() - 5..].iter().sum::<f32>() / 5.0;
    assert!(last < first - 0.2, "loss did not drop: {first} -> {last}");

    // Stop at step 20, resume to 40: the same losses as the uninterrupted run.
    let mut l1 = vec![];
    train(&planner, &cfg, &samples, &cache, &tmp.join("resumed"), &dev, Some(20), &mut |_, l, _, _| l1.push(l)).expect("first half");
    let mut l2 = vec![];
    let model = train(&planner, &cfg, &samples, &cache, &tmp.join("resumed"), &dev, None, &mut |_, l, _, _| l2.push(l)).expect("resume");
    assert_eq!(l1.len() + l2.len(), losses.len());
    for (a, b) in l1.iter().chain(&l2).zip(&losses) {
        assert!((a - b).abs() < 1e-4, "resumed {a} vs uninterrupted {b}");
    }

    // Closed loop: the same seed gives the same outcomes.
    let eps = generate_episodes(&bags, 2, 9);
    let plain = models::cpu_device();
    let m: VntPa = model.valid();
    let a = pipeline::eval::evaluate(&m, &eps, &bags, &cache, &Default::default(), &plain, &|_| {});
    let b = pipeline::eval::evaluate(&m, &eps, &bags, &cache, &Default::default(), &plain, &|_| {});
    assert_eq!(a.len(), eps.episodes.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.result, y.result);
        assert!(x.result.steps <= 500);
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
