//! Ctrl-C handling: a PPO stage stops after its current iteration and checkpoints; anything
//! else (and a second Ctrl-C) ends the process at once.
//!
//! Every file the pipeline writes is written atomically and durably (synced temp file +
//! rename), so a run directory is consistent at any instant, and `reproduce --resume`
//! continues every stage from what is on disk (`docs/RELIABILITY.md`, "Crash and resume"). A
//! PPO stage between two periodic checkpoints can still lose minutes of work, so it is stopped
//! gracefully: the binary's signal handler calls [`on_signal`], which sets the flag that
//! `resdock_ppo::train` checks after every iteration (it then saves
//! `checkpoints/iter_XXXXXX.safetensors`, from which `--resume` continues; an off-schedule
//! checkpoint, so the continuation is valid but not bit-identical to an uninterrupted run).
//! Everywhere else an interrupt exits immediately: the DP training resumes from its state of the
//! last finished epoch, the DP curve from its last evaluated snapshot, and collecting demos or
//! an evaluation starts again, all bit-identical to an uninterrupted run.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

struct State {
    stop: Arc<AtomicBool>,
    graceful: AtomicUsize,
}

fn state() -> &'static State {
    static S: OnceLock<State> = OnceLock::new();
    S.get_or_init(|| State {
        stop: Arc::new(AtomicBool::new(false)),
        graceful: AtomicUsize::new(0),
    })
}

/// The flag a graceful stage polls (shared by every stage of the process).
pub fn stop_flag() -> Arc<AtomicBool> {
    state().stop.clone()
}

/// Whether a stop was requested.
pub fn stop_requested() -> bool {
    state().stop.load(Ordering::SeqCst)
}

/// What the binary's signal handler should do on Ctrl-C: `true` = exit now (no graceful stage
/// is running, or a stop was already requested); `false` = the running stage will stop at its
/// next safe point.
pub fn on_signal() -> bool {
    let s = state();
    let again = s.stop.swap(true, Ordering::SeqCst);
    again || s.graceful.load(Ordering::SeqCst) == 0
}

/// Marks a stage that stops gracefully while the guard lives.
pub(crate) struct GracefulSection;

impl GracefulSection {
    pub(crate) fn enter() -> Self {
        state().graceful.fetch_add(1, Ordering::SeqCst);
        Self
    }
}

impl Drop for GracefulSection {
    fn drop(&mut self) {
        state().graceful.fetch_sub(1, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: outside a graceful section a signal means "exit now"; inside one the first signal
    /// only sets the flag and the second means "exit now". (One test: the state is global.)
    #[test]
    fn first_signal_in_a_graceful_section_only_sets_the_flag() {
        assert!(!stop_requested());
        {
            let _g = GracefulSection::enter();
            assert!(!on_signal(), "first Ctrl-C during PPO: stop gracefully");
            assert!(stop_requested() && stop_flag().load(Ordering::SeqCst));
            assert!(on_signal(), "second Ctrl-C: exit now");
        }
        state().stop.store(false, Ordering::SeqCst);
        assert!(on_signal(), "no graceful stage: exit now");
        state().stop.store(false, Ordering::SeqCst);
    }
}
