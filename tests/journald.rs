//! Logs under systemd go to journald as native entries, not as text on
//! stderr (issue 7, "Logs use tracing: to journald under systemd").
//!
//! A service binary is started the way systemd starts a unit whose stderr
//! is the journal: `JOURNAL_STREAM=<dev>:<inode>` of its stderr. Its events
//! must arrive on the journal's native socket with the level as `PRIORITY`,
//! the process as `SYSLOG_IDENTIFIER` and the event's fields as journal
//! fields, and must not be written to stderr as well. Started without a
//! matching `JOURNAL_STREAM`, the same binary logs text lines to stderr.
//!
//! On a host without journald (CI containers) the test binds the journal
//! socket itself and reads the datagrams; on a host with journald it reads
//! the entries back with `journalctl`.

use haptop_e2e::{bin_dir, wait_timeout};
use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// journald's native protocol socket (what `tracing-journald` writes to).
const JOURNAL_SOCKET: &str = "/run/systemd/journal/socket";

type Entry = BTreeMap<String, String>;

/// One datagram of the native protocol: `KEY=value\n` fields, or
/// `KEY\n<u64 LE length><value>\n` for values with a newline.
fn parse_entry(mut b: &[u8]) -> Entry {
    let mut e = Entry::new();
    while !b.is_empty() {
        let nl = b.iter().position(|&c| c == b'\n').unwrap_or(b.len());
        let line = &b[..nl];
        if let Some(eq) = line.iter().position(|&c| c == b'=') {
            e.insert(
                String::from_utf8_lossy(&line[..eq]).into_owned(),
                String::from_utf8_lossy(&line[eq + 1..]).into_owned(),
            );
            b = &b[(nl + 1).min(b.len())..];
        } else {
            let key = String::from_utf8_lossy(line).into_owned();
            let rest = &b[(nl + 1).min(b.len())..];
            assert!(rest.len() >= 8, "truncated binary field {key}");
            let n = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            let v = &rest[8..8 + n];
            e.insert(key, String::from_utf8_lossy(v).into_owned());
            b = &rest[(8 + n + 1).min(rest.len())..];
        }
    }
    e
}

/// `haptop-avoidance` on a unique domain with `HAPTOP_NO_RT=1` (its first
/// event is the warning that SCHED_FIFO is skipped, its second the `info`
/// "started"), stderr into `stderr_file`, `JOURNAL_STREAM` as given.
fn start_avoidance(
    domain: &str,
    stderr_file: &Path,
    journal_stream: Option<String>,
) -> std::process::Child {
    let err = std::fs::File::create(stderr_file).unwrap();
    let mut cmd = Command::new(bin_dir().join("haptop-avoidance"));
    cmd.args(["--domain", domain])
        .env("HAPTOP_NO_RT", "1")
        .env_remove("HAPTOP_LOG")
        .env_remove("HAPTOP_LOG_TARGET")
        .stdout(Stdio::null())
        .stderr(err);
    match journal_stream {
        Some(s) => cmd.env("JOURNAL_STREAM", s),
        None => cmd.env_remove("JOURNAL_STREAM"),
    };
    cmd.spawn().expect("starting haptop-avoidance")
}

fn stop(mut child: std::process::Child, domain: &str) {
    // SAFETY: kill(2) on the child this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let st = wait_timeout(&mut child, Duration::from_secs(10));
    if st.is_none() {
        let _ = child.kill();
        let _ = child.wait();
    }
    let _ = haptop_runtime::remove_all_resources(domain);
    assert!(
        st.is_some_and(|s| s.success()),
        "no clean exit on SIGTERM: {st:?}"
    );
}

fn stream_of(p: &Path) -> String {
    let m = std::fs::metadata(p).unwrap();
    format!("{}:{}", m.dev(), m.ino())
}

/// The journal entries of `pid` from our own socket until `done` holds.
fn collect_own(
    sock: &UnixDatagram,
    timeout: Duration,
    done: impl Fn(&[Entry]) -> bool,
) -> Vec<Entry> {
    let t0 = Instant::now();
    let mut got = Vec::new();
    let mut buf = vec![0u8; 64 * 1024];
    while t0.elapsed() < timeout && !done(&got) {
        // (tracing-journald probes the socket with an empty datagram)
        if let Ok(n @ 1..) = sock.recv(&mut buf) {
            got.push(parse_entry(&buf[..n]));
        }
    }
    got
}

/// The entries of `pid` read back from a running journald.
fn collect_journalctl(pid: u32, timeout: Duration, done: impl Fn(&[Entry]) -> bool) -> Vec<Entry> {
    let t0 = Instant::now();
    loop {
        let out = Command::new("journalctl")
            .args(["-o", "json", "--no-pager", &format!("_PID={pid}")])
            .output()
            .expect("journalctl");
        let got: Vec<Entry> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .map(|v| {
                v.as_object()
                    .unwrap()
                    .iter()
                    .map(|(k, v)| (k.clone(), v.as_str().unwrap_or_default().to_string()))
                    .collect()
            })
            .collect();
        if done(&got) || t0.elapsed() > timeout {
            return got;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Both events of [`start_avoidance`] are in.
fn has_both(es: &[Entry]) -> bool {
    let has = |p: &dyn Fn(&str) -> bool| {
        es.iter()
            .any(|e| e.get("MESSAGE").is_some_and(|m| p(m.as_str())))
    };
    has(&|m| m.ends_with(": started")) && has(&|m| m.contains("HAPTOP_NO_RT=1"))
}

#[test]
fn under_systemd_events_are_native_journal_entries_with_priority_and_fields() {
    let tag = std::process::id();
    let domain = format!("htjournal_{tag}_");
    let dir = std::env::temp_dir().join(format!("haptop-journald-{tag}"));
    std::fs::create_dir_all(&dir).unwrap();
    let stderr_file = dir.join("stderr");

    // Our own journal socket where no journald runs.
    let own = if Path::new(JOURNAL_SOCKET).exists() {
        None
    } else {
        std::fs::create_dir_all(Path::new(JOURNAL_SOCKET).parent().unwrap()).unwrap();
        let s = UnixDatagram::bind(JOURNAL_SOCKET)
            .unwrap_or_else(|e| panic!("binding {JOURNAL_SOCKET} (the test needs root): {e}"));
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        Some(s)
    };
    // systemd's contract: JOURNAL_STREAM is the device:inode of the stderr
    // it connected to the journal. The file exists before the child opens it.
    std::fs::File::create(&stderr_file).unwrap();
    let stream = stream_of(&stderr_file);
    let child = start_avoidance(&domain, &stderr_file, Some(stream));
    let pid = child.id();
    let timeout = Duration::from_secs(20);
    let entries = match &own {
        Some(s) => collect_own(s, timeout, has_both),
        None => collect_journalctl(pid, timeout, has_both),
    };
    stop(child, &domain);
    if own.is_some() {
        let _ = std::fs::remove_file(JOURNAL_SOCKET);
    }
    let stderr = std::fs::read_to_string(&stderr_file).unwrap_or_default();
    let _ = std::fs::remove_dir_all(&dir);

    let warn = entries
        .iter()
        .find(|e| {
            e.get("MESSAGE")
                .is_some_and(|m| m.contains("HAPTOP_NO_RT=1"))
        })
        .unwrap_or_else(|| {
            panic!("no HAPTOP_NO_RT warning in the journal: {entries:#?}\nstderr: {stderr}")
        });
    assert_eq!(
        warn.get("PRIORITY").map(String::as_str),
        Some("4"),
        "{warn:?}"
    );
    assert_eq!(
        warn.get("SYSLOG_IDENTIFIER").map(String::as_str),
        Some("haptop-avoidance"),
        "{warn:?}"
    );
    let started = entries
        .iter()
        .find(|e| e.get("MESSAGE").is_some_and(|m| m.ends_with(": started")))
        .unwrap_or_else(|| panic!("no 'started' entry: {entries:#?}"));
    // tracing-journald maps INFO to 5 (notice), DEBUG to 6, TRACE to 7.
    assert_eq!(
        started.get("PRIORITY").map(String::as_str),
        Some("5"),
        "{started:?}"
    );
    assert_eq!(
        started.get("SERVICE").map(String::as_str),
        Some("avoidance"),
        "{started:?}"
    );
    assert_eq!(started.get("DOMAIN"), Some(&domain), "{started:?}");
    // Once, in the journal: nothing as text on stderr, not even iceoryx2's
    // own log (routed through tracing).
    assert!(
        stderr.trim().is_empty(),
        "events written to stderr under the journal:\n{stderr}"
    );
}

#[test]
fn without_the_journal_stream_events_are_text_lines_on_stderr() {
    let tag = std::process::id();
    let domain = format!("htjournal_text_{tag}_");
    let dir = std::env::temp_dir().join(format!("haptop-journald-text-{tag}"));
    std::fs::create_dir_all(&dir).unwrap();
    let stderr_file = dir.join("stderr");
    // A JOURNAL_STREAM inherited from a parent whose stderr was the journal
    // does not name this stderr: the child keeps the terminal.
    let child = start_avoidance(&domain, &stderr_file, Some("1:1".into()));
    let t0 = Instant::now();
    let mut text = String::new();
    while t0.elapsed() < Duration::from_secs(20) {
        text = std::fs::read_to_string(&stderr_file).unwrap_or_default();
        if text.contains("started") {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    stop(child, &domain);
    let _ = std::fs::remove_dir_all(&dir);
    let warn = text
        .lines()
        .find(|l| l.contains("HAPTOP_NO_RT=1"))
        .unwrap_or_else(|| panic!("no warning line on stderr:\n{text}"));
    assert!(warn.contains("WARN"), "{warn}");
    let started = text
        .lines()
        .find(|l| l.contains("haptop-avoidance: started"))
        .unwrap_or_else(|| panic!("no started line on stderr:\n{text}"));
    assert!(
        started.contains("INFO") && started.contains("service=\"avoidance\""),
        "{started}"
    );
}
