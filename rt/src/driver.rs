//! The two drivers of a 1 kHz step function.
//!
//! - [`run_realtime`]: absolute `CLOCK_MONOTONIC` deadlines on a fixed grid, an optional
//!   busy-wait tail, wake-up lateness and step duration in fixed histograms, overruns counted;
//!   after an overrun it skips to the next deadline on the grid, so it never drifts.
//! - [`wait_for`]: the lockstep driver's wait — a process polls for tick N of its inputs
//!   before producing tick N; time is the tick counter, not the wall clock.

use std::time::Duration;

use crate::histogram::Histogram;
use crate::os;

/// How a real-time loop runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RtOptions {
    /// Period \[ns\] (1 kHz: 1 000 000).
    pub period_ns: u64,
    /// Offset of this process's deadlines within the period \[ns\], so processes sharing a
    /// grid run one after another (robot, then sampler, then interpolator).
    pub phase_ns: u64,
    /// Sleep until this long before each deadline, then busy-wait \[ns\] (0: no spin).
    pub spin_ns: u64,
    /// `SCHED_FIFO` priority, if asked for.
    pub fifo: Option<i32>,
    /// CPU to pin the loop thread to.
    pub cpu: Option<usize>,
    /// Lock memory (`mlockall`) and pre-fault the stack.
    pub lock_memory: bool,
}

impl Default for RtOptions {
    fn default() -> Self {
        RtOptions {
            period_ns: 1_000_000,
            phase_ns: 0,
            spin_ns: 0,
            fifo: None,
            cpu: None,
            lock_memory: true,
        }
    }
}

/// What the loop measured.
#[derive(Debug, Clone, Default)]
pub struct RtStats {
    /// Wake-up lateness: actual wake-up minus deadline.
    pub lateness: Histogram,
    /// Step duration.
    pub duration: Histogram,
    /// Deadlines missed because a step (or the wake-up) ran past the next one.
    pub overruns: u64,
    /// Cycles run.
    pub cycles: u64,
}

/// Whether the loop goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Run the next cycle.
    Continue,
    /// Stop after this cycle.
    Stop,
}

/// Applies the options that need the OS (memory lock, stack, FIFO, pinning). Returns one
/// warning per request the OS refused; the loop runs anyway, just with weaker guarantees.
pub fn prepare_thread(opts: &RtOptions) -> Vec<String> {
    let mut warnings = Vec::new();
    if opts.lock_memory {
        if let Err(e) = os::lock_memory() {
            warnings.push(format!(
                "mlockall failed ({e}); pages may fault in the loop"
            ));
        }
        os::prefault_stack(512 * 1024);
    }
    if let Some(cpu) = opts.cpu
        && let Err(e) = os::pin_to_cpu(cpu)
    {
        warnings.push(e);
    }
    if let Some(prio) = opts.fifo
        && let Err(e) = os::set_fifo(prio)
    {
        warnings.push(format!(
            "SCHED_FIFO {prio} not permitted ({e}); running with normal scheduling"
        ));
    }
    warnings
}

/// Runs `step(cycle, deadline_ns)` on the deadline grid `start_ns + phase + k·period` until
/// it returns [`Flow::Stop`] or SIGINT/SIGTERM arrives (see [`os::install_termination_handler`]).
pub fn run_realtime(
    opts: &RtOptions,
    start_ns: u64,
    stats: &mut RtStats,
    mut step: impl FnMut(u64, u64) -> Flow,
) {
    let period = opts.period_ns.max(1);
    let mut deadline = start_ns + opts.phase_ns;
    let mut cycle = 0u64;
    loop {
        if opts.spin_ns > 0 {
            os::sleep_until(deadline.saturating_sub(opts.spin_ns));
            while os::monotonic_ns() < deadline {
                std::hint::spin_loop();
            }
        } else {
            os::sleep_until(deadline);
        }
        let woke = os::monotonic_ns();
        stats.lateness.record(woke.saturating_sub(deadline));
        let flow = step(cycle, deadline);
        let end = os::monotonic_ns();
        stats.duration.record(end.saturating_sub(woke));
        stats.cycles += 1;
        if flow == Flow::Stop || os::termination_requested() {
            break;
        }
        deadline += period;
        cycle += 1;
        if end >= deadline {
            let missed = (end - deadline) / period + 1;
            stats.overruns += missed;
            deadline += missed * period;
            cycle += missed;
        }
    }
}

/// Why a lockstep wait ended without its input.
#[derive(Debug, thiserror::Error)]
pub enum WaitError<E: std::error::Error + 'static> {
    /// Nothing came within the watchdog time: the producer is likely dead.
    #[error("no input within {0:?} (watchdog): the process feeding this one has probably died")]
    Timeout(Duration),
    /// SIGINT/SIGTERM arrived while waiting.
    #[error("terminated while waiting")]
    Terminated,
    /// Polling itself failed.
    #[error(transparent)]
    Poll(E),
}

/// Polls until `poll` yields a value: spinning briefly, then yielding, then sleeping 20 µs
/// between polls so waiting processes leave the CPU to the one that works. `watchdog` bounds
/// the wait in wall-clock time (it only detects dead peers; results never depend on it).
pub fn wait_for<T, E: std::error::Error + 'static>(
    watchdog: Duration,
    mut poll: impl FnMut() -> Result<Option<T>, E>,
) -> Result<T, WaitError<E>> {
    let start = os::monotonic_ns();
    let limit = watchdog.as_nanos() as u64;
    let mut attempt = 0u32;
    loop {
        if let Some(v) = poll().map_err(WaitError::Poll)? {
            return Ok(v);
        }
        attempt = attempt.saturating_add(1);
        if attempt < 64 {
            std::hint::spin_loop();
        } else if attempt < 256 {
            std::thread::yield_now();
        } else {
            std::thread::sleep(Duration::from_micros(20));
            if attempt.is_multiple_of(64) {
                if os::termination_requested() {
                    return Err(WaitError::Terminated);
                }
                if os::monotonic_ns().saturating_sub(start) > limit {
                    return Err(WaitError::Timeout(watchdog));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn realtime_loop_keeps_its_grid_after_an_overrun() {
        let opts = RtOptions {
            period_ns: 2_000_000,
            lock_memory: false,
            ..RtOptions::default()
        };
        let mut stats = RtStats::default();
        let start = os::monotonic_ns() + 1_000_000;
        let mut deadlines = Vec::new();
        run_realtime(&opts, start, &mut stats, |cycle, deadline| {
            deadlines.push((cycle, deadline));
            // The third call overruns (by call, not by cycle: a loaded machine may already
            // have skipped a cycle before it).
            if deadlines.len() == 3 {
                // Overrun: take three periods.
                os::sleep_until(deadline + 5_000_000);
            }
            if deadlines.len() == 5 {
                Flow::Stop
            } else {
                Flow::Continue
            }
        });
        for &(cycle, deadline) in &deadlines {
            assert_eq!(
                deadline,
                start + cycle * 2_000_000,
                "deadlines stay on the grid"
            );
        }
        // The two cycles after the overrun were skipped (more only if this VM stalled too).
        assert!(deadlines[3].0 >= deadlines[2].0 + 3, "{deadlines:?}");
        assert!(stats.overruns >= 2);
        assert_eq!(stats.cycles, 5);
    }

    #[test]
    fn wait_for_returns_value_or_times_out() {
        let mut n = 0;
        let v: Result<u32, WaitError<std::io::Error>> = wait_for(Duration::from_secs(5), || {
            n += 1;
            Ok((n > 300).then_some(n))
        });
        assert_eq!(v.unwrap(), 301);
        let r: Result<u32, WaitError<std::io::Error>> =
            wait_for(Duration::from_millis(20), || Ok(None));
        assert!(matches!(r, Err(WaitError::Timeout(_))));
    }
}
