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

#[test]
fn only_one_process_commands_the_robot_and_every_message_names_its_sender() {
    use tactus_ipc::JointCommand;
    use tactus_ipc::bus::RobotCommandTopic;
    let p = prefix("one-commander");
    let robot = Bus::new(&p, "robot").unwrap();
    let commands = robot.subscriber::<RobotCommandTopic>().unwrap();
    let interp = Bus::new(&p, "interp").unwrap();
    let first = interp.publisher::<RobotCommandTopic>().unwrap();
    let intruder = Bus::new(&p, "intruder").unwrap();
    let refused = intruder.publisher::<RobotCommandTopic>();
    assert!(
        refused.is_err(),
        "a second commander could open robot/command"
    );
    first.send(&JointCommand::default()).unwrap();
    let (sender, _) = commands.next_with_sender().unwrap().unwrap();
    assert_eq!(sender, first.id());
    // Once the first is gone (a restarted interpolator), a new one may command, under a new
    // id the robot can tell apart.
    drop(first);
    let second = intruder.publisher::<RobotCommandTopic>().unwrap();
    second.send(&JointCommand::default()).unwrap();
    let (sender, _) = commands.next_with_sender().unwrap().unwrap();
    assert_eq!(sender, second.id());
    assert_ne!(sender, 0);
}

/// What a second user tries against the stack whose iceoryx2 folder is `root` (run as that
/// user by the test below): every attempt must fail.
fn intrude(root: &str) {
    use tactus_ipc::IpcError;
    let refused = |what: &str, r: std::io::Result<()>| match r {
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {}
        other => panic!("{what}: {other:?} (expected permission denied)"),
    };
    refused(
        "listing the owner's iceoryx2 folder",
        std::fs::read_dir(root).map(|_| ()),
    );
    let owners = format!("iox2_u{}_", std::env::var("TACTUS_INTRUDER_UID").unwrap());
    let mut segments = 0;
    for entry in std::fs::read_dir("/dev/shm").unwrap() {
        let entry = entry.unwrap();
        if entry.file_name().to_string_lossy().starts_with(&owners) {
            match std::fs::File::open(entry.path()) {
                // Gone between the listing and the open: the owner's other tests, which run
                // beside this one, remove their segments as they end.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                r => refused("reading the owner's shared memory", r.map(|_| ())),
            }
            segments += 1;
        }
    }
    assert!(segments > 0, "no shared memory of the owner's stack to try");
    // Joining the stack through the owner's folder is refused, saying whose it is.
    let prefix = std::env::var("TACTUS_INTRUDER_PREFIX").unwrap();
    match Bus::new(&prefix, "intruder") {
        Err(IpcError::Root { why, .. }) => assert!(why.contains("belongs to user"), "{why}"),
        Err(e) => panic!("refused, but not for the folder's owner: {e}"),
        Ok(_) => panic!("a second user joined the owner's stack"),
    }
}

#[test]
fn another_user_can_neither_open_nor_read_a_stack() {
    use std::os::unix::fs::PermissionsExt;
    use std::os::unix::process::CommandExt;
    if let Ok(root) = std::env::var("TACTUS_INTRUDER_ROOT") {
        return intrude(&root);
    }
    // SAFETY: geteuid cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: cannot run a second user here; the check is skipped");
        return;
    }
    let p = prefix("private");
    let owner = Bus::new(&p, "owner").unwrap();
    let publisher = owner.publisher::<SampleTopic>().unwrap();
    let _subscriber = owner.subscriber::<SampleTopic>().unwrap();
    publisher.send(&JointSample::default()).unwrap();
    let root = tactus_ipc::bus::ipc_root();
    // The test binary, copied where the other user may run it (the build folder may be
    // closed to others).
    let dir = tempfile::Builder::new()
        .prefix("tactus-intruder-")
        .tempdir()
        .unwrap();
    let scratch = dir.path();
    std::fs::set_permissions(scratch, std::fs::Permissions::from_mode(0o755)).unwrap();
    let exe = scratch.join("bus-test");
    std::fs::copy(std::env::current_exe().unwrap(), &exe).unwrap();
    std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = std::process::Command::new(&exe)
        .args([
            "--exact",
            "another_user_can_neither_open_nor_read_a_stack",
            "--nocapture",
        ])
        .current_dir(scratch)
        .env("TACTUS_INTRUDER_ROOT", &root)
        .env("TACTUS_INTRUDER_PREFIX", &p)
        .env("TACTUS_INTRUDER_UID", "0")
        .env(tactus_ipc::bus::ROOT_ENV, &root)
        .uid(65534)
        .gid(65534)
        .output()
        .unwrap();
    drop(dir);
    assert!(
        out.status.success(),
        "as user 65534 (root folder {}):\n{}{}",
        root.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("1 passed"),
        "the second user's checks did not run"
    );
}
