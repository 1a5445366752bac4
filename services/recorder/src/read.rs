//! Reading a recording back: one or more MCAP files (a rotated recording,
//! or its directory), typed samples per topic, the `haptop.recording`
//! metadata and the attachments. A file cut short by a crash is read up to
//! its last complete record and reported in [`Recording::warnings`].

use crate::schema::JsonRecord;
use mcap::records::Record;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One recorded sample.
#[derive(Debug, Clone, Copy)]
pub struct Rec<T> {
    /// Receive time at the recorder, CLOCK_MONOTONIC \[ns\].
    pub log_time: u64,
    /// The sample's `t_ns` \[ns\].
    pub publish_time: u64,
    pub sample: T,
}

struct RawMsg {
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// A whole recording in memory (the JSON of each message; decoded per
/// topic on request).
#[derive(Default)]
pub struct Recording {
    pub files: Vec<PathBuf>,
    /// `haptop.recording` metadata of the first file that has it.
    pub metadata: BTreeMap<String, String>,
    /// (name, media type, bytes) of the attachments of the first file.
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// Files cut short (crash) or unreadable, and undecodable messages.
    pub warnings: Vec<String>,
    /// Messages per topic, in log-time order (files in order).
    by_topic: BTreeMap<String, (String, Vec<RawMsg>)>,
}

/// The MCAP files of `paths`: files as given; a directory stands for the
/// files its `recording.json` lists (in order), or else its `*.mcap` files
/// sorted by name.
pub fn expand_paths(paths: &[PathBuf]) -> Result<Vec<PathBuf>, String> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let index = p.join(crate::sink::INDEX_FILE);
            let listed: Option<Vec<PathBuf>> = std::fs::read_to_string(&index)
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|v| {
                    v["files"].as_array().map(|a| {
                        a.iter()
                            .filter_map(|f| f["path"].as_str().map(|n| p.join(n)))
                            .filter(|f| f.exists())
                            .collect()
                    })
                });
            let files = match listed {
                Some(l) if !l.is_empty() => l,
                _ => {
                    let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                        .map_err(|e| format!("{}: {e}", p.display()))?
                        .flatten()
                        .map(|e| e.path())
                        .filter(|f| f.extension().is_some_and(|x| x == "mcap"))
                        .collect();
                    v.sort();
                    v
                }
            };
            if files.is_empty() {
                return Err(format!("{}: no .mcap file in this directory", p.display()));
            }
            out.extend(files);
        } else if p.exists() {
            out.push(p.clone());
        } else {
            return Err(format!("{}: no such file or directory", p.display()));
        }
    }
    if out.is_empty() {
        return Err("no recording given".into());
    }
    Ok(out)
}

impl Recording {
    /// Reads every file of `paths` (see [`expand_paths`]). Only the topics
    /// for which `want(topic)` holds are kept.
    pub fn read(paths: &[PathBuf], want: impl Fn(&str) -> bool) -> Result<Self, String> {
        let mut r = Recording::default();
        for f in expand_paths(paths)? {
            r.read_file(&f, &want)?;
        }
        Ok(r)
    }

    fn read_file(&mut self, path: &Path, want: &dyn Fn(&str) -> bool) -> Result<(), String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        self.files.push(path.to_path_buf());
        // metadata and attachments (outside chunks)
        match mcap::read::LinearReader::new(&bytes) {
            Ok(lr) => {
                let first_md = self.metadata.is_empty();
                let first_att = self.attachments.is_empty();
                for rec in lr {
                    match rec {
                        Ok(Record::Metadata(m)) if m.name == "haptop.recording" && first_md => {
                            self.metadata = m.metadata;
                        }
                        Ok(Record::Attachment { header, data, .. }) if first_att => {
                            self.attachments.push((
                                header.name,
                                header.media_type,
                                data.into_owned(),
                            ));
                        }
                        Ok(_) => {}
                        Err(_) => break, // reported by the message pass below
                    }
                }
            }
            Err(e) => return Err(format!("{}: not an MCAP file: {e}", path.display())),
        }
        let stream = mcap::MessageStream::new(&bytes)
            .map_err(|e| format!("{}: not an MCAP file: {e}", path.display()))?;
        let mut n = 0u64;
        for m in stream {
            match m {
                Ok(m) => {
                    n += 1;
                    let topic = &m.channel.topic;
                    if !want(topic) {
                        continue;
                    }
                    let schema = m
                        .channel
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default();
                    let e = self
                        .by_topic
                        .entry(topic.clone())
                        .or_insert_with(|| (schema, Vec::new()));
                    e.1.push(RawMsg {
                        log_time: m.log_time,
                        publish_time: m.publish_time,
                        data: m.data.into_owned(),
                    });
                }
                Err(e) => {
                    self.warnings.push(format!(
                        "{}: read {n} messages, then: {e} (file cut short, e.g. by a crash: \
                         everything up to the last complete chunk is kept)",
                        path.display()
                    ));
                    break;
                }
            }
        }
        Ok(())
    }

    /// Messages read per topic.
    pub fn counts(&self) -> BTreeMap<String, u64> {
        self.by_topic
            .iter()
            .map(|(k, v)| (k.clone(), v.1.len() as u64))
            .collect()
    }

    /// The samples of `T`'s topic, in recorded order. A message that does
    /// not decode is skipped and counted in `warnings`.
    pub fn samples<T: JsonRecord>(&mut self) -> Vec<Rec<T>> {
        let Some((schema, msgs)) = self.by_topic.get(T::TOPIC.name) else {
            return Vec::new();
        };
        if schema != T::SCHEMA_NAME {
            self.warnings.push(format!(
                "{}: schema {schema:?}, expected {:?}: not decoded",
                T::TOPIC.name,
                T::SCHEMA_NAME
            ));
            return Vec::new();
        }
        let mut out = Vec::with_capacity(msgs.len());
        let mut bad = 0u64;
        let mut first_err = None;
        let mut missing: Option<Vec<&'static str>> = None;
        for m in msgs {
            let v = serde_json::from_slice::<serde_json::Value>(&m.data)
                .map_err(|e| e.to_string())
                .and_then(|v| {
                    if missing.is_none() {
                        missing = Some(T::missing_fields(&v));
                    }
                    T::decode_json(&v)
                });
            match v {
                Ok(sample) => out.push(Rec {
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                    sample,
                }),
                Err(e) => {
                    bad += 1;
                    first_err.get_or_insert(e);
                }
            }
        }
        if let Some(m) = missing.filter(|m| !m.is_empty()) {
            self.warnings.push(format!(
                "{}: the recording lacks {} (an older version of {}): read as 0",
                T::TOPIC.name,
                m.join(", "),
                T::pinned_type_name()
            ));
        }
        if bad > 0 {
            self.warnings.push(format!(
                "{}: {bad} messages do not decode (first: {})",
                T::TOPIC.name,
                first_err.unwrap_or_default()
            ));
        }
        out
    }
}
