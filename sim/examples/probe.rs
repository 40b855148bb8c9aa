use sim::explore::{explore, ExploreConfig};
use sim::procgen::{generate, ProcgenConfig, Split};
use sim::rng::Rng;
use sim::*;
fn main() {
    let renderer = DepthRenderer::new(CameraConfig::default());
    let t = std::time::Instant::now();
    let w = generate(Split::Val, 0, &ProcgenConfig::default());
    let n = 2000;
    for k in 0..n { let _ = renderer.render(&w, 5.0 + (k % 7) as f64 * 0.1, 5.0, k as f64 * 0.1, None); }
    println!("render {:.1} us/frame", t.elapsed().as_secs_f64() / n as f64 * 1e6);
    for k in 0..6 {
        let w = generate(Split::Val, k, &ProcgenConfig::default());
        let nav = w.nav_grid(ROBOT_RADIUS_M);
        let comp = nav.largest_component().unwrap();
        let mut rng = Rng::new(k as u64);
        let s = sim::episodes::random_free_point(&nav, comp, &mut rng).unwrap();
        let t = std::time::Instant::now();
        let run = explore(&w, &nav, &renderer, Pose2::new(s.0, s.1, 0.0), &ExploreConfig::default());
        println!("{} area {:.0} m2 frames {} path {:.1} cov {:.3} coll {} time {:.2}s", w.name, nav.free_area_m2(), run.poses.len(), run.path_length_m, run.coverage, run.collisions, t.elapsed().as_secs_f64());
        if k == 0 {
            let img = sim::render::top_down(&w, &nav, &sim::render::Overlay { exploration: Some(&run.poses), ..Default::default() }, 2);
            img.save("/tmp/probe_topdown.png").unwrap();
            let d = renderer.render(&w, run.poses[run.poses.len()/2].x, run.poses[run.poses.len()/2].y, run.poses[run.poses.len()/2].heading, None);
            sim::render::depth_png(&d, 8.0).save("/tmp/probe_depth.png").unwrap();
        }
    }
}
#[allow(dead_code)]
fn debug0() {}
