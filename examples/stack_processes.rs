//! A stack of three separate processes (simulated robot, sampler, interpolator) started from
//! one typed `StackConfig` by the library's supervisor, then a goal sent to it with the goal
//! client — what `tactus up` and `tactus goal` do, from code.
//!
//! `cargo build -p tactus && cargo run --example stack_processes`
//! (the processes are the `tactus` binary's `robot`, `sampler` and `interp` subcommands; set
//! `TACTUS_BIN` to use another build of it).

use std::time::Duration;

use tactus_ipc::{Side, TrajectoryGoal};
use tactus_rt::stack::{ChildOutput, GoalClient, GoalOutcome, StackClock, StackConfig, Supervisor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let config = StackConfig {
        prefix: format!("example-{}", std::process::id()),
        clock: StackClock::Realtime,
        ..StackConfig::default()
    };
    println!("stack description:\n{}", config.to_toml());
    let mut stack = Supervisor::start(&Supervisor::locate_tactus()?, &config, ChildOutput::Null)?;

    let (client, sample) = GoalClient::connect(&config.prefix, Duration::from_secs(20))?;
    let target = tactus_sim::poses::named_pose("wave", Side::Right).ok_or("no wave pose")?;
    let mut goal = TrajectoryGoal::target(7, Side::Right, target, sample.robot.tick + 2000);
    goal.lease_ticks = 300;
    let outcome = client.follow(&goal, 2.0, Duration::from_secs(20), |status| {
        println!("goal 7: {:?} ({})", status.goal_state(), status.text());
    })?;
    let GoalOutcome::Reached { tick } = outcome;
    println!(
        "goal 7: reached at tick {tick} (asked for {})",
        goal.arrival_tick[1]
    );
    stack.stop();
    Ok(())
}
