//! The scheduling class of a run's processes: Linux `SCHED_FIFO` for real-time runs, so that a
//! plant's tick and the measurement -> command hops are not queued behind ordinary work.
//!
//! A process is switched as a whole: every thread it has (`/proc/self/task`) gets the policy,
//! and threads created later inherit it from their creator (`PTHREAD_INHERIT_SCHED`). So a node
//! applies its setting before it opens its Zenoh session, and the session's threads are
//! real-time too. The kernel's real-time throttling (`/proc/sys/kernel/sched_rt_runtime_us`,
//! 95 % by default) keeps a runaway real-time thread from taking a CPU whole.

use serde::{Deserialize, Serialize};

/// What a process does with its scheduling class at start-up (resolved by the coordinator from
/// `runtime.scheduling`; written into each node's configuration).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "policy")]
pub enum Scheduling {
    /// Keep what the process was started with.
    #[default]
    Inherit,
    /// `SCHED_OTHER` (the time-sharing default), also if the parent was real-time.
    Normal,
    /// `SCHED_FIFO` at `priority`. Permitted to root, with `CAP_SYS_NICE`, or with an
    /// `RLIMIT_RTPRIO` of at least `priority`; otherwise [`apply`] fails.
    Fifo { priority: u8 },
}

/// Lowest and highest `SCHED_FIFO` priority Linux accepts.
pub const FIFO_PRIORITY_RANGE: std::ops::RangeInclusive<u8> = 1..=99;

/// Errors of [`apply`].
#[derive(Debug, thiserror::Error)]
pub enum SchedError {
    #[error("SCHED_FIFO priority {0} is outside {min}..={max}", min = FIFO_PRIORITY_RANGE.start(), max = FIFO_PRIORITY_RANGE.end())]
    Priority(u8),
    #[error(
        "SCHED_FIFO at priority {priority} is not permitted for this process ({error}); run as \
         root, grant CAP_SYS_NICE, or raise RLIMIT_RTPRIO (e.g. `rtprio` in \
         /etc/security/limits.conf, or LimitRTPRIO= in a systemd unit), or set \
         runtime.scheduling = \"inherit\""
    )]
    NotPermitted { priority: u8, error: std::io::Error },
    #[error("setting the scheduling class of thread {tid}: {error}")]
    Thread { tid: i32, error: std::io::Error },
}

/// A thread's scheduling class as the kernel reports it, in the wire contract's terms (what a
/// node reports of itself in its `NodeStatus` is the same value).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Policy {
    pub class: proto::SchedulingClass,
    /// The real-time priority (0 for the time-sharing classes).
    pub priority: i32,
}

impl Policy {
    /// `SCHED_OTHER` (the time-sharing classes) at priority 0.
    pub const NORMAL: Policy = Policy {
        class: proto::SchedulingClass::TimeSharing,
        priority: 0,
    };

    /// `SCHED_FIFO` at `priority`.
    pub fn fifo(priority: i32) -> Policy {
        Policy {
            class: proto::SchedulingClass::Fifo,
            priority,
        }
    }

    pub fn is_fifo(self) -> bool {
        self.class == proto::SchedulingClass::Fifo
    }

    /// As reported in the run summary: `"normal"` for the time-sharing classes (other, batch,
    /// idle), `"fifo"`, `"round-robin"`, `"deadline"` ([`proto::SchedulingClass::name`]).
    pub fn name(self) -> &'static str {
        self.class.name()
    }
}

/// The wire contract's name for a kernel scheduling policy.
fn class_of(policy: libc::c_int) -> proto::SchedulingClass {
    use proto::SchedulingClass as C;
    match policy {
        libc::SCHED_OTHER | libc::SCHED_BATCH | libc::SCHED_IDLE => C::TimeSharing,
        libc::SCHED_FIFO => C::Fifo,
        libc::SCHED_RR => C::RoundRobin,
        // SCHED_DEADLINE has no libc constant on every target.
        6 => C::Deadline,
        _ => C::Unknown,
    }
}

/// The scheduling class of thread (or process main thread) `tid`; `None` if it is gone.
pub fn policy_of(tid: i32) -> Option<Policy> {
    // SAFETY: sched_getscheduler and sched_getparam only read the kernel's record of `tid`
    // into the sched_param we own.
    unsafe {
        let policy = libc::sched_getscheduler(tid);
        if policy < 0 {
            return None;
        }
        let mut param: libc::sched_param = std::mem::zeroed();
        if libc::sched_getparam(tid, &mut param) != 0 {
            return None;
        }
        Some(Policy {
            class: class_of(policy),
            priority: param.sched_priority,
        })
    }
}

fn set_thread(tid: i32, policy: libc::c_int, priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads the sched_param we pass and changes only `tid`.
    if unsafe { libc::sched_setscheduler(tid, policy, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn threads() -> Vec<i32> {
    match std::fs::read_dir("/proc/self/task") {
        Ok(dir) => dir
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
            .collect(),
        // SAFETY: gettid has no preconditions.
        Err(_) => vec![unsafe { libc::gettid() }],
    }
}

/// Applies `scheduling` to every thread of this process; returns the calling thread's class
/// afterwards.
pub fn apply(scheduling: Scheduling) -> Result<Policy, SchedError> {
    let Some((policy, priority)) = class(scheduling)? else {
        return Ok(current());
    };
    // The calling thread first: if it is refused, nothing has changed yet.
    apply_to_this_thread(scheduling)?;
    // SAFETY: gettid has no preconditions.
    let own = unsafe { libc::gettid() };
    for tid in threads().into_iter().filter(|&t| t != own) {
        match set_thread(tid, policy, priority) {
            Ok(()) => {}
            // A thread that ended meanwhile.
            Err(e) if e.raw_os_error() == Some(libc::ESRCH) => {}
            Err(error) => return Err(SchedError::Thread { tid, error }),
        }
    }
    Ok(current())
}

/// Applies `scheduling` to the calling thread only (threads and processes it starts inherit
/// it); returns its class afterwards. The bench runs its baselines this way.
pub fn apply_to_this_thread(scheduling: Scheduling) -> Result<Policy, SchedError> {
    let Some((policy, priority)) = class(scheduling)? else {
        return Ok(current());
    };
    // SAFETY: gettid has no preconditions.
    let own = unsafe { libc::gettid() };
    if let Err(error) = set_thread(own, policy, priority) {
        return Err(
            if error.raw_os_error() == Some(libc::EPERM) && policy == libc::SCHED_FIFO {
                SchedError::NotPermitted {
                    priority: priority as u8,
                    error,
                }
            } else {
                SchedError::Thread { tid: own, error }
            },
        );
    }
    Ok(current())
}

/// The (policy, priority) `scheduling` sets, or `None` for [`Scheduling::Inherit`].
fn class(scheduling: Scheduling) -> Result<Option<(libc::c_int, i32)>, SchedError> {
    Ok(match scheduling {
        Scheduling::Inherit => None,
        Scheduling::Normal => Some((libc::SCHED_OTHER, 0)),
        Scheduling::Fifo { priority } if FIFO_PRIORITY_RANGE.contains(&priority) => {
            Some((libc::SCHED_FIFO, priority as i32))
        }
        Scheduling::Fifo { priority } => return Err(SchedError::Priority(priority)),
    })
}

/// The calling thread's scheduling class.
pub fn current() -> Policy {
    // SAFETY: gettid has no preconditions.
    policy_of(unsafe { libc::gettid() }).unwrap_or(Policy {
        class: proto::SchedulingClass::Unknown,
        priority: 0,
    })
}

/// This process's scheduling class (of the calling thread's process, i.e. its main thread),
/// peak resident set and CPU time so far, as every node reports them in its `NodeStatus`: the
/// coordinator of a multi-host or attached run cannot read the node's `/proc`.
pub fn process_report() -> proto::ProcessReport {
    let mut report = proto::ProcessReport::default();
    #[cfg(target_os = "linux")]
    {
        // SAFETY: getpid has no preconditions; getrusage writes only the rusage we own.
        if let Some(policy) = policy_of(unsafe { libc::getpid() }) {
            report.scheduling = policy.class;
            report.priority = u8::try_from(policy.priority).unwrap_or(0);
        }
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0 {
            let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
            // ru_maxrss is in KiB on Linux.
            report.peak_rss_kib = u64::try_from(usage.ru_maxrss).unwrap_or(0);
            report.cpu_user_s = seconds(usage.ru_utime);
            report.cpu_system_s = seconds(usage.ru_stime);
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    // `apply` switches every thread of the test process, the other tests' too: one at a time.
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn an_out_of_range_priority_is_refused_before_anything_changes() {
        let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        let before = current();
        for priority in [0, 100, 255] {
            assert!(matches!(
                apply(Scheduling::Fifo { priority }),
                Err(SchedError::Priority(p)) if p == priority
            ));
        }
        assert_eq!(current(), before);
    }

    #[test]
    fn fifo_reaches_every_thread_and_new_threads_inherit_it_and_normal_undoes_it() {
        let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        // From a thread of its own, to see that `apply` reaches the others too; every thread
        // of the process ends in SCHED_OTHER, where `cargo test` starts them.
        std::thread::spawn(|| {
            let policy = match apply(Scheduling::Fifo { priority: 3 }) {
                Ok(policy) => policy,
                Err(e @ SchedError::NotPermitted { .. }) => {
                    eprintln!("skipped: {e}");
                    return;
                }
                Err(e) => panic!("{e}"),
            };
            assert_eq!(policy, Policy::fifo(3));
            let child = std::thread::spawn(current).join().unwrap();
            assert_eq!(child, Policy::fifo(3), "a new thread inherits");
            for tid in threads() {
                if let Some(p) = policy_of(tid) {
                    assert!(p.is_fifo(), "thread {tid} was not switched");
                }
            }
            let back = apply(Scheduling::Normal).unwrap();
            assert_eq!(back, Policy::NORMAL);
            for tid in threads() {
                if let Some(p) = policy_of(tid) {
                    assert!(!p.is_fifo(), "thread {tid} was not switched back");
                }
            }
        })
        .join()
        .unwrap();
    }
}
