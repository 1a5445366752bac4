//! The MCAP side of the recorder: files, chunks, rotation, counts.
//!
//! - Chunks are buffered in memory and written whole (`disable_seeking`),
//!   straight to the file (no user-space buffer), so the file on disk is
//!   always a sequence of complete chunks plus their message indexes: a
//!   crash (SIGKILL, panic, power cut after the kernel wrote back) loses
//!   at most the open chunk. A chunk closes when it holds `chunk_kib` of
//!   (uncompressed) messages or has been open `chunk_ms`, whichever comes
//!   first.
//! - Every closed chunk updates `recording.json` (written to a temporary
//!   file and renamed): which files exist and how many messages of each
//!   channel are durably on disk.
//! - A file is closed (summary, footer) and the next one opened when it
//!   reaches `rotate_mib` (checked at chunk boundaries: a file exceeds the
//!   limit by at most one chunk) or has been open `rotate_s`.
//! - Every file is self-contained: it repeats the schemas, channels,
//!   metadata and attachments.

use crate::schema;
use haptop_runtime::log::warn;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, WriteOptions, Writer};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Name of the recording's index file in the output directory.
pub const INDEX_FILE: &str = "recording.json";

/// How the files are cut.
#[derive(Debug, Clone)]
pub struct SinkOptions {
    pub out_dir: PathBuf,
    /// Uncompressed chunk size that closes a chunk \[KiB\].
    pub chunk_kib: u64,
    /// Longest time a chunk stays open \[ms\].
    pub chunk_ms: u64,
    /// Rotate when a file reaches this size \[MiB\] (0 = never).
    pub rotate_mib: f64,
    /// Rotate when a file has been open this long \[s\] (0 = never).
    pub rotate_s: u64,
    /// zstd level (1 fast … 19 small).
    pub zstd_level: u32,
    /// Name/value pairs stored as the `haptop.recording` metadata record.
    pub metadata: BTreeMap<String, String>,
    /// Files attached to every MCAP file (name, media type, bytes).
    pub attachments: Vec<(String, String, Vec<u8>)>,
}

/// A `File` that counts the bytes written, so the sink sees when a chunk
/// reached the disk.
struct CountingFile {
    f: File,
    /// Shared with the sink (mcap's `Writer` gives no access to its sink).
    pos: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.f.write(buf)?;
        self.pos.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.f.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let p = self.f.seek(to)?;
        self.pos.store(p, Ordering::Relaxed);
        Ok(p)
    }
}

/// Per-channel counts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts {
    /// Messages written (accepted by the MCAP writer).
    pub messages: u64,
    /// Of those, in closed chunks (durable after a crash).
    pub durable: u64,
}

struct OpenFile {
    path: PathBuf,
    writer: Writer<CountingFile>,
    /// Bytes written to the file (kept by its `CountingFile`).
    pos: Arc<AtomicU64>,
    /// Channel id of each topic index.
    channel_ids: Vec<u16>,
    opened_ns: u64,
    chunk_opened_ns: Option<u64>,
    /// Bytes on disk at the last check.
    disk_bytes: u64,
    /// Per topic index: messages in this file, and in its closed chunks.
    counts: Vec<Counts>,
    /// MCAP message sequence per channel.
    sequence: Vec<u32>,
}

/// One file of the recording, as listed in `recording.json`.
#[derive(Debug, Clone)]
pub struct FileEntry {
    pub path: PathBuf,
    pub counts: Vec<Counts>,
    /// Closed with summary and footer.
    pub complete: bool,
    pub error: Option<String>,
}

/// The recorder's MCAP output.
pub struct Sink {
    opts: SinkOptions,
    /// The recorded types, by topic index.
    topics: Vec<schema::TypeInfo>,
    file: Option<OpenFile>,
    files: Vec<FileEntry>,
    stem: String,
    next_index: u32,
    /// Totals per topic index.
    pub totals: Vec<Counts>,
    /// Sequence gaps per topic index (samples the recorder never saw).
    pub lost: Vec<u64>,
    /// Messages that could not be written (I/O errors) per topic index.
    pub write_errors: Vec<u64>,
    /// Messages dropped upstream because the writer fell behind.
    pub backlog_drops: Vec<u64>,
    /// Extra fields for recording.json (domain, status …).
    pub info: BTreeMap<String, Value>,
    /// When a failed file may be replaced by a new one \[ns\].
    retry_open_ns: u64,
    json_buf: String,
    started_utc: String,
}

/// UTC date-time `YYYYmmddTHHMMSSZ` of a Unix time \[s\].
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // civil_from_days (H. Hinnant)
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

fn unix_now() -> (u64, u64) {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    (d.as_secs(), d.as_nanos() as u64)
}

impl Sink {
    /// Creates the output directory and the first file.
    pub fn new(opts: SinkOptions) -> Result<Self, String> {
        std::fs::create_dir_all(&opts.out_dir)
            .map_err(|e| format!("cannot create {}: {e}", opts.out_dir.display()))?;
        let topics = schema::all_schemas();
        let n = topics.len();
        let (unix_s, _) = unix_now();
        let started_utc = utc_stamp(unix_s);
        let mut sink = Sink {
            stem: format!("haptop-{started_utc}"),
            opts,
            topics,
            file: None,
            files: Vec::new(),
            next_index: 0,
            totals: vec![Counts::default(); n],
            lost: vec![0; n],
            write_errors: vec![0; n],
            backlog_drops: vec![0; n],
            info: BTreeMap::new(),
            retry_open_ns: 0,
            json_buf: String::with_capacity(64 * 1024),
            started_utc,
        };
        sink.open_next(haptop_runtime::now_ns())?;
        Ok(sink)
    }

    /// Paths of the files so far.
    pub fn file_paths(&self) -> Vec<PathBuf> {
        self.files.iter().map(|f| f.path.clone()).collect()
    }

    /// The topic names, by index.
    pub fn topic_names(&self) -> Vec<&'static str> {
        self.topics.iter().map(|t| t.topic.name).collect()
    }

    fn open_next(&mut self, now_ns: u64) -> Result<(), String> {
        // never overwrite: a file of the same name (a recording restarted
        // within the same second into the same directory) takes the next index
        let (path, f) = loop {
            let path = self
                .opts
                .out_dir
                .join(format!("{}-{:04}.mcap", self.stem, self.next_index));
            self.next_index += 1;
            match File::options().write(true).create_new(true).open(&path) {
                Ok(f) => break (path, f),
                Err(e)
                    if e.kind() == std::io::ErrorKind::AlreadyExists
                        && self.next_index < 10_000 => {}
                Err(e) => return Err(format!("cannot create {}: {e}", path.display())),
            }
        };
        let opts = WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(self.opts.zstd_level)
            .compression_threads(0)
            .chunk_size(Some(self.opts.chunk_kib.max(1) * 1024))
            .disable_seeking(true)
            .profile("")
            .library(concat!(
                "haptop-recorder ",
                env!("CARGO_PKG_VERSION"),
                " / mcap-rs"
            ));
        let err = |e: mcap::McapError| format!("{}: {e}", path.display());
        let pos = Arc::new(AtomicU64::new(0));
        let mut writer = opts
            .create(CountingFile {
                f,
                pos: pos.clone(),
            })
            .map_err(err)?;
        let mut channel_ids = Vec::with_capacity(self.topics.len());
        for ty in &self.topics {
            let data = serde_json::to_vec(&ty.schema).unwrap_or_default();
            let sid = writer
                .add_schema(ty.schema_name, "jsonschema", &data)
                .map_err(err)?;
            let t = ty.topic;
            let meta: BTreeMap<String, String> = [
                ("iceoryx2_service".to_string(), t.name.to_string()),
                ("type_name".to_string(), ty.type_name.to_string()),
                ("history".to_string(), t.history.to_string()),
                ("subscriber_buffer".to_string(), t.buffer.to_string()),
                ("clock".to_string(), "CLOCK_MONOTONIC".to_string()),
            ]
            .into_iter()
            .collect();
            channel_ids.push(
                writer
                    .add_channel(sid, t.name, "json", &meta)
                    .map_err(err)?,
            );
        }
        let (_, unix_ns) = unix_now();
        let mut md = self.opts.metadata.clone();
        md.insert("file_index".into(), (self.next_index - 1).to_string());
        md.insert("started_utc".into(), self.started_utc.clone());
        md.insert(
            "realtime_minus_monotonic_ns".into(),
            (unix_ns as i128 - haptop_runtime::now_ns() as i128).to_string(),
        );
        md.insert(
            "encoding".into(),
            "json; non-finite floats are null, +/-inf listed in _inf".into(),
        );
        writer
            .write_metadata(&Metadata {
                name: "haptop.recording".into(),
                metadata: md,
            })
            .map_err(err)?;
        for (name, media, data) in &self.opts.attachments {
            writer
                .attach(&Attachment {
                    log_time: now_ns,
                    create_time: now_ns,
                    name: name.clone(),
                    media_type: media.clone(),
                    data: std::borrow::Cow::Borrowed(data),
                })
                .map_err(err)?;
        }
        // schemas, channels, metadata and attachments on disk before any message
        writer.flush().map_err(err)?;
        let n = self.topics.len();
        self.files.push(FileEntry {
            path: path.clone(),
            counts: vec![Counts::default(); n],
            complete: false,
            error: None,
        });
        self.file = Some(OpenFile {
            path,
            disk_bytes: pos.load(Ordering::Relaxed),
            pos,
            writer,
            channel_ids,
            opened_ns: now_ns,
            chunk_opened_ns: None,
            counts: vec![Counts::default(); n],
            sequence: vec![0; n],
        });
        self.write_index();
        Ok(())
    }

    /// Bytes of the open file on disk.
    fn refresh_disk_bytes(f: &mut OpenFile) -> bool {
        let pos = f.pos.load(Ordering::Relaxed);
        let changed = pos != f.disk_bytes;
        f.disk_bytes = pos;
        changed
    }

    /// Marks every message of the open file durable (its chunk closed).
    fn chunk_closed(&mut self, except_topic: Option<usize>) {
        let Some(f) = self.file.as_mut() else {
            return;
        };
        for (i, c) in f.counts.iter_mut().enumerate() {
            let pending_keep = u64::from(except_topic == Some(i));
            let newly = c.messages - pending_keep - c.durable;
            c.durable += newly;
            self.totals[i].durable += newly;
        }
        f.chunk_opened_ns = except_topic.map(|_| haptop_runtime::now_ns());
        let idx = self.files.len() - 1;
        self.files[idx].counts = f.counts.clone();
        self.write_index();
    }

    /// Writes one sample of topic `ti`.
    pub fn write(
        &mut self,
        ti: usize,
        log_time: u64,
        publish_time: u64,
        sample: &dyn crate::record::Encode,
    ) {
        if self.file.is_none() && !self.reopen(log_time) {
            self.write_errors[ti] += 1;
            return;
        }
        let mut buf = std::mem::take(&mut self.json_buf);
        buf.clear();
        sample.encode(&mut buf);
        let f = self.file.as_mut().expect("open file");
        let seq = f.sequence[ti].wrapping_add(1);
        let header = MessageHeader {
            channel_id: f.channel_ids[ti],
            sequence: seq,
            log_time,
            publish_time,
        };
        let res = f.writer.write_to_known_channel(&header, buf.as_bytes());
        self.json_buf = buf;
        match res {
            Ok(()) => {
                f.sequence[ti] = seq;
                f.counts[ti].messages += 1;
                self.totals[ti].messages += 1;
                let idx = self.files.len() - 1;
                self.files[idx].counts[ti].messages += 1;
                if f.chunk_opened_ns.is_none() {
                    f.chunk_opened_ns = Some(log_time);
                }
                if Self::refresh_disk_bytes(f) {
                    // the writer closed the previous chunk before this message
                    self.chunk_closed(Some(ti));
                    self.maybe_rotate(log_time);
                }
            }
            Err(e) => {
                self.write_errors[ti] += 1;
                let msg = format!("{}: write failed: {e}", f.path.display());
                self.fail(msg, log_time);
            }
        }
    }

    /// Closes a chunk that has been open too long; rotates by time. Call
    /// periodically.
    pub fn tick(&mut self, now_ns: u64) {
        if self.file.is_none() {
            self.reopen(now_ns);
            return;
        }
        let f = self.file.as_mut().expect("open file");
        let chunk_due = f
            .chunk_opened_ns
            .is_some_and(|t| now_ns.saturating_sub(t) >= self.opts.chunk_ms * 1_000_000);
        if chunk_due {
            match f.writer.flush() {
                Ok(()) => {
                    Self::refresh_disk_bytes(f);
                    self.chunk_closed(None);
                }
                Err(e) => {
                    let msg = format!("{}: flush failed: {e}", f.path.display());
                    self.fail(msg, now_ns);
                    return;
                }
            }
        }
        self.maybe_rotate(now_ns);
    }

    fn maybe_rotate(&mut self, now_ns: u64) {
        let Some(f) = self.file.as_ref() else {
            return;
        };
        let by_size = self.opts.rotate_mib > 0.0
            && f.disk_bytes as f64 >= self.opts.rotate_mib * 1024.0 * 1024.0;
        let by_time = self.opts.rotate_s > 0
            && now_ns.saturating_sub(f.opened_ns) >= self.opts.rotate_s * 1_000_000_000;
        if by_size || by_time {
            self.close_file();
            if let Err(e) = self.open_next(now_ns) {
                self.fail(e, now_ns);
            }
        }
    }

    /// A write error: the file is closed as well as it can be, a new one
    /// is tried in 1 s.
    fn fail(&mut self, msg: String, now_ns: u64) {
        warn!("haptop-recorder: {msg}");
        if let Some(mut f) = self.file.take() {
            let _ = f.writer.finish();
            let idx = self.files.len() - 1;
            self.files[idx].error = Some(msg);
            self.files[idx].counts = f.counts;
        }
        self.retry_open_ns = now_ns + 1_000_000_000;
        self.write_index();
    }

    fn reopen(&mut self, now_ns: u64) -> bool {
        if now_ns < self.retry_open_ns {
            return false;
        }
        match self.open_next(now_ns) {
            Ok(()) => true,
            Err(e) => {
                self.retry_open_ns = now_ns + 1_000_000_000;
                warn!("haptop-recorder: {e}; retrying in 1 s");
                false
            }
        }
    }

    /// Finishes the open file (summary, footer).
    fn close_file(&mut self) {
        let Some(mut f) = self.file.take() else {
            return;
        };
        let idx = self.files.len() - 1;
        match f.writer.finish() {
            Ok(_) => {
                for (i, c) in f.counts.iter_mut().enumerate() {
                    self.totals[i].durable += c.messages - c.durable;
                    c.durable = c.messages;
                }
                self.files[idx].complete = true;
            }
            Err(e) => {
                let msg = format!("{}: finishing failed: {e}", f.path.display());
                warn!("haptop-recorder: {msg}");
                self.files[idx].error = Some(msg);
            }
        }
        self.files[idx].counts = f.counts;
        self.write_index();
    }

    /// Finishes the recording: closes the file, writes `recording.json`
    /// with `status`.
    pub fn finish(&mut self, status: &str) {
        self.info.insert("status".into(), json!(status));
        self.close_file();
        self.write_index();
    }

    /// The content of `recording.json`.
    pub fn index_json(&self) -> Value {
        let names = self.topic_names();
        let counts = |c: &[Counts]| -> Value {
            names
                .iter()
                .zip(c)
                .map(|(n, c)| (n.to_string(), json!(c.messages)))
                .collect::<serde_json::Map<_, _>>()
                .into()
        };
        let channels: serde_json::Map<String, Value> = self
            .topics
            .iter()
            .enumerate()
            .map(|(i, ty)| {
                (
                    ty.topic.name.to_string(),
                    json!({
                        "schema": ty.schema_name,
                        "type_name": ty.type_name,
                        "messages": self.totals[i].messages,
                        "durable_messages": self.totals[i].durable,
                        "lost_seq_gaps": self.lost[i],
                        "write_errors": self.write_errors[i],
                        "backlog_drops": self.backlog_drops[i],
                    }),
                )
            })
            .collect();
        let files: Vec<Value> = self
            .files
            .iter()
            .map(|f| {
                json!({
                    "path": f.path.file_name().map(|n| n.to_string_lossy().into_owned()),
                    "complete": f.complete,
                    "error": f.error,
                    "messages": counts(&f.counts),
                    "durable_messages": names.iter().zip(&f.counts)
                        .map(|(n, c)| (n.to_string(), json!(c.durable)))
                        .collect::<serde_json::Map<_, _>>(),
                })
            })
            .collect();
        let mut v = json!({
            "format": "mcap",
            "message_encoding": "json",
            "schema_encoding": "jsonschema",
            "started_utc": self.started_utc,
            "total_messages": self.totals.iter().map(|c| c.messages).sum::<u64>(),
            "channels": channels,
            "files": files,
        });
        for (k, x) in &self.info {
            v[k] = x.clone();
        }
        v
    }

    /// Writes `recording.json` atomically (temporary file + rename).
    fn write_index(&self) {
        let path = self.opts.out_dir.join(INDEX_FILE);
        let tmp = self.opts.out_dir.join(format!(".{INDEX_FILE}.tmp"));
        let text = serde_json::to_string_pretty(&self.index_json()).unwrap_or_default() + "\n";
        if std::fs::write(&tmp, text).is_ok() {
            let _ = std::fs::rename(&tmp, &path);
        }
    }

    /// Sets a field of `recording.json` and rewrites it.
    pub fn set_info(&mut self, key: &str, value: Value) {
        self.info.insert(key.into(), value);
        self.write_index();
    }

    /// The output directory.
    pub fn out_dir(&self) -> &Path {
        &self.opts.out_dir
    }
}
