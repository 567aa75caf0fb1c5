//! The few operating-system calls the real-time driver needs: the monotonic clock, absolute
//! sleeps, scheduling, memory locking, CPU pinning and a termination flag for SIGINT/SIGTERM.
//! Everything here is called outside the step functions.

use std::sync::atomic::{AtomicBool, Ordering};

pub use tactus_ipc::clock::monotonic_ns;

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `deadline_ns`, resuming after signals.
#[inline]
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is valid; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Asks for `SCHED_FIFO` at `priority` for the calling thread.
pub fn set_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain FFI call with a valid parameter struct.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Locks all current and future pages in memory so the loop never page-faults.
pub fn lock_memory() -> std::io::Result<()> {
    // SAFETY: plain FFI call.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Touches `bytes` of stack so the pages exist before the loop runs.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 4096;
    fn touch(depth: usize) {
        let mut page = [0u8; CHUNK];
        // Keep the writes from being optimised away.
        std::hint::black_box(&mut page);
        if depth > 1 {
            touch(depth - 1);
        }
    }
    touch(bytes / CHUNK);
}

/// Pins the calling thread to CPU `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), String> {
    let ids = core_affinity::get_core_ids().ok_or("cannot list CPU cores")?;
    let id = ids
        .into_iter()
        .find(|c| c.id == cpu)
        .ok_or_else(|| format!("no CPU {cpu} on this machine"))?;
    if core_affinity::set_for_current(id) {
        Ok(())
    } else {
        Err(format!("cannot pin to CPU {cpu}"))
    }
}

/// Holds `/dev/cpu_dma_latency` at 0 while alive (keeps CPUs out of deep idle states), as
/// cyclictest does; `None` where the file cannot be opened (not root, or absent).
pub struct DmaLatencyGuard(#[allow(dead_code)] std::fs::File);

impl DmaLatencyGuard {
    /// Requests zero wake-up latency.
    pub fn acquire() -> Option<DmaLatencyGuard> {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .ok()?;
        f.write_all(&0i32.to_ne_bytes()).ok()?;
        Some(DmaLatencyGuard(f))
    }
}

static TERMINATE: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    TERMINATE.store(true, Ordering::SeqCst);
}

/// Installs SIGINT/SIGTERM handlers that set the flag [`termination_requested`] reads.
pub fn install_termination_handler() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
        // A closed terminal: end as cleanly as on Ctrl-C (recordings finished, arms stopped).
        libc::signal(libc::SIGHUP, handler);
    }
}

/// Whether SIGINT or SIGTERM arrived (after [`install_termination_handler`]).
#[inline]
pub fn termination_requested() -> bool {
    TERMINATE.load(Ordering::Relaxed)
}

/// Sets the termination flag by hand (tests, or a supervisor thread).
pub fn request_termination() {
    TERMINATE.store(true, Ordering::SeqCst);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_advances_and_sleep_reaches_deadline() {
        let a = monotonic_ns();
        sleep_until(a + 2_000_000);
        let b = monotonic_ns();
        assert!(b >= a + 2_000_000);
    }

    #[test]
    fn prefault_does_not_crash() {
        prefault_stack(256 * 1024);
    }
}
