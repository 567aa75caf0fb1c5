//! tactus against real ROS 1: each test starts its own `roscore` (Debian's `ros-core`) on a
//! free port, `tactus sim --ros` as the Baxter, and the tactus stack with `--robot ros`, and
//! watches the robot's topics with a ROS client of its own (roslibrust) — or drives the
//! simulated Baxter with a rospy program written the way Rethink's SDK does. Tests run one at
//! a time: each runs a real-time stack, and two at once on a 2-core machine would measure
//! each other.

mod common;
use common::{free_port, real_time_turn};

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use roslibrust::ros1::NodeHandle;
use tactus_ipc::{ARM_JOINTS, Side};
use tactus_ros::convert::JointStateReader;
use tactus_ros::msg::{baxter_core_msgs as bx, sensor_msgs, std_msgs};
use tactus_ros::topics;
use tactus_sim::poses::named_pose;
use tactus_sim_ros::server::controls;

/// `--max-state-age` of the stacks the tests start, unless a test says otherwise [ms]. On a 2-core CI
/// machine that runs roscore, the simulated Baxter, the stack and the test's own client, the
/// scheduler alone has held a 100 Hz state back past the 30 ms default (seen in a full test
/// run: a goal aborted mid-move). 100 ms still stops a robot whose states stop (the staleness
/// tests keep the default) and is far under Baxter's own 0.2 s command timeout.
const LOADED_MACHINE_STATE_AGE_MS: &str = "100";

unsafe extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

/// A child in its own process group, stopped (SIGTERM to the group, then SIGKILL) when
/// dropped; its stderr goes to a file the test can read.
struct Proc {
    child: Option<Child>,
    /// Its process group (its own: what it starts is stopped with it, also after it exited:
    /// roscore's rosout outlives a master that was killed).
    group: i32,
    log: PathBuf,
}

impl Proc {
    fn spawn(cmd: &mut Command, log: PathBuf) -> Proc {
        use std::os::unix::process::CommandExt;
        let file = std::fs::File::create(&log).unwrap();
        let child = cmd
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .process_group(0)
            .spawn()
            .unwrap_or_else(|e| {
                panic!("starting {cmd:?}: {e} (is ros-core installed? scripts/setup.sh --deps)")
            });
        Proc {
            group: child.id() as i32,
            child: Some(child),
            log,
        }
    }

    fn log(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        s
    }

    fn signal(&mut self, sig: i32) {
        // SAFETY: kill(2) on our own child's process group.
        unsafe { kill(-self.group, sig) };
    }

    /// Kills it at once (SIGKILL), as a crash would.
    fn crash(&mut self) {
        self.signal(9);
        if let Some(mut c) = self.child.take() {
            let _ = c.wait();
        }
    }

    /// Stops it (SIGINT, like Ctrl-C) and returns its exit status.
    fn interrupt(&mut self) -> std::process::ExitStatus {
        self.signal(2);
        let mut c = self.child.take().expect("running");
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = c.try_wait().unwrap() {
                return status;
            }
            if Instant::now() > deadline {
                let _ = c.kill();
                return c.wait().unwrap();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn wait_for(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let c = self.child.as_mut()?;
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(s) = c.try_wait().unwrap() {
                self.child = None;
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.signal(15);
        if self.child.is_some() && self.wait_for(Duration::from_secs(5)).is_none() {
            self.crash();
        }
    }
}

/// A ROS world of one test: its folder, its master, its processes.
struct World {
    /// The test's buttons, one publisher per topic for the whole test: a publisher dropped
    /// right after its message can take the message with it when the receiver is late.
    buttons: std::cell::RefCell<
        std::collections::HashMap<String, roslibrust::ros1::Publisher<std_msgs::Bool>>,
    >,
    dir: common::Scratch,
    master: String,
    roscore: Proc,
    runtime: tokio::runtime::Runtime,
    node: NodeHandle,
}

impl Drop for World {
    /// roscore starts rosmaster and rosout in sessions of their own, which outlive roscore
    /// when the master was killed: they are found by their log folder, this world's.
    fn drop(&mut self) {
        let logs = format!("__log:={}/", self.dir.join("ros_home").display());
        let _ = Command::new("pkill").args(["-f", &logs]).status();
    }
}

impl World {
    fn new(name: &str) -> World {
        let dir = common::scratch("ros", name);
        let port = free_port();
        let master = format!("http://127.0.0.1:{port}");
        let roscore = Proc::spawn(
            Command::new("roscore")
                .args(["-p", &port.to_string()])
                .env("ROS_HOME", dir.join("ros_home"))
                .env("ROS_IP", "127.0.0.1")
                .env_remove("ROS_HOSTNAME"),
            dir.join("roscore.log"),
        );
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        // The master answers once roscore is up: poll until it does.
        let deadline = Instant::now() + Duration::from_secs(30);
        let node = loop {
            let attempt = runtime.block_on(async {
                tokio::time::timeout(
                    Duration::from_secs(2),
                    NodeHandle::new(&master, "tactus_test"),
                )
                .await
            });
            if let Ok(Ok(node)) = attempt {
                break node;
            }
            assert!(
                Instant::now() < deadline,
                "roscore on port {port} did not answer in 30 s:\n{}",
                roscore.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        World {
            dir,
            master,
            roscore,
            runtime,
            node,
            buttons: Default::default(),
        }
    }

    /// Kills the master as a crash would. roscore runs rosmaster in a session of its own,
    /// so it is found by its port.
    fn kill_master(&mut self) {
        let port = self.master.rsplit(':').next().unwrap().to_string();
        let pattern = format!("rosmaster --core -p {port}");
        let found = Command::new("pkill")
            .args(["-9", "-f", &pattern])
            .status()
            .unwrap();
        assert!(found.success(), "no rosmaster on port {port}");
        self.roscore.crash();
    }

    fn tactus(&self, args: &[&str], log: &str) -> Proc {
        Proc::spawn(
            Command::new(env!("CARGO_BIN_EXE_tactus"))
                .args(args)
                .env("ROS_MASTER_URI", &self.master)
                .env("ROS_IP", "127.0.0.1")
                .env_remove("ROS_HOSTNAME")
                .current_dir(&*self.dir),
            self.dir.join(log),
        )
    }

    /// `tactus sim --ros` (disabled, as a robot starts), then `tactus up --robot ros
    /// --enable --prefix PREFIX EXTRA...` once its states flow, connected.
    fn sim_and_stack(&self, prefix: &str, extra: &[&str]) -> (Proc, Proc) {
        let sim = self.sim(&[]);
        wait_for_topic(self, topics::JOINT_STATES);
        let mut args = vec!["up", "--robot", "ros", "--enable", "--prefix", prefix];
        args.extend_from_slice(extra);
        if !extra.contains(&"--max-state-age") {
            args.extend_from_slice(&["--max-state-age", LOADED_MACHINE_STATE_AGE_MS]);
        }
        let up = self.tactus(&args, "up.log");
        until(
            Duration::from_secs(30),
            &up,
            || up.log().contains("connected to Baxter"),
            "the stack connects",
        );
        (sim, up)
    }

    fn sim(&self, extra: &[&str]) -> Proc {
        let mut args = vec!["sim", "--ros"];
        args.extend_from_slice(extra);
        self.tactus(&args, "sim.log")
    }

    /// Waits for the next usable joint state; returns both arms' angles.
    /// The newest joint state of `sub`: what it buffered is skipped (a reader slower than
    /// 100 Hz would otherwise fall ever further behind); waits when nothing is there.
    fn joints(&self, sub: &mut roslibrust::ros1::Subscriber<sensor_msgs::JointState>) -> [f64; 14] {
        let mut reader = JointStateReader::new();
        self.runtime.block_on(async {
            let mut newest = None;
            while let Ok(Some(m)) = tokio::time::timeout(Duration::ZERO, sub.next()).await {
                if let Ok(m) = m
                    && let Ok(j) = reader.read(&m)
                {
                    newest = Some(j.position);
                }
            }
            if let Some(q) = newest {
                return q;
            }
            loop {
                let m = tokio::time::timeout(Duration::from_secs(10), sub.next())
                    .await
                    .expect("joint states within 10 s")
                    .expect("subscription open");
                if let Ok(m) = m
                    && let Ok(j) = reader.read(&m)
                {
                    return j.position;
                }
            }
        })
    }

    /// The robot's joint angles now (a new subscription, so nothing buffered).
    fn fresh_joints(&self) -> [f64; 14] {
        let mut sub = self
            .runtime
            .block_on(
                self.node
                    .subscribe::<sensor_msgs::JointState>(topics::JOINT_STATES, 1),
            )
            .unwrap();
        self.joints(&mut sub)
    }

    fn subscribe<T: roslibrust::RosMessageType>(
        &self,
        topic: &str,
    ) -> roslibrust::ros1::Subscriber<T> {
        self.runtime
            .block_on(self.node.subscribe::<T>(topic, 64))
            .unwrap()
    }

    fn press(&self, topic: &str, on: bool) {
        let mut buttons = self.buttons.borrow_mut();
        self.runtime.block_on(async {
            if !buttons.contains_key(topic) {
                let p = self
                    .node
                    .advertise::<std_msgs::Bool>(topic, 1, true)
                    .await
                    .unwrap();
                let deadline = Instant::now() + Duration::from_secs(10);
                while !p.has_connected_clients() {
                    assert!(Instant::now() < deadline, "nobody subscribes to {topic}");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                buttons.insert(topic.to_string(), p);
            }
            buttons[topic]
                .publish(&std_msgs::Bool { data: on })
                .await
                .unwrap();
            // A moment for the robot to take it in.
            tokio::time::sleep(Duration::from_millis(200)).await;
        });
    }
}

fn arm(q: &[f64; 14], side: Side) -> [f64; ARM_JOINTS] {
    std::array::from_fn(|j| q[side.joint_offset() + j])
}

fn max_error(a: &[f64; ARM_JOINTS], b: &[f64; ARM_JOINTS]) -> f64 {
    (0..ARM_JOINTS)
        .map(|j| (a[j] - b[j]).abs())
        .fold(0.0, f64::max)
}

/// Polls `what` until true or the timeout; the log of `proc` in the failure message.
fn until(timeout: Duration, proc: &Proc, mut what: impl FnMut() -> bool, why: &str) {
    let deadline = Instant::now() + timeout;
    while !what() {
        assert!(Instant::now() < deadline, "{why}; log:\n{}", proc.log());
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn wait_for_topic(world: &World, topic: &str) {
    let mut sub = world.subscribe::<sensor_msgs::JointState>(topic);
    world.joints(&mut sub);
}

#[test]
fn a_goal_over_ros_reaches_the_pose_on_time() {
    let _turn = real_time_turn();
    let world = World::new("goal");
    let (_sim, mut up) = world.sim_and_stack("ros-goal", &["--ros-mode", "raw-position"]);
    let mut states = world.subscribe::<sensor_msgs::JointState>(topics::JOINT_STATES);
    let start = arm(&world.joints(&mut states), Side::Left);
    let target = named_pose("arms-up", Side::Left).unwrap();
    let goal = world.tactus(
        &[
            "goal", "--prefix", "ros-goal", "--arm", "left", "--pose", "arms-up", "--at", "+2s",
        ],
        "goal.log",
    );
    // Watch the arm through the robot's own joint states.
    let mut moved_at = None;
    let mut reached_at = None;
    let watch_from = Instant::now();
    while watch_from.elapsed() < Duration::from_secs(10) && reached_at.is_none() {
        let q = arm(&world.joints(&mut states), Side::Left);
        if moved_at.is_none() && max_error(&q, &start) > 0.005 {
            moved_at = Some(Instant::now());
        }
        if max_error(&q, &target) < 0.0087 {
            reached_at = Some(Instant::now());
        }
    }
    let mut goal = goal;
    let status = goal
        .wait_for(Duration::from_secs(10))
        .expect("the goal client ends");
    assert!(status.success(), "goal: {}", goal.log());
    assert!(goal.log().contains("Reached"), "{}", goal.log());
    let moved = moved_at.expect("the arm moved");
    let reached = reached_at.unwrap_or_else(|| {
        panic!(
            "the arm reached arms-up within 0.0087 rad; up:\n{}",
            up.log()
        )
    });
    let took = (reached - moved).as_secs_f64();
    // A stall of the stack on a loaded machine shifts the motion rather than jumping it,
    // and the goal's statuses say by how much ("late by N ms").
    let late_s = goal
        .log()
        .split("late by ")
        .skip(1)
        .filter_map(|rest| rest.split(" ms").next()?.parse::<f64>().ok())
        .fold(0.0, f64::max)
        / 1e3;
    // Planned as a 2 s move. The joint states (100 Hz) show it from 0.005 rad after the
    // start to 0.0087 rad before the end, which cuts the slow ends of a jerk-limited move:
    // not sooner than 1.5 s (no jump), and not later than the plan, two states and any
    // lateness the statuses reported.
    assert!(
        (1.5..=2.02 + late_s).contains(&took),
        "moved for {took:.3} s, planned 2 s, reported late by {late_s:.3} s: {}",
        goal.log()
    );
    assert!(up.interrupt().success(), "{}", up.log());
    assert!(up.log().contains("arm commands published"), "{}", up.log());
    // Stopped, it commands nothing (the robot's own timeout holds the arm).
    let mut commands = world.subscribe::<bx::JointCommand>(&topics::joint_command(Side::Left));
    let after_exit = world.runtime.block_on(async {
        let end = tokio::time::Instant::now() + Duration::from_secs(1);
        let mut n = 0;
        while let Ok(Some(_)) = tokio::time::timeout_at(end, commands.next()).await {
            n += 1;
        }
        n
    });
    assert_eq!(after_exit, 0, "commands after the stack stopped");
}

#[test]
fn the_stack_refuses_a_disabled_robot_and_an_unreachable_master() {
    let _turn = real_time_turn();
    let world = World::new("refuse");
    let _sim = world.sim(&[]);
    wait_for_topic(&world, topics::JOINT_STATES);
    let mut robot = world.tactus(
        &["robot", "--robot", "ros", "--prefix", "ros-refuse"],
        "robot.log",
    );
    let status = robot
        .wait_for(Duration::from_secs(30))
        .expect("it gives up");
    assert!(!status.success());
    assert!(
        robot.log().contains("the robot is disabled; pass --enable"),
        "{}",
        robot.log()
    );
    let port = free_port();
    let mut nowhere = world.tactus(
        &[
            "robot",
            "--robot",
            "ros",
            "--ros-master",
            &format!("http://127.0.0.1:{port}"),
            "--prefix",
            "ros-refuse2",
        ],
        "nowhere.log",
    );
    let status = nowhere
        .wait_for(Duration::from_secs(30))
        .expect("it gives up");
    assert!(!status.success());
    assert!(
        nowhere.log().contains("cannot be reached"),
        "{}",
        nowhere.log()
    );
}

#[test]
fn another_commander_of_the_same_arm_is_refused() {
    let _turn = real_time_turn();
    let world = World::new("commander");
    let _sim = world.sim(&["--start-enabled"]);
    wait_for_topic(&world, topics::JOINT_STATES);
    // Another node publishing the left arm's commands (it never sends any).
    let _other = world
        .runtime
        .block_on(world.node.advertise::<bx::JointCommand>(
            &topics::joint_command(Side::Left),
            1,
            false,
        ))
        .unwrap();
    let mut robot = world.tactus(
        &["robot", "--robot", "ros", "--prefix", "ros-commander"],
        "robot.log",
    );
    let status = robot
        .wait_for(Duration::from_secs(30))
        .expect("it gives up");
    assert!(!status.success());
    let log = robot.log();
    assert!(
        log.contains("another node already publishes /robot/limb/left/joint_command"),
        "{log}"
    );
    assert!(log.contains("/tactus_test"), "names the other node: {log}");
}

#[test]
fn an_estop_mid_move_stops_the_commands_without_a_jump() {
    let _turn = real_time_turn();
    let world = World::new("estop");
    let (_sim, mut up) = world.sim_and_stack("ros-estop", &["--ros-mode", "raw-position"]);
    let mut states = world.subscribe::<sensor_msgs::JointState>(topics::JOINT_STATES);
    let start = arm(&world.joints(&mut states), Side::Left);
    let _goal = world.tactus(
        &[
            "goal",
            "--prefix",
            "ros-estop",
            "--arm",
            "left",
            "--pose",
            "arms-up",
            "--at",
            "+3s",
        ],
        "goal.log",
    );
    until(
        Duration::from_secs(10),
        &up,
        || max_error(&arm(&world.joints(&mut states), Side::Left), &start) > 0.05,
        "the arm starts moving",
    );
    world.press(controls::ESTOP, true);
    // Once the robot process has the robot's state saying so (a loaded machine may take
    // longer than the press's 200 ms), and from then on (fresh subscriptions, so nothing
    // buffered from before counts): no commands, no motion.
    until(
        Duration::from_secs(10),
        &up,
        || {
            up.log()
                .contains("robot state: robot disabled, e-stop asserted")
        },
        "the robot process hears of the e-stop",
    );
    let mut commands = world.subscribe::<bx::JointCommand>(&topics::joint_command(Side::Left));
    // The servos trail their setpoints (some 12 ms), so the arm settles onto the last one it
    // was given; on a loaded machine that can still be under way here (once 5.7 mrad after
    // this point). Settled: under 1 mrad in the 50 ms between two readings.
    let mut held = world.fresh_joints();
    until(
        Duration::from_secs(5),
        &up,
        || {
            let next = world.fresh_joints();
            let still = max_error(&arm(&next, Side::Left), &arm(&held, Side::Left)) < 0.001;
            held = next;
            still
        },
        "the arm settles after the e-stop",
    );
    let received = world.runtime.block_on(async {
        let mut n = 0;
        let end = tokio::time::Instant::now() + Duration::from_secs(2);
        while let Ok(Some(m)) = tokio::time::timeout_at(end, commands.next()).await {
            n += usize::from(m.is_ok());
        }
        n
    });
    assert_eq!(received, 0, "commands after the e-stop; up:\n{}", up.log());
    let after = world.fresh_joints();
    assert!(
        max_error(&arm(&after, Side::Left), &arm(&held, Side::Left)) < 0.005,
        "the arm stayed where the e-stop caught it: {after:?} vs {held:?}"
    );
    let _ = up.interrupt();
}

#[test]
fn states_that_stop_are_a_fault_and_nothing_is_commanded() {
    let _turn = real_time_turn();
    let world = World::new("stale");
    // The default bound (30 ms), which this test is about.
    let (mut sim, mut up) = world.sim_and_stack("ros-stale", &["--max-state-age", "30"]);
    until(
        Duration::from_secs(10),
        &up,
        || commands_in_a_second(&world, Side::Left) > 0,
        "commanding",
    );
    sim.crash();
    until(
        Duration::from_secs(5),
        &up,
        || up.log().contains("robot state too old"),
        "the interpolator's fault is reported",
    );
    until(
        Duration::from_secs(5),
        &up,
        || up.log().contains("no joint state from the robot"),
        "the robot's fault is reported",
    );
    // A robot that comes back (restarted: disabled, as a real one) is a fault of its own;
    // nothing is enabled behind the operator's back.
    let _sim2 = world.sim(&[]);
    let mut robot_state = world.subscribe::<bx::AssemblyState>(topics::ROBOT_STATE);
    let enabled = world.runtime.block_on(async {
        let mut last = None;
        let end = tokio::time::Instant::now() + Duration::from_secs(3);
        while let Ok(Some(Ok(s))) = tokio::time::timeout_at(end, robot_state.next()).await {
            last = Some(s.enabled);
        }
        last
    });
    assert_eq!(enabled, Some(false), "the restarted robot stays disabled");
    let _ = up.interrupt();
}

/// The SDK-style rospy client in `tests/ros/sdk_client.py`, against `tactus sim --ros`;
/// and `rostopic hz` on its joint states.
#[test]
fn a_rospy_client_drives_the_simulated_baxter_as_rethinks_sdk_does() {
    let _turn = real_time_turn();
    let world = World::new("rospy");
    let _sim = world.sim(&[]);
    wait_for_topic(&world, topics::JOINT_STATES);
    let msgs = world.dir.join("pymsg");
    generate_python_messages(&msgs);
    let client = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/ros/sdk_client.py");
    let out = Command::new("/usr/bin/python3")
        .arg(&client)
        .env("ROS_MASTER_URI", &world.master)
        .env("ROS_IP", "127.0.0.1")
        .env("ROS_HOME", world.dir.join("ros_home"))
        .env("PYTHONPATH", &msgs)
        .output()
        .expect("python3 runs");
    let text = common::text(&out);
    assert!(out.status.success(), "{text}");
    let report: serde_json::Value =
        serde_json::from_str(text.lines().find(|l| l.starts_with('{')).unwrap_or("{}"))
            .unwrap_or_else(|e| panic!("{e}: {text}"));
    assert_eq!(report["enabled"], true, "{text}");
    assert!(report["max_error_rad"].as_f64().unwrap() < 0.0087, "{text}");
    assert_eq!(report["gripper_calibrated"], true, "{text}");
    assert!(
        (report["gripper_position"].as_f64().unwrap() - 50.0).abs() < 2.0,
        "{text}"
    );
    let hz = Command::new("timeout")
        .args(["6", "rostopic", "hz", "-w", "200", topics::JOINT_STATES])
        .env("ROS_MASTER_URI", &world.master)
        .env("ROS_IP", "127.0.0.1")
        .env("ROS_HOME", world.dir.join("ros_home"))
        .output()
        .unwrap();
    let hz_text = common::text(&hz);
    let rate: f64 = hz_text
        .lines()
        .rev()
        .filter_map(|l| l.trim().strip_prefix("average rate: "))
        .find_map(|r| r.trim().parse().ok())
        .unwrap_or_else(|| panic!("rostopic hz printed no rate: {hz_text}"));
    assert!((95.0..=105.0).contains(&rate), "joint states at {rate} Hz");
}

/// The raw reader `tactus bench ros` counts a flood with: the TCPROS handshake by the
/// published protocol against a publisher that is not ours to shape (roslibrust's, in
/// `tactus sim --ros`), whole messages after it, and a refusal for the wrong message type.
#[test]
fn a_raw_tcpros_subscription_reads_whole_messages_and_a_wrong_type_is_refused() {
    use std::io::Read;
    let _turn = real_time_turn();
    let world = World::new("raw");
    let _sim = world.sim(&[]);
    wait_for_topic(&world, topics::JOINT_STATES);
    let subscribe = |caller| {
        tactus_ros::master::raw_subscription::<sensor_msgs::JointState>(
            &world.master,
            caller,
            "/baxter_sim",
            topics::JOINT_STATES,
        )
    };
    let mut stream = world.runtime.block_on(subscribe("/raw_reader")).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut seqs = Vec::new();
    for _ in 0..5 {
        let mut len = [0u8; 4];
        stream.read_exact(&mut len).unwrap();
        let mut body = vec![0; u32::from_le_bytes(len) as usize];
        stream.read_exact(&mut body).unwrap();
        // A JointState: header (seq, stamp, frame_id), then the names: Baxter's 17 joints.
        let frame_id = u32::from_le_bytes(body[12..16].try_into().unwrap()) as usize;
        let names = u32::from_le_bytes(body[16 + frame_id..20 + frame_id].try_into().unwrap());
        assert!(
            names >= 15,
            "{names} joint names in a {}-byte state",
            body.len()
        );
        seqs.push(u32::from_le_bytes(body[..4].try_into().unwrap()));
    }
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "states in order: {seqs:?}"
    );
    let wrong = world
        .runtime
        .block_on(tactus_ros::master::raw_subscription::<bx::JointCommand>(
            &world.master,
            "/raw_wrong",
            "/baxter_sim",
            topics::JOINT_STATES,
        ));
    assert!(
        wrong.is_err(),
        "a JointCommand reader of /robot/joint_states is refused"
    );
    let absent = world
        .runtime
        .block_on(tactus_ros::master::raw_subscription::<
            sensor_msgs::JointState,
        >(
            &world.master,
            "/raw_absent",
            "/no_such_node",
            topics::JOINT_STATES,
        ));
    let e = absent.unwrap_err().to_string();
    assert!(e.contains("/no_such_node"), "{e}");
}

/// Python classes of `baxter_core_msgs` from the repository's `.msg` files, with Debian's
/// `genpy` (as `catkin_make` would make them on a workstation).
fn generate_python_messages(out: &Path) {
    let msg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../rt/ros/msg");
    let pkg = out.join("baxter_core_msgs");
    let dest = pkg.join("msg");
    std::fs::create_dir_all(&dest).unwrap();
    std::fs::write(pkg.join("__init__.py"), "").unwrap();
    let files: Vec<PathBuf> = std::fs::read_dir(msg.join("baxter_core_msgs/msg"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    let genpy = |args: &[&std::ffi::OsStr]| {
        let o = Command::new("/usr/bin/python3")
            .args(args)
            .output()
            .expect("python3 runs");
        assert!(
            o.status.success(),
            "genpy (python3-genpy): {}",
            common::text(&o)
        );
    };
    let mut args: Vec<std::ffi::OsString> = vec![
        "/usr/lib/genpy/genmsg_py.py".into(),
        "-p".into(),
        "baxter_core_msgs".into(),
        "-o".into(),
        dest.clone().into(),
        format!(
            "-Ibaxter_core_msgs:{}",
            msg.join("baxter_core_msgs/msg").display()
        )
        .into(),
        format!("-Istd_msgs:{}", msg.join("std_msgs/msg").display()).into(),
        format!(
            "-Igeometry_msgs:{}",
            msg.join("geometry_msgs/msg").display()
        )
        .into(),
    ];
    args.extend(files.iter().map(|f| f.clone().into_os_string()));
    genpy(&args.iter().map(|a| a.as_os_str()).collect::<Vec<_>>());
    genpy(&[
        "/usr/lib/genpy/genmsg_py.py".as_ref(),
        "--initpy".as_ref(),
        "-o".as_ref(),
        dest.as_os_str(),
    ]);
}

/// A command the robot gets but that would be a jump is refused by the backend even if
/// the interpolator were to send it; covered by the guard's unit and property tests. Here:
/// the first commands reaching the simulated robot start at its measured position.
#[test]
fn the_first_command_is_the_measured_position() {
    let _turn = real_time_turn();
    let world = World::new("first");
    let _sim = world.sim(&[]);
    wait_for_topic(&world, topics::JOINT_STATES);
    let mut states = world.subscribe::<sensor_msgs::JointState>(topics::JOINT_STATES);
    let measured = world.joints(&mut states);
    let mut commands = world.subscribe::<bx::JointCommand>(&topics::joint_command(Side::Right));
    let mut up = world.tactus(
        &["up", "--robot", "ros", "--enable", "--prefix", "ros-first"],
        "up.log",
    );
    let first = world.runtime.block_on(async {
        loop {
            match tokio::time::timeout(Duration::from_secs(30), commands.next()).await {
                Ok(Some(Ok(m))) => return m,
                Ok(Some(Err(_))) => continue,
                _ => return bx::JointCommand::default(),
            }
        }
    });
    assert_eq!(first.names.len(), 7, "a command arrived; up:\n{}", up.log());
    let expected = arm(&measured, Side::Right);
    for j in 0..ARM_JOINTS {
        assert!(
            (first.command[j] - expected[j]).abs() < 0.001,
            "joint {j}: {} vs measured {}",
            first.command[j],
            expected[j]
        );
    }
    assert_eq!(first.mode, bx::JointCommand::POSITION_MODE);
    let _ = up.interrupt();
}

/// `tactus dance --robot ros` to the bundled clip, against `tactus sim --ros`. That it
/// dances and lands moves is checked; its timing, on a shared 2-core machine, is measured
/// (`scripts/ros_figures.sh`), not asserted.
#[test]
fn a_dance_over_ros_lands_its_moves() {
    let _turn = real_time_turn();
    let world = World::new("dance");
    let _sim = world.sim(&[]);
    wait_for_topic(&world, topics::JOINT_STATES);
    let mut dance = world.tactus(
        &[
            "dance",
            "--robot",
            "ros",
            "--enable",
            "--ros-mode",
            "raw-position",
            "--max-state-age",
            LOADED_MACHINE_STATE_AGE_MS,
            "--no-plot",
            "--report",
            "r.json",
        ],
        "dance.log",
    );
    let status = dance
        .wait_for(Duration::from_secs(90))
        .expect("the dance ends");
    assert!(status.success(), "{}", dance.log());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(world.dir.join("r.json")).unwrap()).unwrap();
    let landed = report["moves"].as_u64().unwrap();
    assert!(landed >= 1, "no move landed: {report}\n{}", dance.log());
    assert_eq!(report["rejected_goals"], 0, "{report}");
    assert!(dance.log().contains("danced"), "{}", dance.log());
}

/// Counts the messages on `topic` over one second, on a fresh subscription.
fn commands_in_a_second(world: &World, side: Side) -> usize {
    let mut commands = world.subscribe::<bx::JointCommand>(&topics::joint_command(side));
    world.runtime.block_on(async {
        // Give the new subscription its connection first, and drop what it buffered then.
        tokio::time::sleep(Duration::from_millis(300)).await;
        while let Ok(Some(_)) = tokio::time::timeout(Duration::ZERO, commands.next()).await {}
        let end = tokio::time::Instant::now() + Duration::from_secs(1);
        let mut n = 0;
        while let Ok(Some(m)) = tokio::time::timeout_at(end, commands.next()).await {
            n += usize::from(m.is_ok());
        }
        n
    })
}

#[test]
fn a_commander_that_appears_mid_run_stops_the_commands_until_it_is_gone() {
    let _turn = real_time_turn();
    let world = World::new("commander-mid-run");
    let (_sim, mut up) = world.sim_and_stack("ros-mid", &[]);
    until(
        Duration::from_secs(10),
        &up,
        || commands_in_a_second(&world, Side::Left) > 500,
        "commanding at 1 kHz",
    );
    let other = world
        .runtime
        .block_on(world.node.advertise::<bx::JointCommand>(
            &topics::joint_command(Side::Left),
            1,
            false,
        ))
        .unwrap();
    until(
        Duration::from_secs(5),
        &up,
        || {
            up.log()
                .contains("another node commands the arms (/tactus_test)")
        },
        "the fault is reported",
    );
    assert_eq!(
        commands_in_a_second(&world, Side::Left),
        0,
        "nothing commanded beside another commander"
    );
    drop(other);
    until(
        Duration::from_secs(5),
        &up,
        || up.log().contains("the other commander is gone"),
        "it is seen gone",
    );
    until(
        Duration::from_secs(5),
        &up,
        || commands_in_a_second(&world, Side::Left) > 500,
        "commanding again",
    );
    let _ = up.interrupt();
}

#[test]
fn a_master_that_dies_is_reported_and_the_robot_keeps_its_connections() {
    let _turn = real_time_turn();
    let mut world = World::new("master-dies");
    let (_sim, mut up) = world.sim_and_stack("ros-master", &[]);
    // Subscribed before: once the master is gone nothing new can connect.
    let mut states = world.subscribe::<sensor_msgs::JointState>(topics::JOINT_STATES);
    let before = world.joints(&mut states);
    world.kill_master();
    until(
        Duration::from_secs(10),
        &up,
        || up.log().contains("does not answer"),
        "the master's loss is reported",
    );
    // ROS 1 is peer to peer: states keep coming, so it is not a fault, and nothing moves.
    let latest = world.runtime.block_on(async {
        let mut reader = JointStateReader::new();
        let mut latest = None;
        let end = tokio::time::Instant::now() + Duration::from_secs(1);
        while let Ok(Some(m)) = tokio::time::timeout_at(end, states.next()).await {
            if let Ok(m) = m
                && let Ok(j) = reader.read(&m)
            {
                latest = Some(j.position);
            }
        }
        latest
    });
    let after = latest.expect("states keep flowing without the master");
    assert!(
        max_error(&arm(&after, Side::Left), &arm(&before, Side::Left)) < 0.01,
        "no motion"
    );
    assert!(!up.log().contains("robot state too old"), "{}", up.log());
    let _ = up.interrupt();
}

/// Waits until `side`'s gripper reports an opening [%] that `ok` accepts; its last opening.
fn gripper_until(world: &World, side: Side, ok: impl Fn(f64) -> bool, why: &str) -> f64 {
    let mut states = world.subscribe::<bx::EndEffectorState>(&topics::gripper_state(side));
    world.runtime.block_on(async {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        let mut last = f64::NAN;
        while let Ok(Some(Ok(s))) = tokio::time::timeout_at(deadline, states.next()).await {
            last = f64::from(s.position);
            if ok(last) {
                return last;
            }
        }
        panic!("{why}: the {side} gripper is at {last:.1} % after 10 s");
    })
}

#[test]
fn a_demonstration_taught_by_the_cuff_records_the_arm_free_and_its_grasps() {
    let _turn = real_time_turn();
    let world = World::new("cuff");
    let (_sim, mut up) = world.sim_and_stack(
        "ros-cuff",
        &["--calibrate-grippers", "--ros-mode", "raw-position"],
    );
    gripper_until(
        &world,
        Side::Left,
        |g| g > 95.0,
        "calibrated grippers start open",
    );
    let mut capture = world.tactus(
        &[
            "capture",
            "--prefix",
            "ros-cuff",
            "--arm",
            "left",
            "--out",
            "cuff.mcap",
        ],
        "capture.log",
    );
    until(
        Duration::from_secs(20),
        &capture,
        || capture.log().contains("receiving samples"),
        "capture receives the stack's samples",
    );
    // The teacher squeezes the cuff, closes the gripper with the dash button, opens it again
    // with the circle button, and lets go.
    world.press(&controls::cuff(Side::Left), true);
    world.press(&controls::upper_button(Side::Left), true);
    gripper_until(&world, Side::Left, |g| g < 5.0, "the dash button closes");
    world.press(&controls::upper_button(Side::Left), false);
    world.press(&controls::lower_button(Side::Left), true);
    gripper_until(&world, Side::Left, |g| g > 95.0, "the circle button opens");
    world.press(&controls::lower_button(Side::Left), false);
    world.press(&controls::cuff(Side::Left), false);
    assert!(capture.interrupt().success(), "{}", capture.log());
    let rec = tactus_record::read_recording(&world.dir.join("cuff.mcap")).unwrap();
    let samples: Vec<_> = rec.samples.iter().map(|r| r.sample).collect();
    assert!(samples.len() > 1_000, "{} samples", samples.len());
    let free = samples
        .iter()
        .position(|s| s.arm_mode(Side::Left) == tactus_ipc::ArmMode::ZeroGravity)
        .expect("the squeezed cuff is recorded as zero-gravity");
    let closed = free
        + samples[free..]
            .iter()
            .position(|s| s.gripper[0] < 5.0)
            .expect("the grasp is recorded while the arm is free");
    let opened = closed
        + samples[closed..]
            .iter()
            .position(|s| s.gripper[0] > 95.0)
            .expect("the release is recorded");
    assert!(
        samples[free..opened]
            .iter()
            .all(|s| s.arm_mode(Side::Left) == tactus_ipc::ArmMode::ZeroGravity),
        "the arm stays free while the cuff is squeezed"
    );
    assert!(samples[..free].iter().all(|s| s.gripper[0] > 95.0));
    assert!(
        up.log()
            .contains("left cuff's dash button closes the gripper")
            && up
                .log()
                .contains("left cuff's circle button opens the gripper"),
        "{}",
        up.log()
    );
    assert!(up.interrupt().success(), "{}", up.log());
}

#[test]
fn a_learned_task_replays_on_a_baxter_over_ros() {
    let _turn = real_time_turn();
    let world = World::new("replay");
    let (_sim, mut up) = world.sim_and_stack(
        "ros-replay",
        &["--calibrate-grippers", "--ros-mode", "raw-position"],
    );
    common::short_model(&world.dir);
    let out = common::tactus_in(
        &world.dir,
        &[
            "replay",
            "model",
            "--stack",
            "ros-replay",
            "--report",
            "replay.json",
        ],
    );
    assert!(out.status.success(), "{}", common::text(&out));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(world.dir.join("replay.json")).unwrap())
            .unwrap();
    let arm = &report["arms"][0];
    assert_eq!(
        arm["vs_intended"]["events_in_order"],
        true,
        "{arm}\n{}\n{}",
        common::text(&out),
        up.log()
    );
    let rmse = arm["vs_learned_path_rmse_m"].as_f64().unwrap();
    eprintln!(
        "replay over ROS: hand {:.2} mm RMSE from the learned path",
        rmse * 1e3
    );
    // The bound of the replay on a real-time iceoryx2 stack (tests/learn.rs); over ROS 1 with
    // 100 Hz states this measured 4.1 mm.
    assert!(
        rmse < common::replay_path_bound(&report),
        "{arm}\ndisturbances: {}\n{}\n{}",
        report["disturbances"],
        common::text(&out),
        up.log()
    );
    assert!(up.interrupt().success(), "{}", up.log());
}
