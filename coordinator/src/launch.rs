//! Starting node processes and making sure none outlives the run.
//!
//! Every child gets `PR_SET_PDEATHSIG = SIGKILL`, so even a coordinator killed with SIGKILL
//! takes its children with it; [`Children`] stops the rest on every exit path (success, error,
//! Ctrl-C, panic) through `Drop`: SIGTERM, a grace period, then SIGKILL, and always `wait`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Zenoh runtime layout that hands work to the tx thread instead of waking other pools.
pub const ZENOH_RUNTIME_HANDOVER: &str =
    "(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), app: (handover: tx))";

/// The CPUs this process may run on (its affinity mask: taskset, cgroups), in order.
pub fn allowed_cpus() -> Vec<usize> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: sched_getaffinity fills the set it is given; CPU_ISSET only reads it.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        if unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) }
            == 0
        {
            return (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
                .collect();
        }
    }
    Vec::new()
}

/// Makes the kernel send `signal` to the child of `cmd` when the thread that spawns it exits,
/// however that happens (SIGKILL included). Callers wait for the child in the spawning thread.
pub fn end_with_parent(cmd: &mut Command, signal: libc::c_int) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl is async-signal-safe and touches only the child being created.
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, signal);
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (cmd, signal);
}

/// Makes the child of `cmd` (and whatever it starts) run on CPU `cpu` only.
pub fn pin_command(cmd: &mut Command, cpu: usize) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // Built before the fork: the closure below only makes a syscall.
        // SAFETY: cpu_set_t is plain data; CPU_SET writes inside it (callers pass CPUs the
        // kernel reported, below CPU_SETSIZE).
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        unsafe { libc::CPU_SET(cpu, &mut set) };
        // SAFETY: sched_setaffinity is async-signal-safe and touches only the child.
        unsafe {
            cmd.pre_exec(move || {
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (cmd, cpu);
}

/// The CPU of each area's node pair under `cpu_affinity = "areas"`: contiguous blocks of areas
/// over `cpus` (areas 1-2 on the first and 3-4 on the second of two CPUs); all None when there
/// are fewer than two CPUs to spread over.
pub fn area_cpus(areas: usize, cpus: &[usize]) -> Vec<Option<usize>> {
    if cpus.len() < 2 {
        return vec![None; areas];
    }
    (0..areas)
        .map(|i| Some(cpus[i * cpus.len() / areas.max(1)]))
        .collect()
}

/// One spawned node.
pub struct NodeProcess {
    pub name: String,
    pub role: &'static str,
    /// 1-based area.
    pub area: usize,
    pub child: Child,
    pub exit: Option<ExitStatus>,
    /// What the kernel counted for the process over its whole life, read when it was reaped.
    pub usage_at_exit: Option<ExitUsage>,
    pub log: PathBuf,
}

/// A reaped child's resource usage (`wait4`'s rusage): complete, unlike the node's last status,
/// which it sends before it closes its Zenoh session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExitUsage {
    pub peak_rss_kib: u64,
    pub cpu_user_s: f64,
    pub cpu_system_s: f64,
}

impl NodeProcess {
    /// Reaps the child if it has exited (waits for it when `block`), keeping its exit status
    /// and resource usage. True once it is reaped.
    fn reap(&mut self, block: bool) -> bool {
        if self.exit.is_some() {
            return true;
        }
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::ExitStatusExt;
            let pid = self.child.id() as libc::pid_t;
            let mut status = 0;
            // SAFETY: wait4 writes the status and the rusage it is given; rusage is plain data.
            let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
            let options = if block { 0 } else { libc::WNOHANG };
            let reaped = loop {
                let r = unsafe { libc::wait4(pid, &mut status, options, &mut usage) };
                if r == -1
                    && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted
                {
                    continue;
                }
                break r;
            };
            if reaped == pid {
                let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
                self.exit = Some(ExitStatus::from_raw(status));
                self.usage_at_exit = Some(ExitUsage {
                    // ru_maxrss is in KiB on Linux.
                    peak_rss_kib: u64::try_from(usage.ru_maxrss).unwrap_or(0),
                    cpu_user_s: seconds(usage.ru_utime),
                    cpu_system_s: seconds(usage.ru_stime),
                });
                return true;
            }
            if reaped == 0 {
                return false;
            }
            // -1 (not our child any more, say): std's bookkeeping below still knows its status.
        }
        let status = if block {
            self.child.wait().ok()
        } else {
            self.child.try_wait().ok().flatten()
        };
        self.exit = status;
        self.exit.is_some()
    }
}

#[derive(Default)]
pub struct Children {
    pub nodes: Vec<NodeProcess>,
}

impl Children {
    /// Spawns `program args`, logging stdout and stderr to `log`.
    /// `cpu`: the one CPU the child may run on (None: wherever the scheduler likes).
    #[allow(clippy::too_many_arguments)]
    pub fn spawn(
        &mut self,
        name: &str,
        role: &'static str,
        area: usize,
        program: &Path,
        args: &[String],
        log: &Path,
        cpu: Option<usize>,
    ) -> std::io::Result<u32> {
        let out = std::fs::File::create(log)?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(program);
        if std::env::var_os("ZENOH_RUNTIME").is_none() {
            // Fewer thread hand-offs per message (shared/notes/zenoh-facts.md): on this kind of
            // VM it cut the realtime measurement-to-command p50 from about 18 ms to 2 ms at
            // speed factor 20. An explicit ZENOH_RUNTIME in the environment wins.
            cmd.env("ZENOH_RUNTIME", ZENOH_RUNTIME_HANDOVER);
        }
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err));
        end_with_parent(&mut cmd, libc::SIGKILL);
        if let Some(c) = cpu {
            pin_command(&mut cmd, c);
        }
        let child = cmd.spawn().map_err(|e| {
            let pinned = cpu.map_or(String::new(), |c| {
                format!(" (pinned to CPU {c} by runtime.cpu_affinity = \"areas\")")
            });
            std::io::Error::new(
                e.kind(),
                format!("starting {}{pinned}: {e}", program.display()),
            )
        })?;
        let pid = child.id();
        self.nodes.push(NodeProcess {
            name: name.to_string(),
            role,
            area,
            child,
            exit: None,
            usage_at_exit: None,
            log: log.to_path_buf(),
        });
        Ok(pid)
    }

    /// Collects exit statuses of children that have ended; returns the names of those that
    /// ended since the last call.
    pub fn poll(&mut self) -> Vec<(String, ExitStatus)> {
        let mut ended = Vec::new();
        for n in &mut self.nodes {
            if n.exit.is_none() && n.reap(false) {
                if let Some(status) = n.exit {
                    ended.push((n.name.clone(), status));
                }
            }
        }
        ended
    }

    /// Polls until every child has exited, `limit` has passed or `cut_short` says to stop
    /// waiting; true when all have exited.
    fn wait_all_exited(&mut self, limit: Duration, cut_short: &dyn Fn() -> bool) -> bool {
        let deadline = Instant::now() + limit;
        loop {
            self.poll();
            if self.nodes.iter().all(|n| n.exit.is_some()) {
                return true;
            }
            if Instant::now() >= deadline || cut_short() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits up to `grace` for every child to exit on its own, then SIGTERM, then SIGKILL. A
    /// second Ctrl-C (or SIGTERM, SIGHUP) skips the waiting and kills at once.
    pub fn stop_all(&mut self, grace: Duration) {
        self.stop_all_unless(grace, &transport::shutdown_insisted);
    }

    /// [`Self::stop_all`], with the waits ended as soon as `cut_short` is true.
    pub fn stop_all_unless(&mut self, grace: Duration, cut_short: &dyn Fn() -> bool) {
        if self.wait_all_exited(grace, cut_short) {
            return;
        }
        let running = || self.nodes.iter().filter(|n| n.exit.is_none());
        if cut_short() {
            let names: Vec<&str> = running().map(|n| n.name.as_str()).collect();
            tracing::warn!(
                "signalled again: killing {} now without waiting",
                names.join(", ")
            );
        } else {
            for n in running() {
                // SAFETY: plain kill(2) on a child we own and have not reaped.
                unsafe {
                    libc::kill(n.child.id() as libc::pid_t, libc::SIGTERM);
                }
            }
            if self.wait_all_exited(Duration::from_secs(2), cut_short) {
                return;
            }
        }
        for n in &mut self.nodes {
            if n.exit.is_none() {
                let _ = n.child.kill();
                n.reap(true);
            }
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop_all(Duration::from_millis(500));
    }
}

/// Where the node binaries are: `--bin-dir`, else next to this executable.
pub fn node_binary(bin_dir: Option<&Path>, name: &str) -> PathBuf {
    let dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from(".")),
    };
    dir.join(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn areas_split_into_contiguous_blocks_over_the_cpus() {
        assert_eq!(
            area_cpus(4, &[0, 1]),
            vec![Some(0), Some(0), Some(1), Some(1)]
        );
        assert_eq!(area_cpus(3, &[2, 5]), vec![Some(2), Some(2), Some(5)]);
        assert_eq!(
            area_cpus(4, &(0..16).collect::<Vec<_>>()),
            vec![Some(0), Some(4), Some(8), Some(12)]
        );
        let sixteen = area_cpus(16, &[0, 1]);
        assert_eq!(sixteen.iter().filter(|c| **c == Some(0)).count(), 8);
        assert_eq!(sixteen.iter().filter(|c| **c == Some(1)).count(), 8);
        // One CPU: nothing to spread over, nothing pinned.
        assert_eq!(area_cpus(4, &[3]), vec![None; 4]);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_child_is_signalled_when_the_thread_that_spawned_it_ends() {
        use std::os::unix::process::ExitStatusExt;
        // The spawning thread ends without waiting, as a killed bench would.
        let mut child = std::thread::spawn(|| {
            let mut cmd = Command::new("sleep");
            cmd.arg("60");
            end_with_parent(&mut cmd, libc::SIGTERM);
            cmd.spawn().expect("sleep")
        })
        .join()
        .unwrap();
        let pid = child.id() as libc::pid_t;
        let (tx, rx) = std::sync::mpsc::channel();
        let waiter = std::thread::spawn(move || tx.send(child.wait().unwrap()));
        let status = rx.recv_timeout(Duration::from_secs(20));
        if status.is_err() {
            // SAFETY: the child is not reaped yet (the waiter still waits), so the pid is ours.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
        let _ = waiter.join();
        let status = status.expect("the child outlived its spawning thread by 20 s");
        assert_eq!(status.signal(), Some(libc::SIGTERM), "{status:?}");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_pinned_child_runs_on_its_cpu_only() {
        let cpus = allowed_cpus();
        assert!(!cpus.is_empty(), "this process has no CPUs?");
        let cpu = *cpus.last().unwrap();
        let dir = std::env::temp_dir().join(format!("lfc-pin-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("child.log");
        let mut children = Children::default();
        children
            .spawn(
                "probe",
                "probe",
                1,
                Path::new("/bin/sh"),
                &[
                    "-c".into(),
                    "grep Cpus_allowed_list /proc/self/status".into(),
                ],
                &log,
                Some(cpu),
            )
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while children.nodes[0].exit.is_none() && Instant::now() < deadline {
            children.poll();
            std::thread::sleep(Duration::from_millis(10));
        }
        children.stop_all(Duration::from_secs(1));
        let out = std::fs::read_to_string(&log).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(
            out.split_whitespace().last(),
            Some(cpu.to_string().as_str()),
            "{out}"
        );
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_reaped_child_leaves_its_exit_status_and_whole_life_usage() {
        let dir = std::env::temp_dir().join(format!("lfc-usage-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut children = Children::default();
        let spawn = |children: &mut Children, name: &str, script: &str| {
            children
                .spawn(
                    name,
                    "probe",
                    1,
                    Path::new("/bin/sh"),
                    &["-c".into(), script.into()],
                    &dir.join(format!("{name}.log")),
                    None,
                )
                .unwrap()
        };
        // dd holds a 24 MiB block in memory; the shell loop burns CPU in user space.
        spawn(
            &mut children,
            "memory",
            "exec dd if=/dev/zero of=/dev/null bs=24M count=2 status=none",
        );
        spawn(
            &mut children,
            "cpu",
            "i=0; while [ $i -lt 200000 ]; do i=$((i+1)); done; exit 3",
        );
        // Left running: stop_all's SIGTERM reaps it, with its usage too.
        spawn(&mut children, "sleeper", "exec sleep 60");
        let deadline = Instant::now() + Duration::from_secs(60);
        while children.nodes[..2].iter().any(|n| n.exit.is_none()) && Instant::now() < deadline {
            children.poll();
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(children.nodes[2].exit.is_none(), "sleep 60 ended early");
        children.stop_all(Duration::from_millis(100));
        let _ = std::fs::remove_dir_all(&dir);

        let [memory, cpu, sleeper] = &children.nodes[..] else {
            panic!("three children")
        };
        assert_eq!(memory.exit.and_then(|s| s.code()), Some(0));
        let usage = memory.usage_at_exit.expect("dd's usage");
        assert!(usage.peak_rss_kib >= 24 * 1024, "{usage:?}");
        assert_eq!(cpu.exit.and_then(|s| s.code()), Some(3));
        let usage = cpu.usage_at_exit.expect("the loop's usage");
        assert!(usage.cpu_user_s + usage.cpu_system_s > 0.05, "{usage:?}");
        // No upper bound on the loop's peak: a child's ru_maxrss keeps the high-water mark of
        // the process it was forked from (the test binary, tens of MB while other tests run
        // beside it), so only dd's lower bound says something.
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(
            sleeper.exit.and_then(|s| s.signal()),
            Some(libc::SIGTERM),
            "{:?}",
            sleeper.exit
        );
        assert!(sleeper.usage_at_exit.is_some());
    }

    /// A node that ignores SIGTERM (hung, or stopped in a debugger) is killed at once, with no
    /// grace and no SIGTERM wait, once the user signals a second time.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_second_signal_kills_a_node_that_ignores_sigterm_without_waiting() {
        use std::os::unix::process::ExitStatusExt;
        use std::sync::atomic::{AtomicBool, Ordering};
        let dir = std::env::temp_dir().join(format!("lfc-insist-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut children = Children::default();
        let pid = children
            .spawn(
                "stubborn",
                "probe",
                1,
                Path::new("/bin/sh"),
                &["-c".into(), "trap '' TERM; exec sleep 3600".into()],
                &dir.join("stubborn.log"),
                None,
            )
            .unwrap();
        let insisted = AtomicBool::new(false);
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        std::thread::scope(|scope| {
            scope.spawn(|| {
                // An hour of grace: only the second signal can end it within the test's bound.
                children.stop_all_unless(Duration::from_secs(3600), &|| {
                    insisted.load(Ordering::SeqCst)
                });
                done_tx.send(()).unwrap();
            });
            assert!(
                done_rx.recv_timeout(Duration::from_millis(300)).is_err(),
                "stop_all returned before the grace was cut short"
            );
            insisted.store(true, Ordering::SeqCst);
            let stopped = done_rx.recv_timeout(Duration::from_secs(60)).is_ok();
            if !stopped {
                // Ends the hour's wait, so that the scope can join and the test fail now.
                // SAFETY: kill(2) on the child spawned above.
                unsafe {
                    libc::kill(pid as libc::pid_t, libc::SIGKILL);
                }
            }
            assert!(stopped, "stop_all kept waiting after the second signal");
        });
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(
            children.nodes[0].exit.and_then(|s| s.signal()),
            Some(libc::SIGKILL),
            "{:?}",
            children.nodes[0].exit
        );
    }
}
