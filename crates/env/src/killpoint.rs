//! Deterministic crash points, for the crash-and-resume tests.
//!
//! With `RESDOCK_KILL_AT=<site>:<key>` in the environment, the process sends itself `SIGKILL`
//! at the first [`kill_point`]`(site, k)` call whose site is `<site>` and whose key `k` ends
//! with `<key>`: nothing after that instant runs — no destructor, no buffered write, no signal
//! handler —, as when the machine or the OOM killer ends a run. A test can so kill a pipeline
//! at exactly the same point every time, instead of racing a timer. The variable unset (every
//! normal run), a crash point costs one cached lookup.
//!
//! Sites: `write` inside [`write_atomic`](crate::write_atomic) (key: the destination path),
//! and the stage loops of the `resdock` pipeline (`collect-demos`, `train-dp`, `dp-curve`,
//! `ppo`, `eval`; their keys are listed in `docs/RELIABILITY.md`, "Crash and resume").

use std::sync::OnceLock;

/// The environment variable that arms a crash point.
pub const KILL_AT_VAR: &str = "RESDOCK_KILL_AT";

/// The armed `(site, key suffix)`, read once.
fn armed() -> Option<&'static (String, String)> {
    static SPEC: OnceLock<Option<(String, String)>> = OnceLock::new();
    SPEC.get_or_init(|| {
        let v = std::env::var(KILL_AT_VAR).ok()?;
        let (site, key) = v.split_once(':')?;
        Some((site.to_string(), key.to_string()))
    })
    .as_ref()
}

/// A crash point: kills the process with `SIGKILL` here if `RESDOCK_KILL_AT` names this
/// `site` and a suffix of `key` (see the module docs); otherwise does nothing.
pub fn kill_point(site: &str, key: &str) {
    if let Some((s, k)) = armed() {
        if s == site && key.ends_with(k.as_str()) {
            kill_self();
        }
    }
}

/// `SIGKILL` to this process. POSIX delivers a signal a process sends itself before `kill`
/// returns when the signal is not blocked, and `SIGKILL` cannot be blocked.
fn kill_self() -> ! {
    #[cfg(unix)]
    // SAFETY: `getpid` and `kill` have no preconditions; the call ends the process.
    unsafe {
        libc::kill(libc::getpid(), libc::SIGKILL);
    }
    // Not reached on Unix; elsewhere the nearest thing (no destructors run either).
    std::process::abort()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: armed, the first matching point ends the process with SIGKILL (nothing after it
    /// runs), a point of another key does not; unarmed, a point returns. The armed half runs in
    /// a child: this test binary started again on this one test with the variable set.
    #[cfg(unix)]
    #[test]
    fn armed_point_kills_with_sigkill_and_only_there() {
        use std::os::unix::process::ExitStatusExt;
        const NAME: &str = "killpoint::tests::armed_point_kills_with_sigkill_and_only_there";
        if std::env::var_os(KILL_AT_VAR).is_some() {
            kill_point("site", "/a/b/other");
            kill_point("other-site", "/a/b/target");
            println!("before the armed point");
            kill_point("site", "/a/b/target");
            println!("after the armed point");
            return;
        }
        kill_point("site", "/a/b/target");
        let exe = std::env::current_exe().unwrap();
        let out = std::process::Command::new(exe)
            .args(["--exact", NAME, "--nocapture", "--test-threads", "1"])
            .env(KILL_AT_VAR, "site:b/target")
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            out.status.signal(),
            Some(libc::SIGKILL),
            "{:?}: {stdout}",
            out.status
        );
        assert!(
            stdout.contains("before the armed point") && !stdout.contains("after the armed point"),
            "{stdout}"
        );
    }
}
