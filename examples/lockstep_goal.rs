//! Send a goal to a lockstep stack and wait for it: the simulated Baxter, the sampler and the
//! trajectory interpolator stepping together in this process, one tick per millisecond of
//! robot time. The left arm goes to the `arms-up` pose, arriving 1.5 s from now.
//!
//! `cargo run --example lockstep_goal`

use tactus_ipc::{GoalState, Side, TrajectoryGoal};
use tactus_rt::InterpConfig;
use tactus_rt::stack::LockstepStack;
use tactus_sim::{BaxterModel, RobotConfig, SimBaxter};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = BaxterModel::builtin();
    let robot = RobotConfig::default();
    let limits = model.arm_limits(&robot);
    let sim = SimBaxter::new(model, robot, 1);
    let mut stack = LockstepStack::new(sim, InterpConfig::new(limits))?;

    let target = tactus_sim::poses::named_pose("arms-up", Side::Left).ok_or("no arms-up pose")?;
    let arrival = stack.tick() + 1500;
    let goal = TrajectoryGoal::target(1, Side::Left, target, arrival);
    println!("goal 1: left arm to arms-up, arriving at tick {arrival}");

    let mut goals = vec![goal];
    loop {
        stack.step(&goals)?;
        goals.clear();
        while let Some(status) = stack.pop_status() {
            match status.goal_state() {
                GoalState::Reached => {
                    let q = stack.sample().arm_position(Side::Left);
                    let worst = (0..7).map(|j| (q[j] - target[j]).abs()).fold(0.0, f64::max);
                    println!(
                        "goal 1: reached at tick {} (asked for {arrival}); the arm is within {worst:.4} rad of the pose",
                        status.arrival_tick
                    );
                    return Ok(());
                }
                GoalState::Rejected | GoalState::Aborted => {
                    return Err(format!("goal 1 refused: {}", status.text()).into());
                }
                state => println!("goal 1: {state:?} at tick {}", status.stamp.tick),
            }
        }
        if stack.tick() > arrival + 5000 {
            return Err("the goal never ended".into());
        }
    }
}
