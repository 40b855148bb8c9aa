//! `vnt bench matmul`: this machine's fp32 matmul throughput, on a large square product (the
//! peak the planner's FLOP figures are compared with) and on the shapes the planner's stages
//! multiply, once through the `gemm` crate that Burn flex calls and once through Burn flex
//! tensors, on one thread and on every thread of the pool.

use models::burn::prelude::*;
use rayon::prelude::*;
use std::time::Instant;

/// One product: `batch` independent `[m, k] x [k, n]`.
#[derive(Clone, Copy)]
pub struct Shape {
    pub name: &'static str,
    pub batch: usize,
    pub m: usize,
    pub k: usize,
    pub n: usize,
}

impl Shape {
    pub fn flops(&self) -> f64 {
        2.0 * (self.batch * self.m * self.k * self.n) as f64
    }
}

/// The planner's products at `vnt bench train`'s default shapes (`cpu-rv`: d = 144, 6 heads of
/// 24, FFN 576; 8 contexts of 161 tokens, 96 queries each, 930 real keyframes of 256 patch
/// tokens of 32) and a square product for the peak.
pub fn planner_shapes() -> Vec<Shape> {
    let s = |name, batch, m, k, n| Shape { name, batch, m, k, n };
    vec![
        s("peak_square_1024", 1, 1024, 1024, 1024),
        s("map_q_proj", 1, 8 * 161, 144, 144),
        s("map_kv_proj", 1, 8 * 161, 144, 288),
        s("map_ffn_in", 1, 8 * 161, 144, 576),
        s("map_ffn_out", 1, 8 * 161, 576, 144),
        s("map_scores", 8 * 6, 161, 24, 161),
        s("map_attn_values", 8 * 6, 161, 161, 24),
        s("read_q_proj", 1, 8 * 96, 144, 144),
        s("read_scores", 8 * 6, 96, 24, 161),
        s("gru_hidden", 1, 8 * 96, 144, 432),
        s("summarize_logits", 1, 930 * 256, 32, 6),
        s("summarize_pool", 930, 6, 256, 32),
    ]
}

fn fill(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = sim::rng::Rng::new(seed);
    (0..len).map(|_| rng.range(-1.0, 1.0) as f32).collect()
}

/// Seconds per call of `f`, the best of `reps` timed batches after one warm-up (the floor
/// of what the machine does, as a peak should be).
fn best_seconds(reps: usize, min_flops: f64, flops: f64, mut f: impl FnMut()) -> f64 {
    f();
    // Enough calls per batch that one batch takes a measurable time (~>= 20 ms).
    let calls = ((min_flops / flops).ceil() as usize).max(1);
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        for _ in 0..calls {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() / calls as f64);
    }
    best
}

/// The raw `gemm` call Burn flex makes for a contiguous row-major product.
fn gemm_raw(s: &Shape, a: &[f32], b: &[f32], c: &mut [f32], threads: usize) {
    let (m, k, n) = (s.m, s.k, s.n);
    let one = |a: &[f32], b: &[f32], c: &mut [f32], par: gemm::Parallelism| {
        // SAFETY: `a` is m x k, `b` k x n and `c` m x n, all row-major and in bounds (the
        // caller sizes them from the same shape); `c` is written, never read (read_dst false).
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                0.0f32,
                1.0f32,
                false,
                false,
                false,
                par,
            );
        }
    };
    if s.batch == 1 {
        let par = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
        one(a, b, c, par);
    } else if threads > 1 {
        c.par_chunks_mut(m * n).zip(a.par_chunks(m * k)).zip(b.par_chunks(k * n)).for_each(|((c, a), b)| one(a, b, c, gemm::Parallelism::None));
    } else {
        for ((c, a), b) in c.chunks_mut(m * n).zip(a.chunks(m * k)).zip(b.chunks(k * n)) {
            one(a, b, c, gemm::Parallelism::None);
        }
    }
}

pub fn bench_matmul(reps: usize) -> anyhow::Result<()> {
    let threads_all = rayon::current_num_threads();
    let mut rows = vec![];
    let mut peak = 0.0f64;
    let mut peak_one = 0.0f64;
    for s in planner_shapes() {
        let a = fill(s.batch * s.m * s.k, 1);
        let b = fill(s.batch * s.k * s.n, 2);
        let mut c = vec![0.0f32; s.batch * s.m * s.n];
        let dev = models::cpu_device();
        let ta = Tensor::<3>::from_data(TensorData::new(a.clone(), [s.batch, s.m, s.k]), &dev);
        let tb = Tensor::<3>::from_data(TensorData::new(b.clone(), [s.batch, s.k, s.n]), &dev);
        let mut row = serde_json::Map::new();
        row.insert("shape".into(), serde_json::json!(s.name));
        row.insert("batch_m_k_n".into(), serde_json::json!([s.batch, s.m, s.k, s.n]));
        row.insert("mflop".into(), serde_json::json!(s.flops() / 1e6));
        for threads in [1, threads_all] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
            let raw = pool.install(|| best_seconds(reps, 5e8, s.flops(), || gemm_raw(&s, &a, &b, &mut c, threads)));
            let burn = pool.install(|| {
                best_seconds(reps, 5e8, s.flops(), || {
                    std::hint::black_box(ta.clone().matmul(tb.clone()).into_data());
                })
            });
            let (graw, gburn) = (s.flops() / raw / 1e9, s.flops() / burn / 1e9);
            if s.name.starts_with("peak") {
                if threads == threads_all {
                    peak = graw.max(gburn);
                }
                if threads == 1 {
                    peak_one = graw.max(gburn);
                }
            }
            row.insert(format!("gemm_gflops_{threads}t"), serde_json::json!(graw));
            row.insert(format!("burn_flex_gflops_{threads}t"), serde_json::json!(gburn));
            if threads_all == 1 {
                break;
            }
        }
        rows.push(serde_json::Value::Object(row));
    }
    println!(
        "{}",
        serde_json::json!({"bench": "matmul", "dtype": "f32", "rayon_threads": threads_all, "avx512f": has_avx512f(),
            "peak_gflops": peak, "peak_gflops_one_thread": peak_one, "rows": rows})
    );
    Ok(())
}

#[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
fn has_avx512f() -> bool {
    std::is_x86_feature_detected!("avx512f")
}

#[cfg(not(any(target_arch = "x86", target_arch = "x86_64")))]
fn has_avx512f() -> bool {
    false
}

/// The peak the stage figures of `vnt bench train` and `vnt bench planner` are set against:
/// the square product through `gemm` on every thread of the current pool, best of 5.
pub fn measured_peak_gflops() -> f64 {
    let s = Shape { name: "peak_square_1024", batch: 1, m: 1024, k: 1024, n: 1024 };
    let (a, b) = (fill(s.m * s.k, 1), fill(s.k * s.n, 2));
    let mut c = vec![0.0f32; s.m * s.n];
    let threads = rayon::current_num_threads();
    s.flops() / best_seconds(5, 5e8, s.flops(), || gemm_raw(&s, &a, &b, &mut c, threads)) / 1e9
}
