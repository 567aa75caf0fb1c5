//! Two endpoints of a stack exchange messages through iceoryx2 shared memory.

use tactus_ipc::bus::{GoalTopic, SampleTopic};
use tactus_ipc::{Bus, JointSample, Side, Stamp, TrajectoryGoal};

fn prefix(name: &str) -> String {
    format!("tactus-test-{}-{name}", std::process::id())
}

#[test]
fn samples_travel_and_latest_keeps_the_newest() {
    let p = prefix("samples");
    let a = Bus::new(&p, "pub").unwrap();
    let b = Bus::new(&p, "sub").unwrap();
    let publisher = a.publisher::<SampleTopic>().unwrap();
    let subscriber = b.subscriber::<SampleTopic>().unwrap();
    assert_eq!(subscriber.publishers(), 1);
    for tick in 1..=5 {
        let s = JointSample {
            robot: Stamp {
                tick,
                monotonic_ns: 0,
            },
            ..JointSample::default()
        };
        publisher.send(&s).unwrap();
    }
    assert_eq!(subscriber.next().unwrap().unwrap().robot.tick, 1);
    assert_eq!(subscriber.latest().unwrap().unwrap().robot.tick, 5);
    assert!(subscriber.next().unwrap().is_none());
    assert_eq!(
        a.service_name::<SampleTopic>(),
        format!("{p}/sampler/joints")
    );
}

#[test]
fn prefixes_keep_stacks_apart() {
    let a = Bus::new(&prefix("one"), "a").unwrap();
    let b = Bus::new(&prefix("two"), "b").unwrap();
    let publisher = a.publisher::<GoalTopic>().unwrap();
    let other = b.subscriber::<GoalTopic>().unwrap();
    publisher
        .send(&TrajectoryGoal::target(1, Side::Left, [0.0; 7], 10))
        .unwrap();
    assert!(other.next().unwrap().is_none());
}

#[test]
fn a_slow_reader_loses_nothing_within_the_buffer() {
    use tactus_ipc::bus::RobotStateTopic;
    let p = prefix("burst");
    let a = Bus::new(&p, "pub").unwrap();
    let publisher = a.publisher::<RobotStateTopic>().unwrap();
    let subscriber = a.subscriber::<RobotStateTopic>().unwrap();
    assert_eq!(subscriber.buffer_size(), 4096);
    for tick in 0..3000 {
        let s = JointSample {
            robot: Stamp {
                tick,
                monotonic_ns: 0,
            },
            ..JointSample::default()
        };
        publisher.send(&s).unwrap();
    }
    let mut n = 0;
    while let Some(s) = subscriber.next().unwrap() {
        assert_eq!(s.robot.tick, n);
        n += 1;
    }
    assert_eq!(n, 3000);
}
