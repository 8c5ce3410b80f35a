//! TensorBoard event files of a run's metrics, so `tensorboard --logdir runs` shows walker runs
//! beside other work.
//!
//! A run directory gets one `events.out.tfevents.<unix secs>.walker.<pid>` file per training
//! session (a fresh run, then one more per resume). Each holds TFRecord-framed `Event` protobuf
//! messages, hand-encoded here (no protobuf or TensorFlow dependency):
//!
//! - a TFRecord is `u64 length (LE) | u32 masked_crc32c(length) | data | u32 masked_crc32c(data)`,
//!   with CRC-32C (Castagnoli) masked as `((c >> 15) | (c << 17)) + 0xa282ead8`;
//! - `Event { double wall_time = 1; int64 step = 2; string file_version = 3;
//!   Summary summary = 5; SessionLog session_log = 7; }`;
//! - `Summary { repeated Value value = 1; }`, `Value { string tag = 1; float simple_value = 2; }`;
//! - `SessionLog { SessionStatus status = 1; }` with `START = 1`.
//!
//! Each session's file then holds the run's resolved `config.toml` twice over, so runs can be
//! compared by their keys (issue 27):
//!
//! - as text, tag `config`: a `Value { tag = 1; SummaryMetadata metadata = 9; TensorProto
//!   tensor = 8; }` whose metadata's `PluginData { plugin_name = 1: "text" }` and whose tensor is
//!   a scalar `DT_STRING` (`dtype = 1: 7`, `string_val = 8`), the TOML indented as a Markdown
//!   code block;
//! - as the HParams plugin's session record, tag `_hparams_/session_start_info`: plugin
//!   `"hparams"`, content `HParamsPluginData { int32 version = 1: 0; SessionStartInfo
//!   session_start_info = 3; }` with `SessionStartInfo { map<string, google.protobuf.Value>
//!   hparams = 1; double start_time_secs = 5; }`, one entry per key path (`ppo.lr`), numbers as
//!   `number_value = 2`, strings `string_value = 3`, booleans `bool_value = 4` and arrays as
//!   their TOML text; its tensor is the plugin's null one, a scalar `DT_FLOAT` 0
//!   (`dtype = 1: 1`, packed `float_val = 5`). The plugin infers the experiment from the
//!   sessions' keys and the scalar tags.
//!
//! Every metrics row becomes one `Event` at `step = env_steps` whose summary holds every finite
//! column of `metrics.csv` as a scalar (NaN marks a value the update did not compute, and is left
//! out, as are the evaluation's columns in a row without one), tagged by [`tag`]. A file starts
//! with `file_version = "brain.Event:2"`. A resumed session's file then has a `SessionLog
//! START` at the first step after the checkpoint: events of the old session past the checkpoint
//! (written before a crash or an interrupt) are orphans, and TensorBoard's reader purges every
//! event at or after a START's step, so the curves it shows are monotonic in steps and continue
//! where the checkpoint left off. Old files are never touched.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use crate::metrics::{Evaluation, MetricsRow};
use crate::proto::Proto;

/// The TensorBoard tag of a `metrics.csv` column: `train/…` for progress and returns, `perf/…`
/// for timings, `eval/<x>` for an evaluation's `eval_<x>`, `loss/<x>` for a learner's
/// `<x>_loss`, `learner/…` for its other columns.
pub(crate) fn tag(column: &str) -> String {
    if let Some(x) = column.strip_prefix("eval_") {
        return format!("eval/{x}");
    }
    match column {
        "update" | "env_steps" | "episodes" | "return_mean" | "return_min" | "return_max"
        | "length_mean" | "diverged" => format!("train/{column}"),
        "wall_seconds" | "steps_per_s" | "sim_seconds" | "learn_seconds" | "comm_seconds" => {
            format!("perf/{column}")
        }
        c => match c.strip_suffix("_loss") {
            Some(x) => format!("loss/{x}"),
            None => format!("learner/{c}"),
        },
    }
}

/// Every column of a row with its value, in `metrics.csv`'s order (`learner` names the
/// learner's columns); the evaluation's only in a row that has one.
pub(crate) fn columns(row: &MetricsRow, learner: &[&str]) -> Vec<(String, f64)> {
    let mut out: Vec<(String, f64)> = [
        ("update", row.update as f64),
        ("env_steps", row.env_steps as f64),
        ("wall_seconds", row.wall_seconds),
        ("episodes", row.episodes as f64),
        ("return_mean", row.return_mean),
        ("return_min", row.return_min),
        ("return_max", row.return_max),
        ("length_mean", row.length_mean),
    ]
    .into_iter()
    .map(|(c, v)| (c.to_string(), v))
    .collect();
    out.extend(
        learner
            .iter()
            .map(|c| c.to_string())
            .zip(row.learner.iter().copied()),
    );
    out.extend(
        [
            ("diverged", row.diverged as f64),
            ("steps_per_s", row.steps_per_s),
            ("sim_seconds", row.sim_seconds),
            ("learn_seconds", row.learn_seconds),
            ("comm_seconds", row.comm_seconds),
        ]
        .map(|(c, v)| (c.to_string(), v)),
    );
    if let Some(e) = &row.eval {
        out.extend(
            Evaluation::COLUMNS
                .iter()
                .zip(e.values())
                .map(|(c, v)| (c.to_string(), v)),
        );
    }
    out
}

/// Appends a session's events to its own event file in a run directory.
pub(crate) struct EventWriter {
    file: BufWriter<File>,
    learner: Vec<String>,
}

impl EventWriter {
    /// Creates this session's event file in `run_dir` for a learner with the columns `learner`.
    /// `resumed_at` is the checkpoint's env steps when resuming: the file then starts with a
    /// `SessionLog START` at the next step (see the module doc).
    pub(crate) fn create(
        run_dir: &Path,
        learner: &[&str],
        resumed_at: Option<u64>,
    ) -> std::io::Result<Self> {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        let base = format!(
            "events.out.tfevents.{:010}.walker.{}",
            now.as_secs(),
            std::process::id()
        );
        // Unique within the directory; names sort by creation time, as TensorBoard reads them.
        let path = (0..)
            .map(|i| match i {
                0 => run_dir.join(&base),
                i => run_dir.join(format!("{base}.{i}")),
            })
            .find(|p| !p.exists())
            .expect("some suffix is free");
        let mut w = EventWriter {
            file: BufWriter::new(File::create(&path)?),
            learner: learner.iter().map(|c| c.to_string()).collect(),
        };
        let step = resumed_at.unwrap_or(0);
        w.record(&event(
            wall_time(),
            step,
            Body::FileVersion("brain.Event:2"),
        ))?;
        if let Some(s) = resumed_at {
            w.record(&event(wall_time(), s + 1, Body::SessionStart))?;
        }
        // The run's resolved config, written before the session starts.
        if let Ok(config) = std::fs::read_to_string(run_dir.join("config.toml")) {
            if let Ok(table) = config.parse::<toml::Table>() {
                let step = resumed_at.map_or(0, |s| s + 1);
                w.record(&summary_event(step, config_text(&config)))?;
                w.record(&summary_event(step, hparams(&table, wall_time())))?;
            }
        }
        w.file.flush()?;
        Ok(w)
    }

    /// Writes one row's finite columns as scalars at `step = env_steps`, flushed at once.
    pub(crate) fn push(&mut self, row: &MetricsRow) -> std::io::Result<()> {
        let names: Vec<&str> = self.learner.iter().map(String::as_str).collect();
        let values: Vec<(String, f32)> = columns(row, &names)
            .into_iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(c, v)| (tag(&c), v as f32))
            .collect();
        let e = event(wall_time(), row.env_steps, Body::Scalars(&values));
        self.record(&e)?;
        self.file.flush()
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        self.file.write_all(&tf_record(data))
    }
}

fn wall_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What an event carries besides its time and step.
enum Body<'a> {
    FileVersion(&'a str),
    SessionStart,
    Scalars(&'a [(String, f32)]),
}

/// One encoded `Event`.
fn event(wall_time: f64, step: u64, body: Body<'_>) -> Vec<u8> {
    let mut e = Proto::new();
    e.double(1, wall_time).int(2, step as i64);
    match body {
        Body::FileVersion(v) => e.str(3, v),
        Body::SessionStart => e.message(7, Proto::new().int(1, 1)),
        Body::Scalars(values) => {
            let mut summary = Proto::new();
            for (tag, v) in values {
                summary.message(1, Proto::new().str(1, tag).float(2, *v));
            }
            e.message(5, &summary)
        }
    };
    e.into_bytes()
}

/// An `Event` at `step` whose summary holds the one `value`.
fn summary_event(step: u64, value: Proto) -> Vec<u8> {
    let mut e = Proto::new();
    e.double(1, wall_time()).int(2, step as i64);
    e.message(5, Proto::new().message(1, &value));
    e.into_bytes()
}

/// A summary `Value` of a plugin's data: tag, metadata naming the plugin with its content,
/// and a tensor.
fn plugin_value(tag: &str, plugin: &str, content: &[u8], tensor: &Proto) -> Proto {
    let mut data = Proto::new();
    data.str(1, plugin).bytes(2, content);
    let mut meta = Proto::new();
    meta.message(1, &data);
    let mut v = Proto::new();
    v.str(1, tag).message(9, &meta).message(8, tensor);
    v
}

/// The config as the text plugin's `config`: a scalar string tensor of Markdown.
fn config_text(config: &str) -> Proto {
    let markdown: String = config.lines().map(|l| format!("    {l}\n")).collect();
    let mut tensor = Proto::new();
    tensor
        .int(1, 7)
        .message(2, &Proto::new())
        .bytes(8, markdown.as_bytes());
    plugin_value("config", "text", &[], &tensor)
}

/// The HParams plugin's session start record: every key of the config by its dotted path.
fn hparams(config: &toml::Table, start: f64) -> Proto {
    let mut info = Proto::new();
    let mut flat = Vec::new();
    flatten("", config, &mut flat);
    for (key, value) in &flat {
        let mut v = Proto::new();
        match value {
            toml::Value::Integer(i) => v.double(2, *i as f64),
            toml::Value::Float(f) => v.double(2, *f),
            toml::Value::Boolean(b) => v.int(4, i64::from(*b)),
            toml::Value::String(s) => v.str(3, s),
            other => v.str(3, &other.to_string()),
        };
        info.message(1, Proto::new().str(1, key).message(2, &v));
    }
    info.double(5, start);
    let mut data = Proto::new();
    data.int(1, 0).message(3, &info);
    let mut null = Proto::new();
    null.int(1, 1)
        .message(2, &Proto::new())
        .bytes(5, &0f32.to_le_bytes());
    plugin_value(
        "_hparams_/session_start_info",
        "hparams",
        &data.into_bytes(),
        &null,
    )
}

/// Every leaf of `table` as (`section.key`, value), in the table's order.
fn flatten(prefix: &str, table: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => flatten(&key, t, out),
            v => out.push((key, v.clone())),
        }
    }
}

/// `data` framed as one TFRecord.
fn tf_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut r = Vec::with_capacity(data.len() + 16);
    r.extend_from_slice(&len);
    r.extend_from_slice(&masked_crc(&len).to_le_bytes());
    r.extend_from_slice(data);
    r.extend_from_slice(&masked_crc(data).to_le_bytes());
    r
}

fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bitwise: event files are small.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = (crc >> 1) ^ (0x82F6_3B78 & (crc & 1).wrapping_neg());
        }
    }
    !crc
}

#[cfg(test)]
mod tests {
    use super::*;

    /// RFC 3720's CRC-32C check values (B.4): 32 zero bytes, 32 0xFF bytes, "123456789".
    #[test]
    fn crc32c_matches_the_rfc_vectors() {
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xFFu8; 32]), 0x62A8_AB43);
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    /// The mask rotates right by 15 and adds TensorFlow's constant: crc 0 masks to the constant.
    #[test]
    fn mask_rotates_and_offsets() {
        assert_eq!(masked_crc(&[]), 0xa282_ead8);
    }

    /// A record of "abc": 3 as u64, the length's masked CRC, the data, the data's masked CRC.
    #[test]
    fn tf_record_frames_data() {
        let r = tf_record(b"abc");
        assert_eq!(r.len(), 8 + 4 + 3 + 4);
        assert_eq!(&r[..8], &3u64.to_le_bytes());
        assert_eq!(&r[8..12], &masked_crc(&3u64.to_le_bytes()).to_le_bytes());
        assert_eq!(&r[12..15], b"abc");
        assert_eq!(&r[15..], &masked_crc(b"abc").to_le_bytes());
    }

    /// By hand: step 300 is the varint `ac 02`; a file_version string is field 3, wire type 2.
    #[test]
    fn event_encodes_time_step_and_version() {
        let e = event(0.5, 300, Body::FileVersion("v"));
        let mut want = vec![0x09];
        want.extend_from_slice(&0.5f64.to_le_bytes());
        want.extend_from_slice(&[0x10, 0xac, 0x02, 0x1a, 0x01, b'v']);
        assert_eq!(e, want);
    }

    /// The config's keys flatten to dotted paths, leaves only.
    #[test]
    fn config_flattens_to_key_paths() {
        let t: toml::Table = "algo = \"ppo\"\n[ppo]\nlr = 0.5\n[nac.cg]\niters = 3\n"
            .parse()
            .unwrap();
        let mut flat = Vec::new();
        flatten("", &t, &mut flat);
        let mut keys: Vec<&str> = flat.iter().map(|(k, _)| k.as_str()).collect();
        keys.sort_unstable();
        assert_eq!(keys, ["algo", "nac.cg.iters", "ppo.lr"]);
    }

    #[test]
    fn columns_map_to_tags() {
        assert_eq!(tag("return_mean"), "train/return_mean");
        assert_eq!(tag("value_loss"), "loss/value");
        assert_eq!(tag("steps_per_s"), "perf/steps_per_s");
        assert_eq!(tag("approx_kl"), "learner/approx_kl");
        assert_eq!(tag("eval_return_mean"), "eval/return_mean");
        assert_eq!(tag("eval_length_mean"), "eval/length_mean");
    }
}
