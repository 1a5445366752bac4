//! haptop's flight recorder.
//!
//! A non-real-time process that subscribes to every iceoryx2 topic of a
//! domain (`ipc_types::ALL_TOPICS`) and writes every sample it receives to
//! MCAP files: one channel per topic, JSON messages with a JSON Schema per
//! sample type (Foxglove decodes them as they are), zstd chunks closed by
//! size and age so that a crash leaves a file readable up to its last
//! chunk, rotation by size and age, and a `recording.json` with the files
//! and the per-channel message counts. See `docs/recorder.md`.
//!
//! - [`schema`]: the JSON encoding and schema of every sample type;
//! - [`sink`]: files, chunks, rotation, counts;
//! - [`record`]: the poll and writer threads, [`record::run`];
//! - [`read`]: a recording read back, typed;
//! - [`replay`]: the avoidance algorithm re-run over a recording;
//! - [`cli`]: the command-line arguments shared by `haptop-recorder` and
//!   `haptop record|replay`.

pub mod cli;
pub mod read;
pub mod record;
pub mod replay;
pub mod schema;
pub mod sink;

pub use read::{Rec, Recording};
pub use record::{run, RecordOptions, RecordReport};
pub use schema::JsonRecord;
