//! The life of a SIL process: termination requests (SIGTERM, SIGINT, SIGHUP) as a flag the
//! loops poll, children that die with the process that started them, and leaving with the exit
//! status of a signal, as a Unix tool does.
//!
//! # Why a flag of our own
//! iceoryx2 can catch SIGTERM/SIGINT itself, but only once a node has waited, and its handler
//! lives for the rest of the process. Here the handler is installed by whoever owns the process
//! (`sim plant`, `sim target`, the runner while it runs) and removed again by its
//! [`TerminationGuard`], so a `demo` that goes on to plot after its run still dies on SIGTERM.
//! Blocking waits that a signal interrupts (EINTR; on Linux also a SIGSTOP/SIGCONT pair with
//! `SO_RCVTIMEO` set, handler or not) look at the flag and otherwise wait on.
//!
//! # Children die with their parent
//! [`die_with_parent`] sets `PR_SET_PDEATHSIG` = SIGTERM in the child between fork and exec: a
//! runner killed by SIGKILL (no handler runs) still takes its plant and target with it, and
//! SIGTERM rather than SIGKILL lets them close their iceoryx2 nodes, so the last one removes the
//! instance's shared memory on its way out. Children stay in the runner's process group, so a
//! terminal's Ctrl-C and `kill -- -PGID` reach all three at once. Linux delivers the signal when
//! the *thread* that forked exits: the runner spawns from the thread that waits for the run.

use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::atomic::{AtomicI32, Ordering};

/// The signal of a write to a closed pipe (the status a Unix tool leaves with then).
pub const SIGPIPE: i32 = libc::SIGPIPE;

/// The termination signals caught while a [`TerminationGuard`] lives.
const SIGNALS: [libc::c_int; 3] = [libc::SIGTERM, libc::SIGINT, libc::SIGHUP];

/// The first termination signal received (0: none).
static REQUESTED: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_termination(sig: libc::c_int) {
    // Only an atomic store: async-signal-safe. The first signal wins.
    let _ = REQUESTED.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
}

/// The signal that asked this process to terminate, if one came while a handler was installed.
pub fn termination_requested() -> Option<i32> {
    match REQUESTED.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The handlers of [`catch_termination`], restored to what they were when dropped.
#[derive(Debug)]
pub struct TerminationGuard {
    previous: Vec<(libc::c_int, libc::sigaction)>,
}

/// Catches SIGTERM, SIGINT and SIGHUP into [`termination_requested`] until the guard is dropped.
#[allow(unsafe_code)]
pub fn catch_termination() -> TerminationGuard {
    let mut previous = Vec::with_capacity(SIGNALS.len());
    for sig in SIGNALS {
        // SAFETY: `sigaction` with a zeroed struct plus a handler that only stores an atomic
        // (async-signal-safe) and an empty mask; `old` receives the previous disposition, which
        // the guard puts back. No SA_RESTART: interrupted waits return and look at the flag.
        unsafe {
            let mut new: libc::sigaction = std::mem::zeroed();
            new.sa_sigaction = on_termination as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut new.sa_mask);
            let mut old: libc::sigaction = std::mem::zeroed();
            if libc::sigaction(sig, &new, &mut old) == 0 {
                previous.push((sig, old));
            }
        }
    }
    TerminationGuard { previous }
}

impl Drop for TerminationGuard {
    #[allow(unsafe_code)]
    fn drop(&mut self) {
        for (sig, old) in self.previous.drain(..).rev() {
            // SAFETY: restores a disposition `sigaction` returned for this very signal.
            unsafe {
                libc::sigaction(sig, &old, std::ptr::null_mut());
            }
        }
    }
}

/// Makes the child of `cmd` receive SIGTERM when the spawning thread of this process dies
/// (module doc), and not start at all if this process is already gone by then.
#[allow(unsafe_code)]
pub fn die_with_parent(cmd: &mut Command) -> &mut Command {
    let parent = libc::pid_t::try_from(std::process::id()).unwrap_or(0);
    // SAFETY: the closure runs in the forked child before exec and calls only `prctl`,
    // `getppid` and `_exit`, all async-signal-safe; it allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM, 0, 0, 0) != 0 {
                libc::_exit(126);
            }
            // The parent may have died between fork and prctl: then no signal would come.
            if libc::getppid() != parent {
                libc::_exit(126);
            }
            Ok(())
        })
    }
}

/// Sends `sig` to process `pid` (false if it does not exist any more).
#[allow(unsafe_code)]
pub fn signal(pid: u32, sig: i32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    if pid <= 0 {
        return false;
    }
    // SAFETY: `kill` on a positive pid (never 0 or -1, which would address groups) with a
    // signal number; it touches no memory of ours.
    unsafe { libc::kill(pid, sig) == 0 }
}

/// Leaves the process as if `sig` had killed it (default disposition, then the signal), so the
/// parent sees the status a Unix tool has: 128 + sig in a shell. Exits with 128 + sig if the
/// signal does not end the process.
#[allow(unsafe_code)]
pub fn exit_by_signal(sig: i32) -> ! {
    // SAFETY: resets one signal to its default and raises it in this thread; nothing of ours is
    // touched. For SIGTERM/SIGINT/SIGHUP/SIGPIPE the default action ends the process.
    unsafe {
        libc::signal(sig, libc::SIG_DFL);
        libc::raise(sig);
    }
    std::process::exit(128 + sig)
}

/// The name of a termination signal, for messages.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGHUP => "SIGHUP",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGKILL => "SIGKILL",
        _ => "a signal",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_of_the_signals_we_send() {
        assert_eq!(signal_name(libc::SIGTERM), "SIGTERM");
        assert_eq!(signal_name(libc::SIGPIPE), "SIGPIPE");
        assert!(!signal(0, libc::SIGTERM), "pid 0 would address the group");
    }
}
