//! The example vehicle driver (`examples/kinematic_vehicle.rs`) speaks the
//! robot-side contract over a real Zenoh session: it follows a goal to the
//! end and says so, turns to face, and answers a camera trigger with a
//! photo it wrote.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role, ZenohParams};
use bestshot_proto::keys::Name;
use bestshot_proto::robot::{
    Goal, MotionState, PhotoRequest, PhotoStatus, RobotMessage, RobotTopic, CONTRACT_VERSION, MISSION_FRAME,
};

fn name(s: &str) -> Name {
    Name::new("test", s).unwrap()
}

/// Kills the driver if the test fails first.
struct Guard(Child);
impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The first robot message `pick` accepts, within a generous bound (not a
/// latency assertion: a broken driver must not hang the suite).
async fn next<T>(rx: &mut FleetEvents, mut pick: impl FnMut(&RobotMessage) -> Option<T>) -> T {
    tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            if let Some(FleetEvent::Robot(m)) = rx.recv().await {
                if let Some(t) = pick(&m) {
                    return t;
                }
            }
        }
    })
    .await
    .expect("no such message from the vehicle within 30 s")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_example_vehicle_follows_a_goal_and_answers_a_trigger() {
    let fleet = name(&format!("contract-{}", std::process::id()));
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let params = ZenohParams { listen: vec![format!("tcp/127.0.0.1:{port}")], ..ZenohParams::default() };
    // This side plays the agent: it publishes goals and triggers for r0.
    let (link, mut rx) = FleetLink::open(&params, fleet.clone(), name("r0"), Role::Robot).await.unwrap();
    link.subscribe_robot(Some(&name("r0")), &RobotTopic::FROM_ROBOT).await.unwrap();
    let exe = std::env::current_exe().unwrap();
    let example = exe.parent().unwrap().parent().unwrap().join("examples").join("kinematic_vehicle");
    assert!(example.exists(), "{} was not built: `cargo test -p bestshot` builds the examples", example.display());
    let photos = std::env::temp_dir().join(format!("bestshot-contract-{}", std::process::id()));
    let _driver = Guard(
        Command::new(&example)
            .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--fleet", fleet.as_str(), "--robot", "r0"])
            .args(["--start", "1,1", "--speed", "20", "--period", "0.05", "--duration", "60", "--photos"])
            .arg(&photos)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // It reports where it is.
    let first = next(&mut rx, |m| match m {
        RobotMessage::Pose(p) => Some(p.clone()),
        _ => None,
    })
    .await;
    assert_eq!(first.position, [1.0, 1.0, 0.0]);
    assert_eq!(first.frame, MISSION_FRAME);
    // A goal: two waypoints, then face a point.
    let goal = Goal {
        contract: CONTRACT_VERSION,
        robot: name("r0"),
        goal: 1,
        stamp_ns: 1,
        frame: MISSION_FRAME.into(),
        path: vec![[5.0, 1.0, 0.0], [5.0, 5.0, 0.0]],
        face: Some([5.0, 20.0, 0.0]),
    };
    link.publish_robot(&RobotMessage::Goal(goal)).await.unwrap();
    next(&mut rx, |m| match m {
        RobotMessage::Status(s) if s.goal == 1 && s.state == MotionState::Arrived => Some(()),
        RobotMessage::Status(s) if s.state == MotionState::Failed => panic!("goal failed: {}", s.reason),
        _ => None,
    })
    .await;
    let at = next(&mut rx, |m| match m {
        RobotMessage::Pose(p) => Some(p.clone()),
        _ => None,
    })
    .await;
    assert!((at.position[0] - 5.0).abs() < 1e-6 && (at.position[1] - 5.0).abs() < 1e-6, "{at:?}");
    assert!((at.heading - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "it faces the goal's point: {at:?}");
    assert!(!at.moving);
    // A camera trigger: the answer names the request, the pose and a file.
    let trigger = PhotoRequest {
        contract: CONTRACT_VERSION,
        robot: name("r0"),
        request: 7,
        stamp_ns: 2,
        frame: MISSION_FRAME.into(),
        position: at.position,
        look_at: [5.0, 20.0, 0.0],
    };
    link.publish_robot(&RobotMessage::Trigger(trigger)).await.unwrap();
    let photo = next(&mut rx, |m| match m {
        RobotMessage::Photo(p) => Some(p.clone()),
        _ => None,
    })
    .await;
    assert_eq!((photo.request, photo.status), (7, PhotoStatus::Taken), "{photo:?}");
    assert_eq!(photo.position, at.position);
    assert!(std::fs::read(&photo.image).unwrap().starts_with(b"P5\n64 48\n"), "{}", photo.image);
    link.close().await.unwrap();
    std::fs::remove_dir_all(&photos).ok();
}
