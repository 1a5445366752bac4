//! The machine's own wake-up latency limit, measured in the same run:
//! `cyclictest` (rt-tests) at each loop's SCHED_FIFO priority and period,
//! pinned to the loop's CPU. Latency figures of our loops are only
//! meaningful next to it.
//!
//! The pinning matters: a loop pinned to CPU 1 waits behind whatever runs
//! there at a higher priority (on the test rig, the world simulator), and
//! an unpinned cyclictest thread would be pushed to the other CPU by the
//! RT scheduler instead and measure a limit the loop cannot have.

use serde::Serialize;
use std::process::{Child, Command, Stdio};

/// Histogram range given to cyclictest \[µs\]; later wake-ups count as overflow.
const HIST_US: u32 = 20_000;

/// One cyclictest thread's result.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CyclicResult {
    pub period_us: u64,
    pub priority: u8,
    /// The CPU it was pinned to (`cyclictest -a`); `None` = unpinned (the
    /// loop's CPU does not exist on this machine).
    pub cpu: Option<usize>,
    pub cycles: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    /// Wake-ups at least one period late \[count\]: the deadlines a loop
    /// with no run time would have missed on this platform in this run.
    pub late_cycles: u64,
}

/// What the reference run gave.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct Reference {
    /// "cyclictest" or "none".
    pub tool: String,
    /// Why there is no reference, when there is none.
    pub note: String,
    pub runs: Vec<CyclicResult>,
}

impl Reference {
    /// The run at this loop's period and priority, if any.
    pub fn for_loop(&self, period_us: u64, priority: u8) -> Option<&CyclicResult> {
        self.runs
            .iter()
            .find(|r| r.period_us == period_us && r.priority == priority)
    }
}

/// What one cyclictest thread imitates: a loop's period, SCHED_FIFO
/// priority and CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Contract {
    pub period_us: u64,
    pub priority: u8,
    /// `None` = leave it unpinned.
    pub cpu: Option<usize>,
}

/// Running cyclictest processes.
pub struct Running {
    children: Vec<(Contract, Child)>,
    note: String,
}

/// Distinct contracts of the flight loops, each pinned to the loop's CPU
/// when this machine has it (the loops fall back to unpinned otherwise,
/// `rt::apply`).
fn loop_contracts() -> Vec<Contract> {
    let n_cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut v: Vec<Contract> = ipc_types::SERVICES
        .iter()
        .filter(|s| s.side != ipc_types::Side::World && s.period_us > 0)
        .map(|s| Contract {
            period_us: s.period_us,
            priority: s.rt_priority,
            cpu: (s.cpu < n_cpus).then_some(s.cpu),
        })
        .collect();
    v.sort();
    v.dedup();
    v
}

/// Starts one cyclictest per loop contract for `duration_s`, or notes why not.
pub fn start(duration_s: f64) -> Running {
    start_for(&loop_contracts(), duration_s)
}

/// Starts one cyclictest per contract.
pub fn start_for(contracts: &[Contract], duration_s: f64) -> Running {
    let mut children = Vec::new();
    let mut note = String::new();
    if Command::new("cyclictest")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_err()
    {
        return Running {
            children,
            note: "cyclictest is not installed (Debian package rt-tests): no same-run reference"
                .into(),
        };
    }
    let secs = duration_s.ceil().max(1.0) as u64;
    for &c in contracts {
        let mut cmd = Command::new("cyclictest");
        cmd.args(["-q", "-m", "--policy=fifo"])
            .arg(format!("-p{}", c.priority))
            .arg(format!("-i{}", c.period_us))
            .arg(format!("-D{secs}"))
            .arg(format!("-h{HIST_US}"));
        if let Some(cpu) = c.cpu {
            cmd.arg(format!("-a{cpu}"));
        }
        let r = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn();
        match r {
            Ok(child) => children.push((c, child)),
            Err(e) => note = format!("cyclictest failed to start: {e}"),
        }
    }
    Running { children, note }
}

/// Removes `/dev/shm/cyclictest<pid>`, which cyclictest (rt-tests 2.x)
/// creates for its statistics and does not remove when it exits.
pub fn remove_shm_of(pid: u32) {
    let _ = std::fs::remove_file(format!("/dev/shm/cyclictest{pid}"));
}

/// Waits for (or, when `stop_now`, stops) the runs and parses their histograms.
pub fn finish(r: &mut Running, stop_now: bool) -> Reference {
    let mut runs = Vec::new();
    let mut note = r.note.clone();
    for (c, child) in r.children.drain(..) {
        if stop_now {
            crate::launch::signal(child.id(), libc::SIGINT);
        }
        let pid = child.id();
        let waited = child.wait_with_output();
        // cyclictest leaves its shared-memory statistics behind
        remove_shm_of(pid);
        match waited {
            Ok(out) => match parse_histogram(&String::from_utf8_lossy(&out.stdout)) {
                Some((cycles, p50, p99, p999, max)) => runs.push(CyclicResult {
                    period_us: c.period_us,
                    priority: c.priority,
                    cpu: c.cpu,
                    cycles,
                    p50_us: p50,
                    p99_us: p99,
                    p999_us: p999,
                    max_us: max,
                    late_cycles: count_at_least(&String::from_utf8_lossy(&out.stdout), c.period_us)
                        .unwrap_or(0),
                }),
                None => {
                    note =
                        "cyclictest printed no histogram (not permitted to run SCHED_FIFO?)".into()
                }
            },
            Err(e) => note = format!("cyclictest: {e}"),
        }
    }
    Reference {
        tool: if runs.is_empty() {
            "none".into()
        } else {
            "cyclictest".into()
        },
        note,
        runs,
    }
}

/// Parses cyclictest's `-h` output (one thread): bucket lines `US COUNT`,
/// then `# Total`, `# Max Latencies`, `# Histogram Overflows`. Returns
/// (cycles, p50, p99, p99.9, max) in µs; overflowed samples sit above the
/// histogram range, at the reported maximum.
pub fn parse_histogram(text: &str) -> Option<(u64, f64, f64, f64, f64)> {
    let mut buckets: Vec<(u64, u64)> = Vec::new();
    let mut max_us: Option<f64> = None;
    let mut overflow = 0u64;
    for line in text.lines() {
        let l = line.trim();
        if let Some(rest) = l.strip_prefix("# Max Latencies:") {
            max_us = rest.split_whitespace().next().and_then(|v| v.parse().ok());
        } else if let Some(rest) = l.strip_prefix("# Histogram Overflows:") {
            overflow = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        } else if !l.starts_with('#') {
            let mut it = l.split_whitespace();
            if let (Some(a), Some(b)) = (it.next(), it.next()) {
                if let (Ok(us), Ok(n)) = (a.parse::<u64>(), b.parse::<u64>()) {
                    buckets.push((us, n));
                }
            }
        }
    }
    let in_range: u64 = buckets.iter().map(|b| b.1).sum();
    let total = in_range + overflow;
    if total == 0 {
        return None;
    }
    let max = max_us.unwrap_or_else(|| {
        buckets
            .iter()
            .rev()
            .find(|b| b.1 > 0)
            .map(|b| b.0 as f64)
            .unwrap_or(0.0)
    });
    let pct = |p: f64| -> f64 {
        let want = ((p * total as f64).ceil() as u64).max(1);
        let mut acc = 0;
        for &(us, n) in &buckets {
            acc += n;
            if acc >= want {
                return us as f64;
            }
        }
        max
    };
    Some((total, pct(0.5), pct(0.99), pct(0.999), max))
}

/// Samples of cyclictest's `-h` output at or above `threshold_us` (the
/// histogram overflows included: they lie beyond its range). `None` when
/// the text holds no histogram.
pub fn count_at_least(text: &str, threshold_us: u64) -> Option<u64> {
    let mut n = 0u64;
    let mut any = false;
    for line in text.lines() {
        let l = line.trim();
        if let Some(rest) = l.strip_prefix("# Histogram Overflows:") {
            let o: u64 = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            if threshold_us <= u64::from(HIST_US) {
                n += o;
            }
        } else if !l.starts_with('#') {
            let mut it = l.split_whitespace();
            if let (Some(a), Some(b)) = (it.next(), it.next()) {
                if let (Ok(us), Ok(c)) = (a.parse::<u64>(), b.parse::<u64>()) {
                    any = true;
                    if us >= threshold_us {
                        n += c;
                    }
                }
            }
        }
    }
    any.then_some(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_histogram_with_overflow() {
        let mut s = String::from("# /dev/cpu_dma_latency set to 0us\n# Histogram\n");
        // 1000 samples: 900 at 5 µs, 98 at 10 µs, 1 at 50 µs, 1 overflow.
        for us in 0..100u64 {
            let n = match us {
                5 => 900,
                10 => 98,
                50 => 1,
                _ => 0,
            };
            s.push_str(&format!("{us:06} {n:06}\n"));
        }
        s.push_str("# Total: 000000999\n# Min Latencies: 00005\n# Avg Latencies: 00005\n# Max Latencies: 25000\n# Histogram Overflows: 00001\n");
        let (n, p50, p99, p999, max) = parse_histogram(&s).unwrap();
        assert_eq!(n, 1000);
        assert_eq!(p50, 5.0);
        assert_eq!(p99, 10.0);
        assert_eq!(p999, 50.0);
        assert_eq!(max, 25000.0);
    }

    #[test]
    fn counts_late_wake_ups_with_overflows() {
        let s = "000001 000010\n000050 000003\n000100 000002\n# Histogram Overflows: 00004\n";
        assert_eq!(count_at_least(s, 50), Some(9));
        assert_eq!(count_at_least(s, 100), Some(6));
        assert_eq!(count_at_least(s, 101), Some(4));
        assert_eq!(count_at_least("# Histogram\n", 5), None);
    }

    #[test]
    fn a_finished_reference_leaves_no_shared_memory() {
        let c = Contract {
            period_us: 1000,
            priority: 1,
            cpu: None,
        };
        let mut r = start_for(&[c], 1.0);
        let pids: Vec<u32> = r.children.iter().map(|c| c.1.id()).collect();
        std::thread::sleep(std::time::Duration::from_millis(300));
        let _ = finish(&mut r, true);
        for p in pids {
            let f = format!("/dev/shm/cyclictest{p}");
            assert!(!std::path::Path::new(&f).exists(), "{f} left behind");
        }
    }

    #[test]
    fn every_loop_has_a_reference_pinned_where_it_runs() {
        let n_cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let cs = loop_contracts();
        for s in ipc_types::SERVICES
            .iter()
            .filter(|s| s.side != ipc_types::Side::World)
        {
            let want = Contract {
                period_us: s.period_us,
                priority: s.rt_priority,
                cpu: (s.cpu < n_cpus).then_some(s.cpu),
            };
            assert!(cs.contains(&want), "{}: no {want:?} in {cs:?}", s.name);
        }
        // The world simulator is the test rig, not a loop under test.
        let sim = &ipc_types::SERVICES[ipc_types::svc::SIM as usize];
        assert!(cs.iter().all(|c| c.priority != sim.rt_priority), "{cs:?}");
    }

    #[test]
    fn empty_output_is_no_reference() {
        assert!(parse_histogram("# Histogram\n").is_none());
    }
}
