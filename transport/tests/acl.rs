//! zenoh access control configured from an allow list: a peer can publish through a session
//! only on the keys it accepts, neither to the session itself nor, routed, to the session's
//! other peers (a forged pose from one client must not reach a monitor on another).

use messages::{topics, Goal, RobotPose};
use std::time::{Duration, Instant};
use transport::{acl_put_keys, Backend, Context, PublisherOptions, ZenohConfig};

fn port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("port")
}

/// (real poses, forged poses) a monitor saw, and goals the robot took from the attacker.
fn run(stack: &str, acl: bool) -> (u64, u64, u64) {
    let ep = format!("tcp/127.0.0.1:{}", port());
    let robot_cfg = ZenohConfig { accept_puts: acl.then(|| acl_put_keys(stack, &["planner/goal"])), ..ZenohConfig::peer(&[&ep], &[]) };
    let robot = Context::new(&Backend::Zenoh(robot_cfg), stack, "robot").expect("robot");
    let monitor = Context::new(&Backend::Zenoh(ZenohConfig::client(&[&ep])), stack, "monitor").expect("monitor");
    let attacker = Context::new(&Backend::Zenoh(ZenohConfig::client(&[&ep])), stack, "attacker").expect("attacker");
    let poses = monitor.subscriber(topics::ROBOT_POSE).expect("sub");
    let goals = robot.subscriber(topics::GOAL).expect("sub");
    let mut real = robot.publisher(topics::ROBOT_POSE, PublisherOptions::default()).expect("pub");
    let mut forged = attacker.publisher(topics::ROBOT_POSE, PublisherOptions::default()).expect("pub");
    let mut goal = attacker.publisher(topics::GOAL, PublisherOptions::default()).expect("pub");
    std::thread::sleep(Duration::from_millis(500));
    let (mut n_real, mut n_forged, mut n_goals) = (0, 0, 0);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        let mut p = RobotPose::default();
        p.world_from_base.position_m = [1.0, 0.0, 0.0];
        real.publish(&p, &[]).expect("publish");
        p.world_from_base.position_m = [666.0, 0.0, 0.0];
        forged.publish(&p, &[]).expect("publish");
        goal.publish(&Goal { goal_id: 9, ..Default::default() }, &[]).expect("publish");
        std::thread::sleep(Duration::from_millis(50));
        while let Some(m) = poses.try_recv().expect("recv") {
            match m.header().world_from_base.position_m[0] {
                666.0 => n_forged += 1,
                _ => n_real += 1,
            }
        }
        while goals.try_recv().expect("recv").is_some() {
            n_goals += 1;
        }
    }
    // Control traffic (liveliness, on verbatim `@nodes` keys) still passes.
    let live = monitor.live_nodes(Duration::from_secs(1)).expect("live nodes");
    assert!(live.iter().any(|n| n == "robot"), "the monitor sees the robot's session: {live:?}");
    (n_real, n_forged, n_goals)
}

#[test]
fn a_peer_publishes_only_on_the_keys_the_session_accepts() {
    let (real, forged, goals) = run(&format!("acl{}", std::process::id()), true);
    assert!(real > 10, "the monitor sees the robot's own poses: {real}");
    assert_eq!(forged, 0, "a forged pose reached the monitor through the robot's session");
    assert!(goals > 10, "goals on the accepted key still arrive: {goals}");
    // The same without access control: the forged poses do get through, so the check above
    // is what the ACL does.
    let (_, forged, _) = run(&format!("noacl{}", std::process::id()), false);
    assert!(forged > 0, "without access control a client's put is routed to the other client");
}
