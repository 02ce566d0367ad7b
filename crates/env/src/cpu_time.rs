//! CPU-time clocks for measurements that must not count the time other processes hold a core:
//! this thread's and this process's, from `clock_gettime`, exact to the nanosecond. The
//! benchmarks' examples (`substep_cost`, `rollout_cost`) time with them.

#[cfg(unix)]
fn read(clock: libc::clockid_t) -> Option<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable `timespec`; the call writes only into it.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 * 1e9 + ts.tv_nsec as f64)
}

/// CPU time this thread has run, in ns (`None` where the clock is missing). Unlike wall time it
/// does not count the time other processes hold the core, and unlike
/// `/proc/thread-self/schedstat`, which advances only at scheduler ticks for a running thread,
/// it is exact for short intervals.
pub fn thread_cpu_ns() -> Option<f64> {
    #[cfg(unix)]
    return read(libc::CLOCK_THREAD_CPUTIME_ID);
    #[cfg(not(unix))]
    None
}

/// CPU time of every thread of this process so far, in ns (`None` where the clock is missing).
pub fn process_cpu_ns() -> Option<f64> {
    #[cfg(unix)]
    return read(libc::CLOCK_PROCESS_CPUTIME_ID);
    #[cfg(not(unix))]
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: a thread's CPU clock advances by about the work it does and never runs backwards,
    /// and the process's clock is at least the thread's.
    #[test]
    fn clocks_advance_with_work() {
        let t0 = thread_cpu_ns().unwrap();
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
        }
        std::hint::black_box(x);
        let t1 = thread_cpu_ns().unwrap();
        assert!(
            t1 > t0 + 1e6,
            "20 M multiply-adds took {} ns of CPU",
            t1 - t0
        );
        assert!(process_cpu_ns().unwrap() >= t1);
        // A sleeping thread burns (almost) no CPU.
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert!(thread_cpu_ns().unwrap() - t1 < 20e6);
    }
}
