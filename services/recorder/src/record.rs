//! The recording process: one thread polls every topic, another encodes
//! and writes.
//!
//! - The poll thread owns the iceoryx2 node and one [`Sub`] per topic. Every
//!   `1 / poll_hz` (absolute deadlines) it drains every subscriber with
//!   [`Sub::poll_each`], stamps each sample with its receive time and hands a
//!   copy to the writer through a bounded queue. It never touches the disk,
//!   so a slow disk or a compression burst does not delay the polling.
//! - The writer thread encodes JSON and writes the MCAP files ([`Sink`]).
//!   If it falls so far behind that the queue is full, new samples are
//!   dropped and counted (`backlog_drops`): the poll thread never blocks.
//! - Lost samples are detected from each publisher's `seq` (+1 per sample):
//!   a gap counts as `lost_seq_gaps` (the subscriber buffer overflowed
//!   between two polls, or the publisher failed to deliver).
//! - A topic that cannot be opened (another type version or QoS in the
//!   domain) is reported and retried every second; the others record.
//! - SIGTERM / SIGINT: a last drain, the file is finished (summary,
//!   footer), `recording.json` gets status `finished`, the counts are
//!   printed.

use crate::schema::JsonRecord;
use crate::sink::{Sink, SinkOptions};
use haptop_runtime::log::{info, warn};
use haptop_runtime::{now_ns, shutdown, IpcNode, Sub};
use ipc_types::*;
use serde_json::json;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;

/// How much nicer the writer thread is than the poll thread.
pub const WRITER_NICE: i32 = 10;

/// A sample that can be written as JSON.
pub trait Encode: Send {
    fn encode(&self, out: &mut String);
}

impl<T: JsonRecord> Encode for T {
    fn encode(&self, out: &mut String) {
        self.encode_json(out)
    }
}

/// One received sample on its way to the writer.
pub struct Msg {
    /// Index into `ALL_TOPICS`.
    pub topic: usize,
    /// Receive time, CLOCK_MONOTONIC \[ns\] (MCAP log_time).
    pub log_time: u64,
    /// The sample's `t_ns` (MCAP publish_time).
    pub publish_time: u64,
    pub seq: u64,
    pub publisher_key: u64,
    pub sample: Box<dyn Encode>,
}

/// What the recorder does.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// iceoryx2 domain prefix.
    pub domain: String,
    pub sink: SinkOptions,
    /// Poll rate of every topic \[Hz\].
    pub poll_hz: u32,
    /// Stop after this long \[s\] (0 = until SIGTERM/SIGINT).
    pub duration_s: f64,
    /// Queue between the poll and the writer thread \[messages\].
    pub queue_len: usize,
    pub quiet: bool,
}

/// Per-topic result of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelReport {
    pub topic: &'static str,
    pub messages: u64,
    pub lost_seq_gaps: u64,
    pub backlog_drops: u64,
    pub write_errors: u64,
}

/// What a recording produced.
#[derive(Debug, Clone)]
pub struct RecordReport {
    pub channels: Vec<ChannelReport>,
    pub files: Vec<PathBuf>,
    pub index: PathBuf,
}

trait TopicPoller {
    /// Opens the subscriber if it is not open (retried every second).
    fn ensure_open(&mut self, node: &IpcNode, now: u64, quiet: bool);
    /// Drains the subscriber into `out`. Returns the number of samples.
    fn poll(&mut self, index: usize, out: &mut dyn FnMut(Msg)) -> usize;
    fn is_open(&self) -> bool;
}

struct Poller<T: JsonRecord> {
    sub: Option<Sub<T>>,
    next_try_ns: u64,
    reported: bool,
}

impl<T: JsonRecord> TopicPoller for Poller<T> {
    fn ensure_open(&mut self, node: &IpcNode, now: u64, quiet: bool) {
        if self.sub.is_some() || now < self.next_try_ns {
            return;
        }
        match Sub::<T>::new(node) {
            Ok(s) => {
                if self.reported && !quiet {
                    info!("haptop-recorder: {}: subscribed", T::TOPIC.name);
                }
                self.sub = Some(s);
            }
            Err(e) => {
                if !self.reported {
                    warn!("haptop-recorder: {e}; not recorded, retrying every second");
                    self.reported = true;
                }
                self.next_try_ns = now + 1_000_000_000;
            }
        }
    }
    fn poll(&mut self, index: usize, out: &mut dyn FnMut(Msg)) -> usize {
        let Some(sub) = self.sub.as_mut() else {
            return 0;
        };
        sub.poll_each(|s| {
            out(Msg {
                topic: index,
                log_time: now_ns(),
                publish_time: s.t_ns(),
                seq: s.seq(),
                publisher_key: s.publisher_key(),
                sample: Box::new(*s),
            })
        })
        .unwrap_or(0)
    }
    fn is_open(&self) -> bool {
        self.sub.is_some()
    }
}

fn pollers() -> Vec<Box<dyn TopicPoller>> {
    macro_rules! make {
        ($($t:ident),*) => {
            vec![$(Box::new(Poller::<$t> { sub: None, next_try_ns: 0, reported: false }) as Box<dyn TopicPoller>),*]
        };
    }
    ipc_types::for_each_sample_type!(make)
}

/// Sequence-gap accounting per (topic, publisher).
#[derive(Default)]
struct Gaps {
    last: HashMap<(usize, u64), u64>,
}

impl Gaps {
    /// Returns the number of samples missing before this one.
    fn see(&mut self, topic: usize, key: u64, seq: u64) -> u64 {
        let prev = self.last.insert((topic, key), seq);
        match prev {
            // a restarted publisher starts again at 1 (or continues)
            Some(p) if seq > p + 1 => seq - p - 1,
            _ => 0,
        }
    }
}

/// Lowers the calling thread's scheduling priority by `nice` (Linux nice
/// values are per thread): the writer yields the CPU to the poll thread.
fn nice_this_thread(nice: i32) {
    // SAFETY: gettid has no preconditions; setpriority on our own thread id.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let cur = libc::getpriority(libc::PRIO_PROCESS, tid);
        libc::setpriority(libc::PRIO_PROCESS, tid, (cur + nice).min(19));
    }
}

fn writer_loop(mut sink: Sink, rx: Receiver<Msg>, drops: Arc<Vec<AtomicU64>>) -> Sink {
    nice_this_thread(WRITER_NICE);
    let mut gaps = Gaps::default();
    let mut last_tick = now_ns();
    loop {
        match rx.recv_timeout(std::time::Duration::from_millis(20)) {
            Ok(m) => {
                sink.lost[m.topic] += gaps.see(m.topic, m.publisher_key, m.seq);
                sink.write(m.topic, m.log_time, m.publish_time, m.sample.as_ref());
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        let now = now_ns();
        if now.saturating_sub(last_tick) >= 20_000_000 {
            last_tick = now;
            for (d, a) in sink.backlog_drops.iter_mut().zip(drops.iter()) {
                *d = a.load(Ordering::Relaxed);
            }
            sink.tick(now);
        }
    }
    for (d, a) in sink.backlog_drops.iter_mut().zip(drops.iter()) {
        *d = a.load(Ordering::Relaxed);
    }
    sink
}

/// Records until SIGTERM/SIGINT (or `duration_s`). Installs the runtime's
/// signal handler: call it from the process's main thread.
pub fn run(opts: &RecordOptions) -> Result<RecordReport, String> {
    shutdown::install()?;
    let node = haptop_runtime::open_node("recorder", &opts.domain).map_err(|e| e.to_string())?;
    let mut sink = Sink::new(opts.sink.clone())?;
    sink.info.insert("domain".into(), json!(opts.domain));
    sink.info.insert("status".into(), json!("recording"));
    sink.info.insert("pid".into(), json!(std::process::id()));
    sink.info.insert("poll_hz".into(), json!(opts.poll_hz));
    let mut pollers = pollers();
    let t0 = now_ns();
    for p in pollers.iter_mut() {
        p.ensure_open(&node, t0, opts.quiet);
    }
    let n_open = pollers.iter().filter(|p| p.is_open()).count();
    sink.set_info("subscribed_topics", json!(n_open));
    let index = sink.out_dir().join(crate::sink::INDEX_FILE);
    if !opts.quiet {
        info!(
            "haptop-recorder: domain {:?}: {n_open}/{} topics subscribed, polling at {} Hz; writing {}",
            opts.domain,
            pollers.len(),
            opts.poll_hz,
            sink.out_dir().display()
        );
        // what the QoS allows: a topic loses samples when two polls are
        // further apart than its subscriber buffer lasts at its rate
        for t in ALL_TOPICS {
            info!(
                "haptop-recorder:   {:<38} subscriber buffer {:>2}: lossless at 1 kHz while polls are < {:>2} ms apart",
                t.name, t.buffer, t.buffer
            );
        }
    }

    let drops: Arc<Vec<AtomicU64>> =
        Arc::new((0..pollers.len()).map(|_| AtomicU64::new(0)).collect());
    let (tx, rx): (SyncSender<Msg>, Receiver<Msg>) = mpsc::sync_channel(opts.queue_len.max(16));
    let wdrops = drops.clone();
    let writer = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || writer_loop(sink, rx, wdrops))
        .map_err(|e| format!("cannot start the writer thread: {e}"))?;

    let mut notifier = haptop_runtime::notify::Notifier::from_env("recorder", now_ns());
    let period_ns = 1_000_000_000 / opts.poll_hz.clamp(1, 100_000) as u64;
    let end_ns = if opts.duration_s > 0.0 {
        t0 + (opts.duration_s * 1e9) as u64
    } else {
        u64::MAX
    };
    let mut send = |m: Msg| {
        let topic = m.topic;
        if let Err(TrySendError::Full(_)) = tx.try_send(m) {
            drops[topic].fetch_add(1, Ordering::Relaxed);
        }
    };
    let mut next = now_ns();
    loop {
        let now = now_ns();
        for (i, p) in pollers.iter_mut().enumerate() {
            p.ensure_open(&node, now, opts.quiet);
            p.poll(i, &mut send);
        }
        notifier.tick(now);
        if shutdown::shutdown_requested() || now >= end_ns {
            break;
        }
        next += period_ns;
        let now = now_ns();
        if next <= now {
            next = now + period_ns;
        }
        haptop_runtime::periodic::sleep_until_ns(next);
    }
    // a last drain: whatever arrived up to the signal is recorded
    for (i, p) in pollers.iter_mut().enumerate() {
        p.poll(i, &mut send);
    }
    drop(tx);
    let mut sink = writer
        .join()
        .map_err(|_| "the writer thread panicked".to_string())?;
    let status = if shutdown::last_signal() != 0 {
        format!("finished (signal {})", shutdown::last_signal())
    } else {
        "finished".to_string()
    };
    sink.finish(&status);
    drop(pollers);
    drop(node);
    let names = sink.topic_names();
    let channels = names
        .iter()
        .enumerate()
        .map(|(i, n)| ChannelReport {
            topic: n,
            messages: sink.totals[i].messages,
            lost_seq_gaps: sink.lost[i],
            backlog_drops: sink.backlog_drops[i],
            write_errors: sink.write_errors[i],
        })
        .collect();
    Ok(RecordReport {
        channels,
        files: sink.file_paths(),
        index,
    })
}

impl RecordReport {
    /// The per-channel table printed at the end of a recording.
    pub fn table(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<40} {:>10} {:>10} {:>10} {:>10}",
            "channel", "messages", "lost", "dropped", "io-errors"
        );
        for c in &self.channels {
            let _ = writeln!(
                s,
                "{:<40} {:>10} {:>10} {:>10} {:>10}",
                c.topic, c.messages, c.lost_seq_gaps, c.backlog_drops, c.write_errors
            );
        }
        let total: u64 = self.channels.iter().map(|c| c.messages).sum();
        let _ = writeln!(s, "{:<40} {:>10}", "total", total);
        for f in &self.files {
            let _ = writeln!(s, "file {}", f.display());
        }
        let _ = writeln!(s, "index {}", self.index.display());
        let lost: Vec<&str> = self
            .channels
            .iter()
            .filter(|c| c.lost_seq_gaps > 0)
            .map(|c| c.topic)
            .collect();
        if !lost.is_empty() {
            let _ = writeln!(
                s,
                "warning: samples lost between polls on {} (subscriber buffer too small for the \
                 recorder's poll jitter: see docs/recorder.md)",
                lost.join(", ")
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_gaps_are_counted_per_publisher_and_restarts_are_not_losses() {
        let mut g = Gaps::default();
        assert_eq!(g.see(0, 0, 1), 0);
        assert_eq!(g.see(0, 0, 2), 0);
        assert_eq!(g.see(0, 0, 5), 2);
        // restart: numbering begins again
        assert_eq!(g.see(0, 0, 1), 0);
        // another publisher of the same topic has its own numbering
        assert_eq!(g.see(0, 7, 40), 0);
        assert_eq!(g.see(0, 7, 41), 0);
        assert_eq!(g.see(0, 0, 2), 0);
        assert_eq!(g.see(1, 0, 10), 0);
    }

    #[test]
    fn utc_stamps() {
        assert_eq!(crate::sink::utc_stamp(0), "19700101T000000Z");
        assert_eq!(crate::sink::utc_stamp(951_782_400), "20000229T000000Z");
        assert_eq!(crate::sink::utc_stamp(1_798_761_599), "20261231T235959Z");
    }
}
