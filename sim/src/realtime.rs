//! The edge to the OS scheduler: a SIL process asks for a CPU of its own, SCHED_FIFO and locked
//! memory, and gets each only where the OS permits it; what it did not get is named, never
//! silently dropped (`docs/sil.md`, Real time).
//!
//! The three are independent: pinning needs nothing but an allowed CPU, SCHED_FIFO needs
//! `CAP_SYS_NICE` (or an `RLIMIT_RTPRIO`), `mlockall` needs `CAP_IPC_LOCK` (or an
//! `RLIMIT_MEMLOCK` larger than the process). A refusal is reported with the OS's reason and
//! the process runs on without it.

use serde::{Deserialize, Serialize};

/// What a process asks for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Request {
    /// Pin to this CPU (`None`: leave the affinity as inherited).
    pub cpu: Option<usize>,
    /// Run SCHED_FIFO at this priority, 1–99 (`None`: the inherited policy).
    pub fifo: Option<i32>,
    /// Lock current and future memory (no page faults on the control path).
    pub lock_memory: bool,
}

impl Request {
    /// Whether anything is asked for.
    pub fn any(&self) -> bool {
        self.cpu.is_some() || self.fifo.is_some() || self.lock_memory
    }
}

/// What a process got, as reported in its summary.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Granted {
    /// The CPU the process is pinned to.
    pub cpu: Option<usize>,
    /// The SCHED_FIFO priority it runs at.
    pub fifo: Option<i32>,
    /// Whether its memory is locked.
    pub memory_locked: bool,
    /// What was asked for and not granted, each with the OS's reason.
    pub refused: Vec<String>,
}

/// Applies `r` to the calling process (all its threads created afterwards inherit it).
pub fn apply(r: &Request) -> Granted {
    let mut g = Granted::default();
    if let Some(cpu) = r.cpu {
        match pin(cpu) {
            Ok(()) => g.cpu = Some(cpu),
            Err(e) => g.refused.push(format!("CPU pinning to CPU {cpu}: {e}")),
        }
    }
    if let Some(prio) = r.fifo {
        match fifo(prio) {
            Ok(()) => g.fifo = Some(prio),
            Err(e) => g.refused.push(format!("SCHED_FIFO priority {prio}: {e}")),
        }
    }
    if r.lock_memory {
        match lock_memory() {
            Ok(()) => g.memory_locked = true,
            Err(e) => g.refused.push(format!("mlockall: {e}")),
        }
    }
    g
}

/// CPUs this process may run on (its affinity mask), in order.
pub fn allowed_cpus() -> Vec<usize> {
    let mut set = empty_set();
    // SAFETY: `set` is a valid, writable cpu_set_t of the size passed; pid 0 is this process.
    #[allow(unsafe_code)]
    let rc =
        unsafe { libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Vec::new();
    }
    (0..libc::CPU_SETSIZE as usize)
        .filter(|&i| {
            // SAFETY: `i` is below CPU_SETSIZE, the set's capacity.
            #[allow(unsafe_code)]
            unsafe {
                libc::CPU_ISSET(i, &set)
            }
        })
        .collect()
}

fn empty_set() -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is a plain bit array; all zeros is the empty set.
    #[allow(unsafe_code)]
    unsafe {
        core::mem::zeroed()
    }
}

fn pin(cpu: usize) -> Result<(), String> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(format!("no such CPU (at most {})", libc::CPU_SETSIZE));
    }
    let mut set = empty_set();
    // SAFETY: `cpu` is below CPU_SETSIZE (checked above); `set` is a valid cpu_set_t of the
    // size passed; pid 0 is this process.
    #[allow(unsafe_code)]
    let rc = unsafe {
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(last_os_error())
    }
}

fn fifo(prio: i32) -> Result<(), String> {
    if !(1..=99).contains(&prio) {
        return Err("priority must be in 1..=99".into());
    }
    let p = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: `p` is a valid sched_param; pid 0 is this process.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
    if rc == 0 {
        Ok(())
    } else {
        Err(last_os_error())
    }
}

fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall takes flags only and touches no memory of ours.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(last_os_error())
    }
}

fn last_os_error() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Sets the scheduling a child of `cmd` starts with, whatever this process runs at: SCHED_FIFO
/// at `fifo` (best effort: unchanged where refused) or else the normal policy, and every online
/// CPU (best effort), so a child never inherits this process's real-time class or its pinning
/// by accident (an emulator pinned at this process's FIFO priority on its CPU could spin there
/// and starve it).
#[allow(unsafe_code)]
pub fn for_child(cmd: &mut std::process::Command, fifo: Option<i32>) -> &mut std::process::Command {
    use std::os::unix::process::CommandExt;
    // SAFETY: sysconf takes a name and touches no memory of ours.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
    let mut set = empty_set();
    for cpu in 0..online.min(libc::CPU_SETSIZE as usize) {
        // SAFETY: `cpu` is below CPU_SETSIZE, the set's capacity.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    let (policy, prio) = match fifo {
        Some(p) if (1..=99).contains(&p) => (libc::SCHED_FIFO, p),
        _ => (libc::SCHED_OTHER, 0),
    };
    // SAFETY: the closure runs in the forked child before exec and calls only
    // `sched_setscheduler` and `sched_setaffinity` (system calls, async-signal-safe) on values
    // made before the fork; it allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            let p = libc::sched_param {
                sched_priority: prio,
            };
            let _ = libc::sched_setscheduler(0, policy, &p);
            let _ = libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
            Ok(())
        })
    }
}

/// The CPUs of a two-process run: the plant on the first allowed CPU, the target on the
/// second (the same one on a single-CPU machine).
pub fn run_cpus() -> Option<(usize, usize)> {
    let cpus = allowed_cpus();
    let first = *cpus.first()?;
    Some((first, *cpus.get(1).unwrap_or(&first)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each request is granted or refused with a reason, and what is granted is what the OS
    /// then reports; run in a child process so the test binary's own scheduling is untouched.
    #[test]
    fn a_request_is_granted_as_the_os_reports_or_refused_with_a_reason() {
        if std::env::var_os("EO_REALTIME_CHILD").is_none() {
            let exe = std::env::current_exe().unwrap();
            let out = std::process::Command::new(exe)
                .args([
                    "--exact",
                    "realtime::tests::a_request_is_granted_as_the_os_reports_or_refused_with_a_reason",
                    "--nocapture",
                ])
                .env("EO_REALTIME_CHILD", "1")
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stdout)
            );
            return;
        }
        let cpus = allowed_cpus();
        assert!(!cpus.is_empty());
        let cpu = *cpus.last().unwrap();
        let g = apply(&Request {
            cpu: Some(cpu),
            fifo: Some(10),
            lock_memory: true,
        });
        // Pinning to an allowed CPU is always permitted.
        assert_eq!(g.cpu, Some(cpu), "{g:?}");
        assert_eq!(allowed_cpus(), vec![cpu]);
        // SAFETY: pid 0 is this process.
        #[allow(unsafe_code)]
        let policy = unsafe { libc::sched_getscheduler(0) };
        assert_eq!(g.fifo.is_some(), policy == libc::SCHED_FIFO, "{g:?}");
        assert_eq!(
            g.refused.len(),
            usize::from(g.fifo.is_none()) + usize::from(!g.memory_locked),
            "{g:?}"
        );
        assert!(g.refused.iter().all(|r| r.contains(": ")), "{g:?}");
        // Out of range: refused, never applied.
        let bad = apply(&Request {
            cpu: Some(libc::CPU_SETSIZE as usize),
            fifo: Some(0),
            lock_memory: false,
        });
        assert_eq!((bad.cpu, bad.fifo, bad.refused.len()), (None, None, 2));
        assert_eq!(allowed_cpus(), vec![cpu]);
    }
}
