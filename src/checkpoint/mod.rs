//! Checkpoint files: named tensors plus string metadata in the safetensors format (readable
//! from NumPy and PyTorch), written atomically.
//!
//! A write goes to a temporary file in the same directory, is fsynced, renamed over the target,
//! and the directory is fsynced: a kill at any instant leaves either the old file or the new one,
//! never a torn one.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

mod counters;
mod guard;
mod newest;
mod standby;
mod walk;
pub(crate) use counters::{check_counters, Steps};
pub(crate) use guard::{refuse_clobber, RUN_MARKER};
pub(crate) use newest::{newest, MostSteps, WrittenLast};
pub(crate) use standby::Standby;
pub(crate) use walk::{Dim, Walk};

/// The `format` metadata value that marks a walker checkpoint.
pub const FORMAT: &str = "walker-checkpoint";
/// Bumped whenever the set or meaning of tensors changes.
pub const FORMAT_VERSION: &str = "1";

/// The largest checkpoint file walker reads (its own are kilobytes to a few hundred MB).
pub const MAX_FILE_BYTES: u64 = 4 << 30;
/// The largest safetensors header walker reads (a checkpoint's is a few kilobytes plus the
/// embedded config and model).
pub const MAX_HEADER_BYTES: u64 = 16 << 20;

/// A checkpoint that cannot be read or used.
#[derive(Debug, thiserror::Error)]
#[error("checkpoint {path}: {reason}")]
pub struct CheckpointError {
    pub path: PathBuf,
    pub reason: String,
}

/// Tensors by name (little-endian bytes, as safetensors stores them) and metadata.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TensorBag {
    tensors: BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>,
    pub meta: HashMap<String, String>,
    /// Where the bag was read from, for messages.
    pub origin: PathBuf,
}

impl TensorBag {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds an f64 tensor; `shape` must multiply out to `data.len()`.
    pub fn put_f64(&mut self, name: &str, shape: &[usize], data: &[f64]) {
        let bytes = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.put_raw(name, Dtype::F64, shape, data.len(), bytes);
    }

    /// Adds a u64 tensor; `shape` must multiply out to `data.len()`.
    pub fn put_u64(&mut self, name: &str, shape: &[usize], data: &[u64]) {
        let bytes = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.put_raw(name, Dtype::U64, shape, data.len(), bytes);
    }

    fn put_raw(&mut self, name: &str, dtype: Dtype, shape: &[usize], len: usize, bytes: Vec<u8>) {
        assert_eq!(shape.iter().product::<usize>(), len, "tensor {name}: shape");
        self.tensors
            .insert(name.to_string(), (dtype, shape.to_vec(), bytes));
    }

    pub fn set_meta(&mut self, key: &str, value: impl ToString) {
        self.meta.insert(key.to_string(), value.to_string());
    }

    fn error(&self, reason: String) -> CheckpointError {
        CheckpointError {
            path: self.origin.clone(),
            reason,
        }
    }

    fn raw(&self, name: &str, dtype: Dtype, shape: &[usize]) -> Result<&[u8], CheckpointError> {
        let (dt, sh, bytes) = self
            .tensors
            .get(name)
            .ok_or_else(|| self.error(format!("tensor `{name}` is missing")))?;
        if *dt != dtype || sh != shape {
            return Err(self.error(format!(
                "tensor `{name}` is {dt:?} {sh:?}, expected {dtype:?} {shape:?} \
                 (was it written with a different network or env count?)"
            )));
        }
        Ok(bytes)
    }

    /// Reads an f64 tensor of exactly `shape`.
    pub fn f64s(&self, name: &str, shape: &[usize]) -> Result<Vec<f64>, CheckpointError> {
        Ok(words(self.raw(name, Dtype::F64, shape)?)
            .map(f64::from_le_bytes)
            .collect())
    }

    /// Reads a u64 tensor of exactly `shape`.
    pub fn u64s(&self, name: &str, shape: &[usize]) -> Result<Vec<u64>, CheckpointError> {
        Ok(words(self.raw(name, Dtype::U64, shape)?)
            .map(u64::from_le_bytes)
            .collect())
    }

    /// Tensor names, sorted.
    pub fn names(&self) -> Vec<&str> {
        self.tensors.keys().map(String::as_str).collect()
    }

    /// The raw little-endian bytes of a tensor, if present.
    pub fn bytes(&self, name: &str) -> Option<&[u8]> {
        self.tensors.get(name).map(|t| t.2.as_slice())
    }

    /// The shape of a tensor, if present.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.tensors.get(name).map(|t| t.1.as_slice())
    }

    /// A metadata value.
    pub fn meta_str(&self, key: &str) -> Result<&str, CheckpointError> {
        self.meta
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| self.error(format!("metadata key `{key}` is missing")))
    }

    /// A metadata value parsed as a number.
    pub fn meta_num<T: std::str::FromStr>(&self, key: &str) -> Result<T, CheckpointError> {
        let s = self.meta_str(key)?;
        s.parse()
            .map_err(|_| self.error(format!("metadata `{key}` = {s:?} is not a number")))
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let views: Vec<(String, TensorView<'_>)> = self
            .tensors
            .iter()
            .map(|(name, (dt, shape, bytes))| {
                let view =
                    TensorView::new(*dt, shape.clone(), bytes).expect("sizes checked on put");
                (name.clone(), view)
            })
            .collect();
        let bytes = safetensors::serialize(views, Some(self.meta.clone()))
            .expect("a well-formed tensor bag");
        sorted_header(bytes)
    }

    /// Parses a file's bytes; `origin` names it in errors.
    pub fn from_bytes(bytes: &[u8], origin: &Path) -> Result<TensorBag, CheckpointError> {
        let err = |reason: String| CheckpointError {
            path: origin.to_path_buf(),
            reason,
        };
        let st = SafeTensors::deserialize(bytes).map_err(|e| {
            err(format!(
                "not a readable safetensors file ({e}); it may be truncated or corrupt — \
                 use another checkpoint from the same run"
            ))
        })?;
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| err(format!("unreadable safetensors header ({e})")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        if meta.get("format").map(String::as_str) != Some(FORMAT) {
            return Err(err(
                "a safetensors file, but not a walker checkpoint (no `format = walker-checkpoint` metadata)"
                    .into(),
            ));
        }
        if meta.get("format_version").map(String::as_str) != Some(FORMAT_VERSION) {
            return Err(err(format!(
                "written by a walker with checkpoint format {:?}; this walker reads format {FORMAT_VERSION}",
                meta.get("format_version")
            )));
        }
        let mut tensors = BTreeMap::new();
        for (name, view) in st.iter() {
            tensors.insert(
                name.to_string(),
                (view.dtype(), view.shape().to_vec(), view.data().to_vec()),
            );
        }
        Ok(TensorBag {
            tensors,
            meta,
            origin: origin.to_path_buf(),
        })
    }

    /// Reads a checkpoint file: its size and header are checked before the body is read, so
    /// a device, a huge file or a lying header is refused without reading it.
    pub fn load(path: &Path) -> Result<TensorBag, CheckpointError> {
        let err = |reason: String| CheckpointError {
            path: path.to_path_buf(),
            reason,
        };
        let mut f = std::fs::File::open(path).map_err(|e| err(format!("cannot read it: {e}")))?;
        let meta = f
            .metadata()
            .map_err(|e| err(format!("cannot read it: {e}")))?;
        if meta.is_dir() {
            return Err(err(directory_hint(path)));
        }
        if !meta.is_file() {
            return Err(err("not a regular file".into()));
        }
        let size = meta.len();
        if size > MAX_FILE_BYTES {
            return Err(err(format!(
                "{size} bytes is larger than any walker checkpoint ({MAX_FILE_BYTES} at most)"
            )));
        }
        let mut head = [0u8; 8];
        std::io::Read::read_exact(&mut f, &mut head).map_err(|_| {
            err(format!(
                "{size} bytes is too short for a safetensors header; it is truncated or \
                 corrupt — use another checkpoint from the same run"
            ))
        })?;
        let header = u64::from_le_bytes(head);
        if (header > MAX_HEADER_BYTES || header > size - 8) && is_text(&head) {
            // A config, a CSV or a log passed as a checkpoint: say so (issue 27, #7).
            let mut start = head.to_vec();
            let mut more = [0u8; 56];
            let n = std::io::Read::read(&mut f, &mut more).unwrap_or(0);
            start.extend_from_slice(&more[..n]);
            let text = String::from_utf8_lossy(&start);
            let first = text.lines().next().unwrap_or("").trim();
            let config = path.extension().is_some_and(|e| e == "toml")
                || first.starts_with('[')
                || first.starts_with('#')
                || first.contains(" = ");
            let fix = if config {
                format!(
                    "it looks like a config: train it with `walker train --config {}`, then \
                     pass one of the run's checkpoints",
                    path.display()
                )
            } else {
                "pass a .safetensors file from a run's checkpoints/ directory".to_string()
            };
            return Err(err(format!(
                "not a safetensors checkpoint: it begins with the text {first:?}, where a \
                 checkpoint begins with its header's length (read so, its header claims \
                 {header} bytes of the file's {size}: not a checkpoint, or truncated or \
                 corrupt); {fix}"
            )));
        }
        if header > MAX_HEADER_BYTES || header > size - 8 {
            return Err(err(format!(
                "its header claims {header} bytes but the file has {size} (a header has at \
                 most {MAX_HEADER_BYTES}); it is truncated or corrupt — use another checkpoint \
                 from the same run"
            )));
        }
        let mut bytes = Vec::with_capacity(size as usize);
        bytes.extend_from_slice(&head);
        std::io::Read::read_to_end(&mut f, &mut bytes)
            .map_err(|e| err(format!("cannot read it: {e}")))?;
        TensorBag::from_bytes(&bytes, path)
    }

    /// The bytes of the checkpoint file: the bag marked with walker's format.
    pub fn file_bytes(&mut self) -> Vec<u8> {
        self.set_meta("format", FORMAT);
        self.set_meta("format_version", FORMAT_VERSION);
        self.to_bytes()
    }

    /// Writes the bag to `path` atomically.
    pub fn save(&mut self, path: &Path) -> Result<(), CheckpointError> {
        write_atomic(path, &self.file_bytes()).map_err(|e| CheckpointError {
            path: path.to_path_buf(),
            reason: format!("cannot write it: {e}"),
        })
    }
}

/// Whether a file's first bytes are text (printable ASCII or white space): no safetensors
/// header length below [`MAX_HEADER_BYTES`] is.
fn is_text(head: &[u8]) -> bool {
    head.iter()
        .all(|&b| b.is_ascii_graphic() || matches!(b, b' ' | b'\t' | b'\n' | b'\r'))
}

/// The 8-byte little-endian words of a tensor's data.
fn words(bytes: &[u8]) -> impl Iterator<Item = [u8; 8]> + '_ {
    bytes
        .chunks_exact(8)
        .map(|c| c.try_into().expect("chunks_exact(8) yields 8 bytes"))
}

/// Writes `bytes` to `path` so that the file is always either the old or the new content.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let fault = fault::armed();
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        fault.at(fault::Point::AfterTempWrite);
        f.sync_all()?;
        fault.at(fault::Point::AfterFsync);
        drop(f);
        fault.at(fault::Point::BeforeRename);
        std::fs::rename(&tmp, path)?;
        // Make the rename itself durable.
        std::fs::File::open(dir)?.sync_all()
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Removes the temporary files that killed writes left in `dir` (`.<name>.<pid>.tmp` of a
/// process that is no longer running), returning their paths.
pub(crate) fn remove_stale_temps(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let proc_fs = Path::new("/proc/self").exists();
    let mut removed = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix('.')
            .and_then(|n| n.strip_suffix(".tmp"))
            .and_then(|n| n.rsplit_once('.'))
            .and_then(|(_, pid)| pid.parse::<u32>().ok())
        else {
            continue;
        };
        let alive =
            pid == std::process::id() || (proc_fs && Path::new(&format!("/proc/{pid}")).exists());
        if !alive && std::fs::remove_file(e.path()).is_ok() {
            removed.push(e.path());
        }
    }
    removed
}

/// A test-only fault hook: `WALKER_FAULT=<point>:<n>` aborts the process (as a crash or a
/// kill would) at `<point>` of the `<n>`-th atomic write, where `<point>` is
/// `after-temp-write`, `after-fsync` or `before-rename`. The crash-safety tests resume after
/// each. Unset, it costs one environment lookup per checkpoint.
mod fault {
    use std::sync::atomic::{AtomicU64, Ordering};

    #[derive(Clone, Copy, PartialEq, Eq, Debug)]
    pub(super) enum Point {
        AfterTempWrite,
        AfterFsync,
        BeforeRename,
    }

    /// The point this write is to die at, if any.
    pub(super) struct Armed(Option<Point>);

    static WRITES: AtomicU64 = AtomicU64::new(0);

    pub(super) fn armed() -> Armed {
        let n = WRITES.fetch_add(1, Ordering::SeqCst) + 1;
        let Ok(spec) = std::env::var("WALKER_FAULT") else {
            return Armed(None);
        };
        let (point, at) = spec.split_once(':').unwrap_or((&spec, "1"));
        let point = match point {
            "after-temp-write" => Point::AfterTempWrite,
            "after-fsync" => Point::AfterFsync,
            "before-rename" => Point::BeforeRename,
            _ => return Armed(None),
        };
        Armed((at.parse::<u64>().ok() == Some(n)).then_some(point))
    }

    impl Armed {
        pub(super) fn at(&self, p: Point) {
            if self.0 == Some(p) {
                errln!("WALKER_FAULT: aborting at {p:?}");
                std::process::abort();
            }
        }
    }
}

/// What to say when a directory is given where a checkpoint file is wanted (`train --resume`
/// takes a file; the other commands also take a run directory, but not any other directory):
/// name the file to give instead when there is one (issue 27).
fn directory_hint(dir: &Path) -> String {
    let finals = [
        dir.join("checkpoints/final.safetensors"),
        dir.join("final.safetensors"),
    ];
    match finals.iter().find(|f| f.is_file()) {
        Some(f) => format!(
            "a directory, not a checkpoint file; give one of its checkpoints, e.g. {}",
            f.display()
        ),
        None => {
            "a directory, not a checkpoint file (a .safetensors file that training wrote)".into()
        }
    }
}

/// safetensors writes the metadata from a `HashMap`, whose order changes from one process to
/// the next, so two saves of the same bag had the same contents but not the same bytes (a
/// `sha256sum` of two identical runs' checkpoints differed). This rewrites the header with its
/// entries and the metadata's keys sorted: the same JSON text, so the same length and the same
/// data offsets, in one order.
fn sorted_header(mut bytes: Vec<u8>) -> Vec<u8> {
    type Header = BTreeMap<String, serde_json::Value>;
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes of header length")) as usize;
    let mut header: Header =
        serde_json::from_slice(&bytes[8..8 + n]).expect("safetensors wrote a JSON header");
    if let Some(meta) = header.get_mut("__metadata__") {
        let sorted: BTreeMap<String, String> =
            serde_json::from_value(meta.take()).expect("metadata is strings");
        *meta = serde_json::to_value(sorted).expect("strings serialise");
    }
    let text = serde_json::to_string(&header).expect("a JSON header serialises");
    assert!(
        text.len() <= n,
        "the sorted header is the same text, so no longer"
    );
    bytes[8..8 + text.len()].copy_from_slice(text.as_bytes());
    bytes[8 + text.len()..8 + n].fill(b' ');
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same bag gives the same bytes in every process: the header's metadata keys are
    /// written sorted, whatever order the `HashMap` holds them in (20 keys: a map's random
    /// order is sorted by chance once in 20! times).
    #[test]
    fn the_same_bag_always_gives_the_same_bytes() {
        let make = || {
            let mut b = TensorBag::default();
            b.put_f64("w", &[2], &[1.0, 2.0]);
            for k in (0..20).rev() {
                b.set_meta(&format!("key{k:02}"), k);
            }
            b.set_meta("format", FORMAT);
            b.set_meta("format_version", FORMAT_VERSION);
            b
        };
        let (a, b) = (make().to_bytes(), make().to_bytes());
        assert_eq!(a, b);
        let n = u64::from_le_bytes(a[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&a[8..8 + n]).unwrap();
        let at: Vec<usize> = (0..20)
            .map(|k| header.find(&format!("\"key{k:02}\"")).unwrap())
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{header}");
        let back = TensorBag::from_bytes(&a, Path::new("x")).unwrap();
        assert_eq!((back.tensors, back.meta), (make().tensors, make().meta));
    }

    fn bag() -> TensorBag {
        let mut b = TensorBag::new();
        b.put_f64(
            "w",
            &[2, 3],
            &[1.0, -2.5, 3.25, f64::MIN_POSITIVE, 1e300, -0.0],
        );
        b.put_u64("rng", &[4], &[1, u64::MAX, 3, 4]);
        b.set_meta("algo", "ppo");
        b
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.safetensors");
        let mut b = bag();
        b.save(&p).unwrap();
        let back = TensorBag::load(&p).unwrap();
        let w = back.f64s("w", &[2, 3]).unwrap();
        let orig = [1.0, -2.5, 3.25, f64::MIN_POSITIVE, 1e300, -0.0f64];
        assert!(w.iter().zip(orig).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(back.u64s("rng", &[4]).unwrap(), vec![1, u64::MAX, 3, 4]);
        assert_eq!(back.meta_str("algo").unwrap(), "ppo");
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn truncated_corrupt_and_foreign_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.safetensors");
        let mut b = bag();
        b.save(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let cut = dir.path().join("cut.safetensors");
        std::fs::write(&cut, &bytes[..bytes.len() - 5]).unwrap();
        let e = TensorBag::load(&cut).unwrap_err().to_string();
        assert!(
            e.contains("cut.safetensors") && e.contains("truncated or corrupt"),
            "{e}"
        );
        // Issue 27 #7: a config passed as a checkpoint is named as such, with the fix.
        let toml = dir.path().join("good.toml");
        std::fs::write(&toml, "algo = \"ppo\"\n[run]\nname = \"x\"\n").unwrap();
        let e = TensorBag::load(&toml).unwrap_err().to_string();
        assert!(
            e.contains("not a safetensors checkpoint")
                && e.contains("algo = \\\"ppo\\\"")
                && e.contains("walker train --config"),
            "{e}"
        );
        let junk = dir.path().join("junk.safetensors");
        std::fs::write(&junk, b"hello, this is not a checkpoint").unwrap();
        let e = TensorBag::load(&junk).unwrap_err().to_string();
        assert!(
            e.contains("header claims") && e.contains("truncated or corrupt"),
            "{e}"
        );
        // A valid safetensors file without walker's metadata.
        let foreign = dir.path().join("foreign.safetensors");
        let plain = TensorBag {
            meta: HashMap::new(),
            ..bag()
        };
        std::fs::write(&foreign, plain.to_bytes()).unwrap();
        let e = TensorBag::load(&foreign).unwrap_err().to_string();
        assert!(e.contains("not a walker checkpoint"), "{e}");
        let back = TensorBag::load(&p).unwrap();
        let e = back.f64s("w", &[3, 2]).unwrap_err().to_string();
        assert!(e.contains("expected"), "{e}");
        assert!(back
            .f64s("nope", &[1])
            .unwrap_err()
            .to_string()
            .contains("missing"));
    }
}
