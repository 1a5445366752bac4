//! The recorder end to end: a private iceoryx2 domain, every topic
//! published, the `haptop-recorder` binary recording it, and the official
//! Python `mcap` reader reading the files back.

mod common;

use common::*;
use ipc_types::ALL_TOPICS;
use serde_json::Value;
use std::collections::BTreeMap;

fn counts_of(v: &Value) -> BTreeMap<String, u64> {
    v.as_object()
        .map(|o| {
            o.iter()
                .map(|(k, n)| (k.clone(), n.as_u64().unwrap_or(0)))
                .collect()
        })
        .unwrap_or_default()
}

fn sum_counts(entries: &[Value], key: &str) -> BTreeMap<String, u64> {
    let mut total = BTreeMap::new();
    for e in entries {
        for (k, n) in counts_of(&e[key]) {
            *total.entry(k).or_insert(0) += n;
        }
    }
    total
}

fn recorder_counts(index: &Value) -> BTreeMap<String, u64> {
    index["channels"]
        .as_object()
        .expect("channels")
        .iter()
        .map(|(k, c)| (k.clone(), c["messages"].as_u64().unwrap()))
        .collect()
}

/// (a) Every channel, exactly the count the recorder reported and the
/// test published, read by the official Python reader; bad values (NaN,
/// ±∞) recorded as null (+ `_inf`).
#[test]
fn python_reads_every_channel_with_the_recorded_and_published_counts() {
    require_python_mcap();
    // The recorder is not real-time: a host freeze longer than the 40 ms its
    // 2-sample buffers cover loses samples, which it reports (lost_seq_gaps,
    // checked equal to the loss below). The exact counts need a lossless
    // recording: up to 3 attempts.
    let mut attempt = 0;
    let (d, tmp, out, published, stdout, index) = loop {
        attempt += 1;
        let d = Domain::new(&format!("all{attempt}"));
        let tmp = TempDir::new(&format!("all{attempt}"));
        let out = tmp.path().join("rec");
        let rec = Recorder::start(&d.prefix, &out, &["--quiet"]);
        let mut w = World::new(&d.prefix);
        // 100 rounds of every topic, 20 ms apart (each topic's 2-sample
        // subscriber buffer then covers 40 ms of recorder scheduling delay)
        publish_rounds(&mut w, 0, 100, 20);
        std::thread::sleep(std::time::Duration::from_millis(200));
        let published: BTreeMap<String, u64> = w
            .published()
            .into_iter()
            .map(|(k, n)| (k.to_string(), n))
            .collect();
        let (ok, stdout) = rec.stop();
        assert!(ok, "the recorder failed on SIGTERM:\n{stdout}");
        let index = Recorder::index_at(&out);
        assert!(
            index["status"]
                .as_str()
                .unwrap_or("")
                .starts_with("finished"),
            "{index}"
        );
        let mut lost = 0;
        for (topic, c) in index["channels"].as_object().unwrap() {
            let n = c["lost_seq_gaps"].as_u64().unwrap();
            // what it lost is exactly what it did not record
            assert_eq!(
                c["messages"].as_u64().unwrap() + n,
                published[topic.as_str()],
                "{topic}: {c}"
            );
            lost += n;
        }
        if lost == 0 || attempt == 3 {
            break (d, tmp, out, published, stdout, index);
        }
        eprintln!("attempt {attempt}: the host froze the recorder, {lost} samples lost and reported; again");
    };
    let _ = &tmp;
    let reported = recorder_counts(&index);
    for (topic, c) in index["channels"].as_object().unwrap() {
        assert_eq!(c["lost_seq_gaps"], 0, "{topic} lost samples: {c}");
        assert_eq!(c["backlog_drops"], 0, "{topic}: {c}");
        assert_eq!(c["write_errors"], 0, "{topic}: {c}");
        assert_eq!(c["durable_messages"], c["messages"], "{topic}: {c}");
    }
    let files = files_of(&out, &index);
    assert_eq!(files.len(), 1, "{index}");
    let py = python_read(&files, false);
    let e = &py[0];
    assert!(e["truncated"].is_null(), "{e}");
    assert_eq!(e["problems"], Value::Array(vec![]), "{e}");
    let seen = counts_of(&e["counts"]);
    let summary = counts_of(&e["summary_counts"]);
    println!("published {published:?}");
    println!("recorder  {reported:?}");
    println!("python    {seen:?}");
    assert_eq!(
        seen.len(),
        ipc_types::ALL_TOPICS.len(),
        "every channel read"
    );
    assert_eq!(seen, reported, "python reader vs recorder");
    assert_eq!(summary, reported, "MCAP summary vs recorder");
    assert_eq!(seen, published, "python reader vs published");
    assert!(seen.values().all(|&n| n == 100));
    // every channel and schema is declared in the summary
    assert_eq!(
        e["summary_channels"].as_array().unwrap().len(),
        ALL_TOPICS.len()
    );
    assert_eq!(
        e["summary_schemas"].as_array().unwrap().len(),
        ALL_TOPICS.len()
    );
    // NaN -> null and ±∞ -> null + _inf: 15 bad rounds (k % 7 == 3) with a
    // +∞ d_min and a -∞ thrust each
    assert_eq!(
        e["infs"],
        2 * (0..100).filter(|k| k % 7 == 3).count() as u64,
        "{e}"
    );
    assert!(e["nulls"].as_u64().unwrap() > 0);
    // the printed table carries the same counts
    assert!(stdout.contains("haptop/laser/scan"), "{stdout}");
    assert!(
        stdout.contains(&format!("{:<40} {:>10}", "total", 100 * ALL_TOPICS.len())),
        "{stdout}"
    );

    // and the Rust reader agrees, decoding every message
    let mut r = recorder::Recording::read(std::slice::from_ref(&out), |_| true).expect("read");
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    assert_eq!(r.counts(), reported);
    let v = r.samples::<ipc_types::VehicleState>();
    assert_eq!(v.len(), 100);
    assert!(v[3].sample.x_m[0].is_nan(), "NaN recorded as NaN");
    assert_eq!(v[4].sample.x_m[0], 0.04);
    let o = r.samples::<ipc_types::ObstacleVelocity>();
    assert_eq!(o[3].sample.d_min_m, f64::INFINITY);
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    assert_eq!(r.metadata.get("domain"), Some(&d.prefix));
}

/// (b) SIGKILL mid-stream: the non-seeking Python reader reads the file up
/// to its last complete chunk, with at least every sample the recorder
/// had reported durable (in a closed chunk) before it was killed.
#[test]
fn a_killed_recorder_leaves_a_file_readable_up_to_the_last_chunk() {
    require_python_mcap();
    let d = Domain::new("kill");
    let tmp = TempDir::new("kill");
    let out = tmp.path().join("rec");
    // small chunks: several close during the test
    let rec = Recorder::start(
        &d.prefix,
        &out,
        &["--quiet", "--chunk-kib", "64", "--chunk-ms", "300"],
    );
    let mut w = World::new(&d.prefix);
    publish_rounds(&mut w, 0, 60, 20);
    // wait for a checkpoint with durable messages
    let t0 = std::time::Instant::now();
    loop {
        let idx = rec.index().expect("index");
        let durable: u64 = idx["channels"]
            .as_object()
            .unwrap()
            .values()
            .map(|c| c["durable_messages"].as_u64().unwrap())
            .sum();
        if durable > 100 {
            break;
        }
        assert!(t0.elapsed().as_secs() < 20, "no chunk closed: {idx}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // more samples, part of them in a chunk that never closes
    publish_rounds(&mut w, 60, 10, 5);
    std::thread::sleep(std::time::Duration::from_millis(50));
    let index = rec.index().expect("index");
    rec.kill();
    let durable: BTreeMap<String, u64> = index["channels"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, c)| (k.clone(), c["durable_messages"].as_u64().unwrap()))
        .collect();
    let files = files_of(&out, &index);
    assert_eq!(files.len(), 1);
    let py = python_read(&files, true);
    let e = &py[0];
    assert_eq!(e["problems"], Value::Array(vec![]), "{e}");
    assert!(
        e["truncated"].as_str().is_some(),
        "the killed file has no footer, the reader must reach its cut end: {e}"
    );
    let seen = counts_of(&e["counts"]);
    println!("durable before the kill {durable:?}");
    println!("python (stream) read    {seen:?}");
    let published: BTreeMap<String, u64> = w
        .published()
        .into_iter()
        .map(|(k, n)| (k.to_string(), n))
        .collect();
    let mut total = 0;
    for (topic, &n) in &durable {
        let got = seen.get(topic).copied().unwrap_or(0);
        assert!(
            got >= n,
            "{topic}: read {got} < {n} durable before the kill"
        );
        assert!(got <= published[topic], "{topic}: read {got} > published");
        total += got;
    }
    assert!(total > 100, "{seen:?}");
    // the file is cut: not every published sample is in it
    assert!(total < published.values().sum::<u64>(), "{seen:?}");
    // the Rust reader reads the same and says the file is cut short
    let mut r = recorder::Recording::read(&files, |_| true).expect("read");
    assert_eq!(r.counts(), seen);
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(!r.samples::<ipc_types::LaserScan>().is_empty());
}

/// (c) Rotation by time and by size: several complete, self-contained
/// files whose counts add up to what was published.
#[test]
fn files_rotate_by_time_and_by_size_and_each_is_complete() {
    require_python_mcap();
    for (name, args, min_files) in [
        (
            "rot_s",
            vec!["--rotate-s", "1", "--chunk-ms", "200"],
            3usize,
        ),
        (
            "rot_mib",
            vec![
                "--rotate-mib",
                "0.1",
                "--chunk-kib",
                "32",
                "--rotate-s",
                "0",
            ],
            3,
        ),
    ] {
        let d = Domain::new(name);
        let tmp = TempDir::new(name);
        let out = tmp.path().join("rec");
        let mut a = vec!["--quiet"];
        a.extend(args.iter());
        let rec = Recorder::start(&d.prefix, &out, &a);
        let mut w = World::new(&d.prefix);
        publish_rounds(&mut w, 0, 160, 20); // 3.2 s
        std::thread::sleep(std::time::Duration::from_millis(200));
        let (ok, stdout) = rec.stop();
        assert!(ok, "{stdout}");
        let index = Recorder::index_at(&out);
        let files = files_of(&out, &index);
        assert!(
            files.len() >= min_files,
            "{name}: {} files: {index}",
            files.len()
        );
        for f in index["files"].as_array().unwrap() {
            assert_eq!(f["complete"], true, "{name}: {f}");
        }
        let py = python_read(&files, false);
        for e in &py {
            assert!(e["truncated"].is_null(), "{name}: {e}");
            assert_eq!(e["problems"], Value::Array(vec![]), "{e}");
            // self-contained: every schema and channel in every file
            assert_eq!(
                e["summary_channels"].as_array().unwrap().len(),
                ALL_TOPICS.len(),
                "{e}"
            );
            assert_eq!(e["counts"], e["summary_counts"], "{e}");
        }
        let seen = sum_counts(&py, "counts");
        let reported = recorder_counts(&index);
        let published: BTreeMap<String, u64> = w
            .published()
            .into_iter()
            .map(|(k, n)| (k.to_string(), n))
            .collect();
        println!("{name}: {} files; python {seen:?}", files.len());
        assert_eq!(seen, reported, "{name}");
        // every published sample is in a file or reported lost (a host
        // freeze longer than the subscriber buffers cover; not rotation's)
        for (topic, c) in index["channels"].as_object().unwrap() {
            assert_eq!(
                seen[topic.as_str()] + c["lost_seq_gaps"].as_u64().unwrap(),
                published[topic.as_str()],
                "{name}: {topic}: {c}"
            );
        }
        // per-file counts in recording.json match the files
        for (f, e) in index["files"].as_array().unwrap().iter().zip(&py) {
            let listed: BTreeMap<String, u64> = counts_of(&f["messages"])
                .into_iter()
                .filter(|(_, n)| *n > 0)
                .collect();
            assert_eq!(listed, counts_of(&e["counts"]), "{name}: {f}");
        }
        if name == "rot_mib" {
            // every file but the last reached the limit, by at most a chunk
            for f in &files[..files.len() - 1] {
                let len = std::fs::metadata(f).unwrap().len();
                assert!(len as f64 >= 0.1 * 1048576.0, "{}: {len}", f.display());
                assert!(len < 104_858 + 96 * 1024, "{}: {len}", f.display());
            }
        }
    }
}

/// Every topic at 1 kHz for 5 s (scans and maps too, ~13 MB/s of JSON):
/// lossless only if every topic's subscriber buffer covers the recorder's
/// scheduling jitter. With ipc-types' 2-sample buffers a non-real-time
/// recorder on a loaded 2-core machine loses ~0.1 % (see
/// docs/recorder.md); run with `--ignored` after raising the buffer.
#[test]
#[ignore = "fails with 2-sample subscriber buffers: documents the QoS limit"]
fn soak_every_topic_at_1khz_is_lossless() {
    let d = Domain::new("soak");
    let tmp = TempDir::new("soak");
    let out = tmp.path().join("rec");
    let rec = Recorder::start(&d.prefix, &out, &["--quiet"]);
    let mut w = World::new(&d.prefix);
    publish_rounds(&mut w, 0, 5000, 1);
    std::thread::sleep(std::time::Duration::from_millis(200));
    let (ok, stdout) = rec.stop();
    println!("{stdout}");
    assert!(ok);
    let index = Recorder::index_at(&out);
    for (topic, c) in index["channels"].as_object().unwrap() {
        assert_eq!(c["lost_seq_gaps"], 0, "{topic}: {c}");
    }
}
