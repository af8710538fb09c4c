//! Which machine a benchmark ran on: the CPU, its caches, memory, kernel, whether it is a guest
//! and whether the guest polls before it halts an idle vCPU, read from /proc and /sys (Linux; a
//! field is `None` where its file is missing or unreadable).
//!
//! Why: the project's VM does not always land on the same host. On 2026-12-19 it ran on an AMD
//! EPYC with 512 KiB of L2 per core; the first write-up had described an Intel Xeon with 2 MiB,
//! and nothing recorded which host the days between ran on, when cross-process figures moved by
//! 2-3x. Figures from two hosts are not one series; bench.json says which host each came from.

use serde::Serialize;

/// One cache of the first CPU, as the kernel describes it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cache {
    pub level: u8,
    /// "Data", "Instruction" or "Unified".
    pub kind: String,
    pub size_kib: u64,
    /// The CPUs that share it, in the kernel's list form ("0", "0-1").
    pub shared_cpu_list: String,
}

/// What `/proc/cpuinfo` says about the first CPU.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CpuInfo {
    pub vendor: Option<String>,
    /// The model name; a VM may hide the number ("AMD EPYC").
    pub model_name: Option<String>,
    /// Family, model and stepping identify the generation when the name does not.
    pub family: Option<u32>,
    pub model: Option<u32>,
    pub stepping: Option<u32>,
    pub mhz: Option<f64>,
    /// The `hypervisor` flag: this is a guest.
    pub hypervisor: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Machine {
    pub cpu: CpuInfo,
    /// CPUs this process can use at once (`available_parallelism`: the online CPUs, narrowed
    /// by the affinity mask and a cgroup quota).
    pub logical_cpus: usize,
    /// CPUs this process may run on (what the bench pins to).
    pub allowed_cpus: Vec<usize>,
    pub caches: Vec<Cache>,
    pub mem_total_mib: Option<f64>,
    pub kernel: Option<String>,
    /// `haltpoll.guest_halt_poll_ns`: how long the haltpoll cpuidle governor polls before it
    /// halts an idle vCPU. It only acts when `cpuidle_driver` is `"haltpoll"`: the parameter
    /// exists whenever the governor is built in, also where no cpuidle driver is registered
    /// and every idle vCPU halts at once (the project's VM on 2026-12-21 read 200000 here with
    /// driver `"none"`).
    pub guest_halt_poll_ns: Option<u64>,
    /// `/sys/devices/system/cpu/cpuidle/current_driver` ("haltpoll", "acpi_idle", "none", ...).
    pub cpuidle_driver: Option<String>,
}

impl Machine {
    /// Reads the running machine's description.
    pub fn probe() -> Machine {
        let read = |path: &str| std::fs::read_to_string(path).ok();
        Machine {
            cpu: read("/proc/cpuinfo")
                .map(|t| parse_cpuinfo(&t))
                .unwrap_or_default(),
            logical_cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            allowed_cpus: crate::launch::allowed_cpus(),
            caches: caches_of_cpu0(),
            mem_total_mib: read("/proc/meminfo").and_then(|t| parse_mem_total_mib(&t)),
            kernel: read("/proc/sys/kernel/osrelease").map(|s| s.trim().to_string()),
            guest_halt_poll_ns: read("/sys/module/haltpoll/parameters/guest_halt_poll_ns")
                .and_then(|s| s.trim().parse().ok()),
            cpuidle_driver: read("/sys/devices/system/cpu/cpuidle/current_driver")
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty()),
        }
    }

    /// One line for a report: "AMD EPYC (family 25, model 1), 2 CPUs, L1d 32 KiB, L2 512 KiB,
    /// L3 32768 KiB shared by 0-1, 24106 MiB, kernel 6.18.44, guest (halt poll 0 ns)". A guest
    /// whose cpuidle driver is not haltpoll says so instead of quoting the inert parameter:
    /// "guest (cpuidle driver none: no halt polling)".
    pub fn summary_line(&self) -> String {
        let mut parts = Vec::new();
        let name = self.cpu.model_name.as_deref().unwrap_or("unknown CPU");
        parts.push(match (self.cpu.family, self.cpu.model) {
            (Some(family), Some(model)) => format!("{name} (family {family}, model {model})"),
            _ => name.to_string(),
        });
        parts.push(format!("{} CPUs", self.logical_cpus));
        for c in self.caches.iter().filter(|c| c.kind != "Instruction") {
            let kind = if c.kind == "Data" { "d" } else { "" };
            let shared = if c.shared_cpu_list.contains(['-', ',']) {
                format!(" shared by {}", c.shared_cpu_list)
            } else {
                String::new()
            };
            parts.push(format!("L{}{kind} {} KiB{shared}", c.level, c.size_kib));
        }
        if let Some(mib) = self.mem_total_mib {
            parts.push(format!("{mib:.0} MiB"));
        }
        if let Some(k) = &self.kernel {
            parts.push(format!("kernel {k}"));
        }
        if self.cpu.hypervisor {
            parts.push(
                match (self.cpuidle_driver.as_deref(), self.guest_halt_poll_ns) {
                    (Some(driver), _) if driver != "haltpoll" => {
                        format!("guest (cpuidle driver {driver}: no halt polling)")
                    }
                    (_, Some(ns)) => format!("guest (halt poll {ns} ns)"),
                    (_, None) => "guest".to_string(),
                },
            );
        }
        parts.join(", ")
    }
}

/// The whole machine's CPU time from `/proc/stat` (all CPUs summed): what ran, what was idle,
/// and what the hypervisor gave to someone else (`steal`: time this guest's vCPUs wanted to
/// run and could not). Steal is the one direct measure of neighbours on a shared host; the
/// load average counts the bench's own processes too. Kept in the kernel's ticks, so that
/// differences are exact.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CpuTimes {
    /// user + nice + system + irq + softirq.
    pub busy_ticks: u64,
    /// idle + iowait.
    pub idle_ticks: u64,
    pub steal_ticks: u64,
    pub ticks_per_s: u64,
}

impl CpuTimes {
    /// Now, or `None` where /proc/stat cannot be read.
    pub fn read() -> Option<CpuTimes> {
        // SAFETY: sysconf only reads a configuration value.
        let ticks = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        let ticks_per_s = if ticks > 0 { ticks as u64 } else { 100 };
        parse_proc_stat(&std::fs::read_to_string("/proc/stat").ok()?, ticks_per_s)
    }

    /// The CPU time between `earlier` and `self`.
    pub fn since(&self, earlier: &CpuTimes) -> CpuTimes {
        CpuTimes {
            busy_ticks: self.busy_ticks.saturating_sub(earlier.busy_ticks),
            idle_ticks: self.idle_ticks.saturating_sub(earlier.idle_ticks),
            steal_ticks: self.steal_ticks.saturating_sub(earlier.steal_ticks),
            ticks_per_s: self.ticks_per_s,
        }
    }

    fn seconds(&self, ticks: u64) -> f64 {
        ticks as f64 / self.ticks_per_s.max(1) as f64
    }

    pub fn steal_s(&self) -> f64 {
        self.seconds(self.steal_ticks)
    }

    /// Steal as a share of all the CPU time that passed (0 when none passed).
    pub fn steal_fraction(&self) -> f64 {
        let total = self.busy_ticks + self.idle_ticks + self.steal_ticks;
        if total > 0 {
            self.steal_ticks as f64 / total as f64
        } else {
            0.0
        }
    }

    pub fn to_json(self) -> serde_json::Value {
        serde_json::json!({
            "busy_s": self.seconds(self.busy_ticks), "idle_s": self.seconds(self.idle_ticks),
            "steal_s": self.steal_s(), "steal_fraction": self.steal_fraction(),
        })
    }
}

/// The aggregate `cpu` line of `/proc/stat` (user nice system idle iowait irq softirq steal
/// ..., in ticks of `ticks_per_s`; a kernel without the steal column gives 0 steal).
pub fn parse_proc_stat(text: &str, ticks_per_s: u64) -> Option<CpuTimes> {
    let line = text.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse::<u64>())
        .collect::<Result<_, _>>()
        .ok()?;
    if v.len() < 4 {
        return None;
    }
    let at = |i: usize| v.get(i).copied().unwrap_or(0);
    Some(CpuTimes {
        busy_ticks: at(0) + at(1) + at(2) + at(5) + at(6),
        idle_ticks: at(3) + at(4),
        steal_ticks: at(7),
        ticks_per_s,
    })
}

/// The fields of the first processor block of `/proc/cpuinfo`.
pub fn parse_cpuinfo(text: &str) -> CpuInfo {
    let mut info = CpuInfo::default();
    for line in text.lines() {
        // The first blank line ends the first CPU's block.
        if line.trim().is_empty() {
            if info.vendor.is_some() || info.model_name.is_some() {
                break;
            }
            continue;
        }
        let Some((key, value)) = line.split_once(':') else {
            continue;
        };
        let value = value.trim();
        match key.trim() {
            "vendor_id" => info.vendor = Some(value.to_string()),
            "model name" => info.model_name = Some(value.to_string()),
            "cpu family" => info.family = value.parse().ok(),
            "model" => info.model = value.parse().ok(),
            "stepping" => info.stepping = value.parse().ok(),
            "cpu MHz" => info.mhz = value.parse().ok(),
            "flags" => info.hypervisor = value.split_whitespace().any(|f| f == "hypervisor"),
            _ => {}
        }
    }
    info
}

/// `MemTotal` of `/proc/meminfo` in MiB.
pub fn parse_mem_total_mib(text: &str) -> Option<f64> {
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// A cache size as sysfs writes it ("32K", "512K", "32768K", "2M") in KiB.
pub fn parse_cache_size_kib(text: &str) -> Option<u64> {
    let t = text.trim();
    let (number, scale) = match t.as_bytes().last()? {
        b'K' => (&t[..t.len() - 1], 1),
        b'M' => (&t[..t.len() - 1], 1024),
        b'G' => (&t[..t.len() - 1], 1024 * 1024),
        // Plain bytes.
        _ => return t.parse::<u64>().ok().map(|b| b / 1024),
    };
    number.parse::<u64>().ok().map(|n| n * scale)
}

fn caches_of_cpu0() -> Vec<Cache> {
    let dir = std::path::Path::new("/sys/devices/system/cpu/cpu0/cache");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut caches: Vec<Cache> = entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("index"))
        .filter_map(|e| {
            let field = |name: &str| {
                std::fs::read_to_string(e.path().join(name))
                    .ok()
                    .map(|s| s.trim().to_string())
            };
            Some(Cache {
                level: field("level")?.parse().ok()?,
                kind: field("type")?,
                size_kib: parse_cache_size_kib(&field("size")?)?,
                shared_cpu_list: field("shared_cpu_list").unwrap_or_default(),
            })
        })
        .collect();
    caches.sort_by(|a, b| (a.level, &a.kind).cmp(&(b.level, &b.kind)));
    caches
}

/// What entering and leaving the kernel costs on this machine, in nanoseconds per call: the
/// fastest of `rounds` timings of `calls` `getppid` system calls (the fastest, so that a VM
/// stall in one round does not count). Every delivery between nodes takes about eight system
/// calls (docs/benchmarks.md, 2026-12-21), and on the project's VM one call cost 0.5-1.0 us on
/// one boot, where a bare-metal machine takes well under 0.1 us: the figure says how much of a
/// day's networked results is the kernel boundary. `None` off Linux or for zero calls.
pub fn kernel_entry_ns(calls: u32, rounds: u32) -> Option<f64> {
    if !cfg!(target_os = "linux") || calls == 0 {
        return None;
    }
    (0..rounds.max(1))
        .map(|_| {
            let started = std::time::Instant::now();
            for _ in 0..calls {
                // SAFETY: getppid has no arguments and no side effects; it cannot fail.
                std::hint::black_box(unsafe { libc::syscall(libc::SYS_getppid) });
            }
            started.elapsed().as_nanos() as f64 / f64::from(calls)
        })
        .min_by(f64::total_cmp)
}

/// The commit of the git checkout in the working directory and whether it has uncommitted
/// changes to tracked files (`None` outside a checkout or without git). The bench is run from
/// the repository (docs/benchmarks.md), so this names the code that was measured, as far as
/// the binaries were built from it.
pub fn checkout_commit() -> Option<(String, bool)> {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .stderr(std::process::Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = git(&["rev-parse", "HEAD"])?;
    let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty())?;
    Some((commit, dirty))
}

#[cfg(test)]
mod tests {
    use super::*;

    const CPUINFO: &str = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\n\
        model\t\t: 1\nmodel name\t: AMD EPYC\nstepping\t: 1\ncpu MHz\t\t: 2445.424\n\
        flags\t\t: fpu sse2 hypervisor lm\n\nprocessor\t: 1\nvendor_id\t: Other\n\
        model name\t: Not this one\n";

    #[test]
    fn cpuinfo_is_read_from_the_first_processor_block() {
        let info = parse_cpuinfo(CPUINFO);
        assert_eq!(info.vendor.as_deref(), Some("AuthenticAMD"));
        assert_eq!(info.model_name.as_deref(), Some("AMD EPYC"));
        assert_eq!(
            (info.family, info.model, info.stepping),
            (Some(25), Some(1), Some(1))
        );
        assert_eq!(info.mhz, Some(2445.424));
        assert!(info.hypervisor);
        let bare = parse_cpuinfo("model name\t: X\nflags\t: fpu sse2\n");
        assert!(!bare.hypervisor);
        assert_eq!(bare.family, None);
    }

    #[test]
    fn cache_sizes_and_memory_are_read_in_kib_and_mib() {
        assert_eq!(parse_cache_size_kib("32K"), Some(32));
        assert_eq!(parse_cache_size_kib("32768K\n"), Some(32768));
        assert_eq!(parse_cache_size_kib("2M"), Some(2048));
        assert_eq!(parse_cache_size_kib("65536"), Some(64));
        assert_eq!(parse_cache_size_kib("big"), None);
        assert_eq!(parse_cache_size_kib(""), None);
        let meminfo = "MemTotal:       24683768 kB\nMemFree:  1 kB\n";
        assert_eq!(parse_mem_total_mib(meminfo), Some(24683768.0 / 1024.0));
        assert_eq!(parse_mem_total_mib("MemFree: 1 kB\n"), None);
    }

    #[test]
    fn proc_stat_gives_busy_idle_and_stolen_seconds() {
        let stat = "cpu  1303826 0 322655 851766 3789 0 86525 11246 0 0\n\
                    cpu0 632906 0 159746 447660 923 0 42349 5692 0 0\n";
        let t = parse_proc_stat(stat, 100).unwrap();
        assert_eq!(t.busy_ticks, 1303826 + 322655 + 86525);
        assert_eq!(t.idle_ticks, 851766 + 3789);
        assert_eq!(t.steal_s(), 112.46);
        let later = CpuTimes {
            busy_ticks: t.busy_ticks + 300,
            idle_ticks: t.idle_ticks + 50,
            steal_ticks: t.steal_ticks + 50,
            ..t
        };
        let d = later.since(&t);
        assert_eq!(d.steal_fraction(), 0.125);
        assert_eq!(d.to_json()["busy_s"], 3.0);
        assert_eq!(d.to_json()["steal_s"], 0.5);
        // Kernels before 2.6.11 had no steal column: zero, not an error.
        let old = parse_proc_stat("cpu 10 0 10 80\n", 100).unwrap();
        assert_eq!(old.steal_ticks, 0);
        assert_eq!(parse_proc_stat("cpu 1 2\n", 100), None);
        assert_eq!(parse_proc_stat("intr 5\n", 100), None);
        assert_eq!(CpuTimes::default().steal_fraction(), 0.0);
    }

    #[test]
    fn the_summary_line_names_the_cpu_caches_and_guest() {
        let machine = Machine {
            cpu: parse_cpuinfo(CPUINFO),
            logical_cpus: 2,
            allowed_cpus: vec![0, 1],
            caches: vec![
                Cache {
                    level: 1,
                    kind: "Data".into(),
                    size_kib: 32,
                    shared_cpu_list: "0".into(),
                },
                Cache {
                    level: 1,
                    kind: "Instruction".into(),
                    size_kib: 32,
                    shared_cpu_list: "0".into(),
                },
                Cache {
                    level: 3,
                    kind: "Unified".into(),
                    size_kib: 32768,
                    shared_cpu_list: "0-1".into(),
                },
            ],
            mem_total_mib: Some(1024.0),
            kernel: Some("6.1".into()),
            guest_halt_poll_ns: Some(0),
            cpuidle_driver: Some("haltpoll".into()),
        };
        assert_eq!(
            machine.summary_line(),
            "AMD EPYC (family 25, model 1), 2 CPUs, L1d 32 KiB, L3 32768 KiB shared by 0-1, \
             1024 MiB, kernel 6.1, guest (halt poll 0 ns)"
        );
        // Where no cpuidle driver polls, the governor's parameter is inert and is not quoted.
        let halting = Machine {
            guest_halt_poll_ns: Some(200_000),
            cpuidle_driver: Some("none".into()),
            ..machine.clone()
        };
        assert!(
            halting
                .summary_line()
                .ends_with("kernel 6.1, guest (cpuidle driver none: no halt polling)"),
            "{}",
            halting.summary_line()
        );
        // An older kernel without the cpuidle file: the parameter is all there is.
        let unknown_driver = Machine {
            guest_halt_poll_ns: Some(200_000),
            cpuidle_driver: None,
            ..machine
        };
        assert!(unknown_driver
            .summary_line()
            .ends_with("guest (halt poll 200000 ns)"));
    }

    #[test]
    fn a_kernel_entry_is_timed_on_linux_and_nothing_is_claimed_for_no_calls() {
        assert_eq!(kernel_entry_ns(0, 3), None);
        if cfg!(target_os = "linux") {
            let ns = kernel_entry_ns(2_000, 2).expect("timed on Linux");
            // A system call takes some nanoseconds and less than a millisecond, even in the
            // slowest VM (a validity check, not a speed figure).
            assert!(ns.is_finite() && ns > 1.0 && ns < 1e6, "{ns} ns");
        }
    }

    #[test]
    fn the_running_machine_has_at_least_one_cpu_and_a_name_on_linux() {
        let m = Machine::probe();
        assert!(m.logical_cpus >= 1);
        if cfg!(all(target_os = "linux", target_arch = "x86_64")) {
            assert!(
                m.cpu.model_name.is_some() || m.cpu.vendor.is_some(),
                "{m:?}"
            );
            assert!(m.mem_total_mib.is_some_and(|mib| mib > 0.0), "{m:?}");
            assert!(m.kernel.is_some(), "{m:?}");
        }
    }
}
