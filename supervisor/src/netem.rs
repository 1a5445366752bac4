//! `haptop netem`: a userspace UDP impairment proxy for the ground ↔ vehicle
//! link (issue 6, "Fault injection"). `tc netem` is not available on our
//! machines, so the WiFi's faults are made here, between the two `link`
//! processes: the ground side connects to `--listen`, every datagram is
//! forwarded to `--forward` (the vehicle's QUIC listener) and back, each
//! direction impaired on its own:
//!
//! - random loss (`--loss`), or bursty loss (`--burst-len`: a
//!   Gilbert–Elliott chain with the same average loss and that mean burst
//!   length);
//! - delay and jitter (`--delay-ms`, `--jitter-ms`: uniform in
//!   `delay ± jitter`, clamped at 0). Order is kept, as on a WiFi link
//!   (802.11 delivers each traffic class in order; its jitter comes from
//!   retransmissions and contention, which delay everything behind): a
//!   datagram never leaves before the one ahead of it. `--reorder` lets
//!   each datagram keep its own delay instead (what `tc netem` does with
//!   a large jitter);
//! - a full partition: scheduled (`--partition START_S+DURATION_S`, from the
//!   proxy's start) or by signal (SIGUSR1 cuts, SIGUSR2 heals).
//!
//! The counts per direction and the partition times (CLOCK_MONOTONIC) go to
//! `--report` as JSON, every second and at exit (SIGTERM/SIGINT).

use anyhow::{bail, Context, Result};
use haptop_core::splitmix::SplitMix;
use serde::Serialize;
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};

/// `haptop netem` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct NetemArgs {
    /// Address the client (the ground link) sends to.
    #[arg(long)]
    pub listen: SocketAddr,
    /// Address every datagram is forwarded to (the vehicle link).
    #[arg(long)]
    pub forward: SocketAddr,
    #[command(flatten)]
    pub impair: Impairment,
    /// Partition window `START_S+DURATION_S` from the proxy's start [s];
    /// repeatable.
    #[arg(long = "partition", value_parser = parse_window)]
    pub partitions: Vec<(f64, f64)>,
    /// JSON report, rewritten every second and at exit.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Seed of the loss and jitter draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// SCHED_FIFO priority of the proxy [1..=99; 0 = SCHED_OTHER]. The
    /// proxy stands for the WiFi, which the hosts' CPUs do not delay: by
    /// default it runs above every haptop loop, so a busy CPU adds no delay
    /// the impairment did not ask for (it sleeps in ppoll between
    /// datagrams and uses well under 1 % of a core).
    #[arg(long, default_value_t = NETEM_RT_PRIORITY,
          value_parser = clap::value_parser!(u8).range(0..=99))]
    pub rt_priority: u8,
}

/// Default SCHED_FIFO priority of the proxy: above every haptop loop
/// (`ipc_types::SERVICES`), below the kernel's own threads at 99.
pub const NETEM_RT_PRIORITY: u8 = 90;

/// How each direction is impaired.
#[derive(clap::Args, Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Impairment {
    /// Average loss per datagram, each direction [1, 0..1].
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Mean length of a loss burst [datagrams]; 1 = independent loss.
    #[arg(long = "burst-len", default_value_t = 1.0)]
    pub burst_len: f64,
    /// One-way delay [ms].
    #[arg(long = "delay-ms", default_value_t = 0.0)]
    pub delay_ms: f64,
    /// Jitter: the delay is uniform in delay ± jitter [ms].
    #[arg(long = "jitter-ms", default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Let datagrams overtake each other (each keeps its own delay) instead
    /// of leaving in order.
    #[arg(long)]
    pub reorder: bool,
}

impl Impairment {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.loss) {
            bail!("--loss {} is outside [0, 1]", self.loss);
        }
        if !(self.burst_len >= 1.0 && self.burst_len.is_finite()) {
            bail!("--burst-len {} must be ≥ 1 datagram", self.burst_len);
        }
        for (k, v) in [
            ("--delay-ms", self.delay_ms),
            ("--jitter-ms", self.jitter_ms),
        ] {
            if !(0.0..=10_000.0).contains(&v) {
                bail!("{k} {v} is outside [0, 10000] ms");
            }
        }
        Ok(())
    }

    /// Parses `loss=0.1,delay_ms=20,jitter_ms=10,burst_len=1` (any subset).
    pub fn parse(s: &str) -> Result<Impairment> {
        let mut i = Impairment {
            loss: 0.0,
            burst_len: 1.0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
            reorder: false,
        };
        for kv in s.split(',').map(str::trim).filter(|kv| !kv.is_empty()) {
            let (k, v) = kv
                .split_once('=')
                .with_context(|| format!("{kv:?}: expected KEY=VALUE"))?;
            let x: f64 = v
                .trim()
                .parse()
                .with_context(|| format!("{kv:?}: {v:?} is not a number"))?;
            match k.trim() {
                "loss" => i.loss = x,
                "burst_len" => i.burst_len = x,
                "delay_ms" => i.delay_ms = x,
                "jitter_ms" => i.jitter_ms = x,
                "reorder" => i.reorder = x != 0.0,
                other => bail!(
                    "{other:?}: unknown impairment (allowed: loss [1], burst_len [datagrams], delay_ms [ms], jitter_ms [ms], reorder [0/1])"
                ),
            }
        }
        i.validate()?;
        Ok(i)
    }
}

fn parse_window(s: &str) -> std::result::Result<(f64, f64), String> {
    let (a, b) = s
        .split_once('+')
        .ok_or_else(|| format!("{s:?}: expected START_S+DURATION_S"))?;
    let a: f64 = a
        .trim()
        .parse()
        .map_err(|_| format!("{a:?}: not seconds"))?;
    let b: f64 = b
        .trim()
        .parse()
        .map_err(|_| format!("{b:?}: not seconds"))?;
    if !(a >= 0.0 && b > 0.0 && a.is_finite() && b.is_finite()) {
        return Err(format!("{s:?}: start must be ≥ 0 and duration > 0"));
    }
    Ok((a, b))
}

/// The loss process of one direction: a two-state (Gilbert–Elliott) chain
/// that loses every datagram in its bad state. Mean burst length `L` sets
/// P(bad → good) = 1/L, and the stationary loss π_bad = p sets
/// P(good → bad) = p / (L (1 − p)). `L = 1` is independent loss.
#[derive(Debug, Clone)]
pub struct LossChain {
    p: f64,
    g2b: f64,
    b2g: f64,
    bad: bool,
}

impl LossChain {
    pub fn new(loss: f64, burst_len: f64) -> LossChain {
        let b2g = 1.0 / burst_len.max(1.0);
        let g2b = if loss >= 1.0 {
            1.0
        } else {
            (loss / (burst_len.max(1.0) * (1.0 - loss))).min(1.0)
        };
        LossChain {
            p: loss,
            g2b,
            b2g,
            bad: false,
        }
    }

    /// Whether the next datagram is lost, from a uniform draw `u` in [0, 1).
    pub fn lose(&mut self, u: f64) -> bool {
        if self.p <= 0.0 {
            return false;
        }
        if self.p >= 1.0 {
            return true;
        }
        if self.b2g >= 1.0 {
            return u < self.p; // independent
        }
        self.bad = if self.bad {
            u >= self.b2g
        } else {
            u < self.g2b
        };
        self.bad
    }
}

/// One direction's counts.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct DirStats {
    pub received: u64,
    pub lost: u64,
    pub partitioned: u64,
    pub forwarded: u64,
    /// UDP payload bytes received (what the link offers the WiFi).
    pub received_bytes: u64,
    /// The largest UDP payload seen \[B\].
    pub max_datagram_bytes: u64,
}

/// A partition as it happened \[CLOCK_MONOTONIC ns\] (`end_ns` 0 = still on).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PartitionRecord {
    pub start_ns: u64,
    pub end_ns: u64,
}

#[derive(Serialize)]
struct Report<'a> {
    listen: String,
    forward: String,
    impairment: Impairment,
    /// Client → server (ground → vehicle).
    up: DirStats,
    /// Server → client.
    down: DirStats,
    partitions: &'a [PartitionRecord],
    clients: usize,
    /// Since the proxy started \[s\] (rates: `received_bytes / elapsed_s`).
    elapsed_s: f64,
}

/// The proxy's seeded generator (loss and jitter draws).
struct Rng(u64);
impl SplitMix for Rng {
    fn state(&mut self) -> &mut u64 {
        &mut self.0
    }
}

static STOP: AtomicBool = AtomicBool::new(false);
/// 0 = no signal; 1 = SIGUSR1 (cut); 2 = SIGUSR2 (heal).
static SIG: AtomicU8 = AtomicU8::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    match sig {
        libc::SIGUSR1 => SIG.store(1, Ordering::SeqCst),
        libc::SIGUSR2 => SIG.store(2, Ordering::SeqCst),
        _ => STOP.store(true, Ordering::SeqCst),
    }
}

fn install_signals() {
    for s in [libc::SIGUSR1, libc::SIGUSR2, libc::SIGTERM, libc::SIGINT] {
        // SAFETY: the handler only stores to atomics (async-signal-safe).
        unsafe {
            libc::signal(s, on_signal as *const () as libc::sighandler_t);
        }
    }
}

/// Most distinct client addresses served at once (each gets its own
/// upstream socket).
const MAX_CLIENTS: usize = 16;
/// A client silent this long \[ns\] (at least; twice the delay when that is
/// longer) gives its slot to a new address when
/// all are taken: a Zenoh peer redials from a new port after every expired
/// session, so slots of dead ports would otherwise run out after a few
/// partitions. Far above any delay the proxy holds a datagram for.
const CLIENT_IDLE_NS: u64 = 1_000_000_000;
/// One client address and the upstream socket that stands for it.
struct Client {
    addr: SocketAddr,
    sock: UdpSocket,
    /// When it last carried a datagram, either way \[ns\].
    heard_ns: u64,
}

/// Datagrams waiting out their delay, at most.
const MAX_QUEUED: usize = 65_536;

struct Pending {
    due_ns: u64,
    order: u64,
    /// `Some(i)`: to the server on client i's socket; `None` + `to`: to a client.
    client: usize,
    up: bool,
    data: Vec<u8>,
}
impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        (self.due_ns, self.order) == (o.due_ns, o.order)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (self.due_ns, self.order).cmp(&(o.due_ns, o.order))
    }
}

/// Runs the proxy until SIGTERM/SIGINT.
pub fn run(a: &NetemArgs) -> Result<()> {
    a.impair.validate()?;
    install_signals();
    haptop_runtime::log::init("haptop-netem");
    // Before the sockets exist: nothing else runs yet. A refused step is
    // warned about (and recorded) by rt::apply, never fatal.
    let prio = if haptop_runtime::rt::no_rt_requested() {
        0
    } else {
        a.rt_priority
    };
    let _rt = haptop_runtime::rt::apply(&haptop_runtime::RtSettings {
        name: "netem",
        priority: prio,
        cpu: None,
        lock_memory: prio > 0,
        prefault_stack_bytes: 0,
    });
    let listen = UdpSocket::bind(a.listen).with_context(|| format!("binding {}", a.listen))?;
    listen.set_nonblocking(true)?;
    let bind_any: SocketAddr = if a.forward.is_ipv4() {
        "0.0.0.0:0".parse()?
    } else {
        "[::]:0".parse()?
    };
    let t0 = haptop_runtime::now_ns();
    let windows: Vec<(u64, u64)> = a
        .partitions
        .iter()
        .map(|&(s, d)| (t0 + (s * 1e9) as u64, t0 + ((s + d) * 1e9) as u64))
        .collect();
    let mut rng = Rng(a.seed);
    let mut chains = [
        LossChain::new(a.impair.loss, a.impair.burst_len),
        LossChain::new(a.impair.loss, a.impair.burst_len),
    ];
    let mut stats = [DirStats::default(); 2];
    let mut clients: Vec<Client> = Vec::new();
    // a slot is given away only once nothing of its client can be queued
    let idle_ns =
        CLIENT_IDLE_NS.max((2.0 * (a.impair.delay_ms + a.impair.jitter_ms.abs()) * 1e6) as u64);
    let mut queue: BinaryHeap<Reverse<Pending>> = BinaryHeap::new();
    let mut order = 0u64;
    // per direction: when the last datagram queued leaves (FIFO jitter)
    let mut last_due = [0u64; 2];
    let mut signalled_cut = false;
    let mut partitions: Vec<PartitionRecord> = Vec::new();
    let mut was_cut = false;
    let mut buf = vec![0u8; 65_536];
    let mut next_report = t0;
    let write_report = |stats: &[DirStats; 2], parts: &[PartitionRecord], n: usize| {
        if let Some(p) = &a.report {
            let r = Report {
                listen: a.listen.to_string(),
                forward: a.forward.to_string(),
                impairment: a.impair,
                up: stats[0],
                down: stats[1],
                partitions: parts,
                clients: n,
                elapsed_s: haptop_runtime::now_ns().saturating_sub(t0) as f64 * 1e-9,
            };
            let tmp = p.with_extension("tmp");
            let text = serde_json::to_string_pretty(&r).unwrap_or_default() + "\n";
            if std::fs::write(&tmp, text)
                .and_then(|_| std::fs::rename(&tmp, p))
                .is_err()
            {
                eprintln!("haptop netem: warning: cannot write {}", p.display());
            }
        }
    };
    while !STOP.load(Ordering::SeqCst) {
        let now = haptop_runtime::now_ns();
        match SIG.swap(0, Ordering::SeqCst) {
            1 => signalled_cut = true,
            2 => signalled_cut = false,
            _ => {}
        }
        let cut = signalled_cut || windows.iter().any(|&(s, e)| now >= s && now < e);
        if cut != was_cut {
            if cut {
                partitions.push(PartitionRecord {
                    start_ns: now,
                    end_ns: 0,
                });
            } else if let Some(p) = partitions.last_mut() {
                p.end_ns = now;
            }
            was_cut = cut;
            write_report(&stats, &partitions, clients.len());
        }
        // Send what is due.
        while queue.peek().is_some_and(|p| p.0.due_ns <= now) {
            let Some(Reverse(p)) = queue.pop() else { break };
            let sent = if p.up {
                clients[p.client].sock.send(&p.data)
            } else {
                listen.send_to(&p.data, clients[p.client].addr)
            };
            if sent.is_ok() {
                stats[usize::from(!p.up)].forwarded += 1;
            }
        }
        // Wait for input or the next due datagram.
        let mut fds: Vec<libc::pollfd> = std::iter::once(listen.as_raw_fd())
            .chain(clients.iter().map(|c| c.sock.as_raw_fd()))
            .map(|fd| libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            })
            .collect();
        let wait_ns = queue
            .peek()
            .map(|p| p.0.due_ns.saturating_sub(now))
            .unwrap_or(100_000_000)
            .min(100_000_000);
        // Nanosecond timeout (ppoll): a datagram leaves at its due time,
        // not up to a millisecond later.
        let ts = libc::timespec {
            tv_sec: (wait_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (wait_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: fds is a valid array of pollfd of the given length; ts
        // outlives the call; no signal mask is changed (null).
        let n = unsafe {
            libc::ppoll(
                fds.as_mut_ptr(),
                fds.len() as libc::nfds_t,
                &ts,
                std::ptr::null(),
            )
        };
        if n <= 0 {
            if now >= next_report {
                write_report(&stats, &partitions, clients.len());
                next_report = now + 1_000_000_000;
            }
            continue;
        }
        let now = haptop_runtime::now_ns();
        for (k, fd) in fds.iter().enumerate() {
            if fd.revents & libc::POLLIN == 0 {
                continue;
            }
            loop {
                // k == 0: from a client (up); else from the server on client k-1's socket.
                let (len, client, up) = if k == 0 {
                    match listen.recv_from(&mut buf) {
                        Ok((len, from)) => {
                            let i = match clients.iter().position(|c| c.addr == from) {
                                Some(i) => i,
                                None => {
                                    // a new slot, else the longest-silent
                                    // one if it is idle, else dropped
                                    let slot = if clients.len() < MAX_CLIENTS {
                                        None
                                    } else {
                                        match (0..clients.len())
                                            .min_by_key(|&i| clients[i].heard_ns)
                                        {
                                            Some(i)
                                                if now.saturating_sub(clients[i].heard_ns)
                                                    >= idle_ns =>
                                            {
                                                Some(i)
                                            }
                                            _ => continue,
                                        }
                                    };
                                    let sock = UdpSocket::bind(bind_any)?;
                                    sock.connect(a.forward)
                                        .with_context(|| format!("connecting {}", a.forward))?;
                                    sock.set_nonblocking(true)?;
                                    let c = Client {
                                        addr: from,
                                        sock,
                                        heard_ns: now,
                                    };
                                    match slot {
                                        Some(i) => {
                                            clients[i] = c;
                                            i
                                        }
                                        None => {
                                            clients.push(c);
                                            clients.len() - 1
                                        }
                                    }
                                }
                            };
                            clients[i].heard_ns = now;
                            (len, i, true)
                        }
                        Err(_) => break,
                    }
                } else {
                    match clients[k - 1].sock.recv(&mut buf) {
                        Ok(len) => {
                            clients[k - 1].heard_ns = now;
                            (len, k - 1, false)
                        }
                        Err(_) => break,
                    }
                };
                let d = usize::from(!up);
                stats[d].received += 1;
                stats[d].received_bytes += len as u64;
                stats[d].max_datagram_bytes = stats[d].max_datagram_bytes.max(len as u64);
                if cut {
                    stats[d].partitioned += 1;
                    continue;
                }
                if chains[d].lose(rng.unit()) {
                    stats[d].lost += 1;
                    continue;
                }
                let j = a.impair.jitter_ms * (2.0 * rng.unit() - 1.0);
                let delay_ns = ((a.impair.delay_ms + j).max(0.0) * 1e6) as u64;
                if queue.len() >= MAX_QUEUED {
                    stats[d].lost += 1;
                    continue;
                }
                order += 1;
                let mut due_ns = now + delay_ns;
                if !a.impair.reorder {
                    due_ns = due_ns.max(last_due[d]);
                    last_due[d] = due_ns;
                }
                queue.push(Reverse(Pending {
                    due_ns,
                    order,
                    client,
                    up,
                    data: buf[..len].to_vec(),
                }));
            }
        }
        if now >= next_report {
            write_report(&stats, &partitions, clients.len());
            next_report = now + 1_000_000_000;
        }
    }
    if let Some(p) = partitions.last_mut().filter(|p| p.end_ns == 0) {
        p.end_ns = haptop_runtime::now_ns();
    }
    write_report(&stats, &partitions, clients.len());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loss_of(mut c: LossChain, n: usize, seed: u64) -> (f64, f64) {
        let mut rng = Rng(seed);
        let (mut lost, mut bursts, mut in_burst) = (0usize, 0usize, false);
        for _ in 0..n {
            let l = c.lose(rng.unit());
            if l {
                lost += 1;
                if !in_burst {
                    bursts += 1;
                }
            }
            in_burst = l;
        }
        (lost as f64 / n as f64, lost as f64 / bursts.max(1) as f64)
    }

    #[test]
    fn independent_loss_has_the_asked_rate_and_short_bursts() {
        let (p, burst) = loss_of(LossChain::new(0.1, 1.0), 200_000, 7);
        assert!((p - 0.1).abs() < 0.005, "{p}");
        // geometric bursts with continuation 0.1: mean 1/(1-0.1) = 1.11
        assert!((burst - 1.0 / 0.9).abs() < 0.05, "{burst}");
    }

    #[test]
    fn bursty_loss_keeps_the_average_and_makes_long_bursts() {
        let (p, burst) = loss_of(LossChain::new(0.1, 5.0), 400_000, 9);
        assert!((p - 0.1).abs() < 0.01, "{p}");
        assert!((burst - 5.0).abs() < 0.4, "{burst}");
    }

    #[test]
    fn no_loss_and_total_loss_are_exact() {
        assert_eq!(loss_of(LossChain::new(0.0, 3.0), 10_000, 3).0, 0.0);
        assert_eq!(loss_of(LossChain::new(1.0, 1.0), 10_000, 3).0, 1.0);
        assert_eq!(loss_of(LossChain::new(1.0, 4.0), 10_000, 3).0, 1.0);
    }

    #[test]
    fn impairment_strings_parse_and_bad_ones_say_why() {
        let i = Impairment::parse("loss=0.1, delay_ms=20,jitter_ms=10").unwrap();
        assert_eq!(
            (i.loss, i.delay_ms, i.jitter_ms, i.burst_len),
            (0.1, 20.0, 10.0, 1.0)
        );
        for (bad, why) in [
            ("loss=2", "outside [0, 1]"),
            ("delay=3", "unknown impairment"),
            ("loss", "KEY=VALUE"),
            ("jitter_ms=x", "not a number"),
            ("burst_len=0.5", "≥ 1"),
            ("delay_ms=-1", "outside [0, 10000]"),
        ] {
            let e = format!("{:#}", Impairment::parse(bad).unwrap_err());
            assert!(e.contains(why), "{bad}: {e}");
        }
        assert_eq!(parse_window("2.5+1").unwrap(), (2.5, 1.0));
        assert!(parse_window("1").is_err());
        assert!(parse_window("-1+2").is_err());
        assert!(parse_window("1+0").is_err());
    }
}
