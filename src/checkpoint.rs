//! Checkpoints: named tensors ([`Tensors`]) in a versioned safetensors file, written atomically.
//!
//! A checkpoint is one safetensors file (readable from Python with `safetensors.numpy.load_file`)
//! whose tensors hold every numeric array of the training state, and whose header metadata holds
//! the rest as strings: the format name and version, the crate version, the trainer's counters,
//! generators and config as JSON, and any user entries (`user.*`). The tensor names are listed in
//! `docs/checkpoints.md`.
//!
//! Models and normalisers take part through [`Persist`]: they write their state under a prefix
//! and read it back, checking names, dtypes and shapes before they change anything.
//!
//! Files are written with [`write_atomic`]: a temporary file in the same folder, `fsync`, then a
//! rename over the old file and an `fsync` of the folder. A crash at any point leaves either the
//! old checkpoint or the new one, never a torn file.

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

/// The `format` entry of every checkpoint's metadata.
pub const FORMAT: &str = "hippo-rl-checkpoint";
/// The format version this crate writes and reads.
pub const VERSION: u32 = 1;

/// Everything that can go wrong saving or loading a checkpoint.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// Reading or writing the file failed.
    #[error("cannot {action} {path}: {source}")]
    Io {
        /// What was being done (`read`, `write`, ...).
        action: &'static str,
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Something wrong inside a named file.
    #[error("checkpoint {path}: {source}")]
    InFile {
        /// The file.
        path: String,
        /// What is wrong with it.
        #[source]
        source: Box<CheckpointError>,
    },
    /// The bytes are not a safetensors file with hippo-rl's metadata.
    #[error(
        "not a readable hippo-rl checkpoint ({reason}); the file may be truncated or written by another program: use an intact checkpoint, or start afresh"
    )]
    Format {
        /// What failed to parse.
        reason: String,
    },
    /// A checkpoint of another format version.
    #[error(
        "format version {found}, but this hippo-rl ({}) reads version {VERSION}: load it with the hippo-rl version that wrote it",
        env!("CARGO_PKG_VERSION")
    )]
    Version {
        /// The version found in the file.
        found: String,
    },
    /// A tensor the model or trainer needs is not in the checkpoint.
    #[error("no tensor `{name}`: the checkpoint was saved from a different kind of model or trainer")]
    MissingTensor {
        /// The tensor name.
        name: String,
    },
    /// A tensor has another dtype or shape than the receiving model.
    #[error(
        "tensor `{name}` is {found_dtype} {found:?}, but this model needs {expected_dtype} {expected:?}: build the model with the sizes of the run that saved it"
    )]
    Shape {
        /// The tensor name.
        name: String,
        /// Shape the receiver needs.
        expected: Vec<usize>,
        /// Shape in the checkpoint.
        found: Vec<usize>,
        /// Dtype the receiver needs.
        expected_dtype: &'static str,
        /// Dtype in the checkpoint.
        found_dtype: String,
    },
    /// The checkpoint is well-formed but does not fit what it is loaded into.
    #[error("checkpoint does not fit this run: {0}")]
    Mismatch(String),
    /// The checkpoint is well-formed but its contents contradict each other.
    #[error("checkpoint is inconsistent: {0}: the file was not written by this crate or was altered")]
    Corrupt(String),
    /// An env could not be brought back to its saved state.
    #[error("cannot restore env {env_index}: {reason}")]
    EnvRestore {
        /// The env (actor) index.
        env_index: usize,
        /// Why.
        reason: String,
    },
}

impl CheckpointError {
    /// Attaches the file name to an error about the file's contents.
    pub fn in_file(self, path: &Path) -> Self {
        match self {
            e @ (CheckpointError::Io { .. } | CheckpointError::InFile { .. }) => e,
            e => CheckpointError::InFile { path: path.display().to_string(), source: Box::new(e) },
        }
    }
}

/// The values of one tensor.
#[derive(Debug, Clone, PartialEq)]
pub enum TensorData {
    /// 64-bit floats (`F64`).
    F64(Vec<f64>),
    /// 64-bit unsigned integers (`U64`).
    U64(Vec<u64>),
    /// Bytes (`U8`).
    U8(Vec<u8>),
}

impl TensorData {
    fn dtype(&self) -> Dtype {
        match self {
            TensorData::F64(_) => Dtype::F64,
            TensorData::U64(_) => Dtype::U64,
            TensorData::U8(_) => Dtype::U8,
        }
    }

    fn dtype_name(&self) -> &'static str {
        match self {
            TensorData::F64(_) => "F64",
            TensorData::U64(_) => "U64",
            TensorData::U8(_) => "U8",
        }
    }

    fn len(&self) -> usize {
        match self {
            TensorData::F64(v) => v.len(),
            TensorData::U64(v) => v.len(),
            TensorData::U8(v) => v.len(),
        }
    }

    fn le_bytes(&self) -> Vec<u8> {
        match self {
            TensorData::F64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::U64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::U8(v) => v.clone(),
        }
    }
}

/// A shaped tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Row-major shape.
    pub shape: Vec<usize>,
    /// The values, row-major.
    pub data: TensorData,
}

/// Named tensors, the unit a checkpoint stores.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tensors {
    map: BTreeMap<String, Tensor>,
}

fn shape_len(shape: &[usize]) -> usize {
    shape.iter().product()
}

impl Tensors {
    /// No tensors.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) a tensor. Panics if `data` does not have `shape`'s number of elements
    /// (a bug in the saving code, never input).
    #[track_caller]
    pub fn insert(&mut self, name: impl Into<String>, shape: &[usize], data: TensorData) {
        assert_eq!(shape_len(shape), data.len(), "tensor data does not fill its shape {shape:?}");
        self.map.insert(name.into(), Tensor { shape: shape.to_vec(), data });
    }

    /// Adds an `F64` tensor.
    #[track_caller]
    pub fn insert_f64(&mut self, name: impl Into<String>, shape: &[usize], data: &[f64]) {
        self.insert(name, shape, TensorData::F64(data.to_vec()));
    }

    /// Adds a `U64` tensor.
    #[track_caller]
    pub fn insert_u64(&mut self, name: impl Into<String>, shape: &[usize], data: &[u64]) {
        self.insert(name, shape, TensorData::U64(data.to_vec()));
    }

    /// Adds a `U8` tensor.
    #[track_caller]
    pub fn insert_u8(&mut self, name: impl Into<String>, shape: &[usize], data: &[u8]) {
        self.insert(name, shape, TensorData::U8(data.to_vec()));
    }

    /// The tensor called `name`, if any.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.map.get(name)
    }

    /// All names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.map.keys().map(String::as_str)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    fn checked(&self, name: &str, shape: &[usize], dtype: &'static str) -> Result<&Tensor, CheckpointError> {
        let t = self.get(name).ok_or_else(|| CheckpointError::MissingTensor { name: name.into() })?;
        if t.shape != shape || t.data.dtype_name() != dtype {
            return Err(CheckpointError::Shape {
                name: name.into(),
                expected: shape.to_vec(),
                found: t.shape.clone(),
                expected_dtype: dtype,
                found_dtype: t.data.dtype_name().into(),
            });
        }
        Ok(t)
    }

    /// The `F64` tensor `name`, which must have exactly `shape`.
    pub fn f64(&self, name: &str, shape: &[usize]) -> Result<&[f64], CheckpointError> {
        match &self.checked(name, shape, "F64")?.data {
            TensorData::F64(v) => Ok(v),
            _ => unreachable!("checked dtype"),
        }
    }

    /// The `U64` tensor `name`, which must have exactly `shape`.
    pub fn u64(&self, name: &str, shape: &[usize]) -> Result<&[u64], CheckpointError> {
        match &self.checked(name, shape, "U64")?.data {
            TensorData::U64(v) => Ok(v),
            _ => unreachable!("checked dtype"),
        }
    }

    /// The `U8` tensor `name`, which must have exactly `shape`.
    pub fn u8(&self, name: &str, shape: &[usize]) -> Result<&[u8], CheckpointError> {
        match &self.checked(name, shape, "U8")?.data {
            TensorData::U8(v) => Ok(v),
            _ => unreachable!("checked dtype"),
        }
    }

    /// A one-value `U64` tensor (shape `[1]`).
    pub fn scalar_u64(&self, name: &str) -> Result<u64, CheckpointError> {
        Ok(self.u64(name, &[1])?[0])
    }

    /// The shape of tensor `name`.
    pub fn shape(&self, name: &str) -> Result<&[usize], CheckpointError> {
        Ok(&self.get(name).ok_or_else(|| CheckpointError::MissingTensor { name: name.into() })?.shape)
    }

    /// The safetensors encoding of these tensors with `metadata` in the header.
    pub fn to_safetensors(&self, metadata: &BTreeMap<String, String>) -> Result<Vec<u8>, CheckpointError> {
        let bytes: Vec<(&String, &Tensor, Vec<u8>)> = self.map.iter().map(|(n, t)| (n, t, t.data.le_bytes())).collect();
        let mut views = Vec::with_capacity(bytes.len());
        for (name, t, b) in &bytes {
            let v = TensorView::new(t.data.dtype(), t.shape.clone(), b)
                .map_err(|e| CheckpointError::Format { reason: format!("tensor {name}: {e}") })?;
            views.push((name.as_str(), v));
        }
        let meta: HashMap<String, String> = metadata.clone().into_iter().collect();
        safetensors::serialize(views, Some(meta)).map_err(|e| CheckpointError::Format { reason: e.to_string() })
    }

    /// Decodes a safetensors file: its tensors (F64, U64 and U8 only) and its metadata.
    pub fn from_safetensors(bytes: &[u8]) -> Result<(Self, BTreeMap<String, String>), CheckpointError> {
        let format = |e: safetensors::SafeTensorError| CheckpointError::Format { reason: e.to_string() };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(format)?;
        let st = SafeTensors::deserialize(bytes).map_err(format)?;
        let mut out = Tensors::new();
        for (name, view) in st.iter() {
            let raw = view.data();
            let data = match view.dtype() {
                Dtype::F64 => TensorData::F64(
                    raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect(),
                ),
                Dtype::U64 => TensorData::U64(
                    raw.chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes"))).collect(),
                ),
                Dtype::U8 => TensorData::U8(raw.to_vec()),
                other => {
                    return Err(CheckpointError::Format { reason: format!("tensor {name} has dtype {other:?}") });
                }
            };
            let shape = view.shape().to_vec();
            if shape_len(&shape) != data.len() {
                return Err(CheckpointError::Format { reason: format!("tensor {name} does not fill its shape") });
            }
            out.map.insert(name.to_string(), Tensor { shape, data });
        }
        let meta = header.metadata().clone().unwrap_or_default().into_iter().collect();
        Ok((out, meta))
    }
}

/// A model, normaliser or optimiser whose whole state can be checkpointed as named tensors.
///
/// `save_state` writes every tensor under `prefix` (e.g. `policy.`); `load_state` reads them back
/// into an object built with the same sizes. `load_state` checks every name, dtype and shape
/// first and changes nothing when one is wrong.
pub trait Persist {
    /// Adds the state as tensors named `{prefix}...`.
    fn save_state(&self, prefix: &str, out: &mut Tensors);

    /// Restores the state saved by [`Persist::save_state`] under `prefix`.
    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError>;
}

/// A checkpoint file's contents: tensors and metadata, format and version checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The tensors.
    pub tensors: Tensors,
    /// The header metadata (`format`, `format_version`, `crate_version`, `trainer`, `user.*`).
    pub metadata: BTreeMap<String, String>,
}

impl Checkpoint {
    /// A checkpoint of these tensors; the format entries are added to `metadata`.
    pub fn new(tensors: Tensors, mut metadata: BTreeMap<String, String>) -> Self {
        metadata.insert("format".into(), FORMAT.into());
        metadata.insert("format_version".into(), VERSION.to_string());
        metadata.insert("crate_version".into(), env!("CARGO_PKG_VERSION").into());
        Checkpoint { tensors, metadata }
    }

    /// Decodes and checks the format and version. Never panics, whatever the bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        let (tensors, metadata) = Tensors::from_safetensors(bytes)?;
        match metadata.get("format") {
            Some(f) if f == FORMAT => {}
            Some(f) => return Err(CheckpointError::Format { reason: format!("its format is `{f}`, not `{FORMAT}`") }),
            None => return Err(CheckpointError::Format { reason: "its metadata has no `format` entry".into() }),
        }
        match metadata.get("format_version") {
            Some(v) if v.parse() == Ok(VERSION) => {}
            Some(v) => return Err(CheckpointError::Version { found: v.clone() }),
            None => return Err(CheckpointError::Version { found: "none".into() }),
        }
        Ok(Checkpoint { tensors, metadata })
    }

    /// Reads and checks a checkpoint file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, CheckpointError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            action: "read",
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes).map_err(|e| e.in_file(path))
    }

    /// The safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, CheckpointError> {
        self.tensors.to_safetensors(&self.metadata)
    }

    /// Writes the file atomically (see [`write_atomic`]).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), CheckpointError> {
        let path = path.as_ref();
        let bytes = self.to_bytes().map_err(|e| e.in_file(path))?;
        write_atomic(path, &bytes)
    }

    /// A metadata entry, or a [`CheckpointError::Corrupt`] naming it.
    pub fn meta(&self, key: &str) -> Result<&str, CheckpointError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| CheckpointError::Corrupt(format!("metadata has no `{key}` entry")))
    }

    /// The user entries (`user.*` in the metadata, without the prefix).
    pub fn user_metadata(&self) -> BTreeMap<String, String> {
        self.metadata.iter().filter_map(|(k, v)| Some((k.strip_prefix("user.")?.to_string(), v.clone()))).collect()
    }
}

/// Writes `bytes` to `path` so that a crash leaves either the old file or the new one: a temporary
/// file next to it is written and `fsync`ed, renamed over `path`, and the folder is `fsync`ed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let io = |action, p: &Path| {
        let path = p.display().to_string();
        move |source| CheckpointError::Io { action, path, source }
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path.file_name().ok_or_else(|| CheckpointError::Io {
        action: "write",
        path: path.display().to_string(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path names no file"),
    })?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = dir.join(tmp_name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp).map_err(io("create", &tmp))?;
        f.write_all(bytes).map_err(io("write", &tmp))?;
        f.sync_all().map_err(io("fsync", &tmp))?;
        drop(f);
        std::fs::rename(&tmp, path).map_err(io("rename into place", path))?;
        // the rename itself is durable once the folder is synced (not possible on every OS)
        if let Ok(d) = std::fs::File::open(&dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Tensors {
        let mut t = Tensors::new();
        t.insert_f64("a.weight", &[2, 3], &[1.0, -2.5, 3.0, f64::MIN_POSITIVE, 1e300, -0.0]);
        t.insert_u64("a.steps", &[1], &[u64::MAX]);
        t.insert_u8("a.status", &[4], &[0, 1, 2, 255]);
        t.insert_f64("empty", &[0, 5], &[]);
        t
    }

    #[test]
    fn tensors_round_trip_bit_exactly_with_metadata() {
        let ck = Checkpoint::new(sample(), BTreeMap::from([("user.env".to_string(), "x".to_string())]));
        let back = Checkpoint::from_bytes(&ck.to_bytes().unwrap()).unwrap();
        assert_eq!(back, ck);
        assert_eq!(back.user_metadata(), BTreeMap::from([("env".to_string(), "x".to_string())]));
        assert_eq!(back.tensors.f64("a.weight", &[2, 3]).unwrap()[3], f64::MIN_POSITIVE);
    }

    #[test]
    fn wrong_shape_dtype_and_missing_names_are_reported() {
        let t = sample();
        assert!(matches!(t.f64("a.weight", &[3, 2]), Err(CheckpointError::Shape { .. })));
        assert!(matches!(t.f64("a.steps", &[1]), Err(CheckpointError::Shape { .. })));
        assert!(matches!(t.u64("nope", &[1]), Err(CheckpointError::MissingTensor { .. })));
        let msg = t.f64("a.weight", &[3, 2]).unwrap_err().to_string();
        assert!(msg.contains("a.weight") && msg.contains("[2, 3]") && msg.contains("[3, 2]"), "{msg}");
    }

    #[test]
    fn other_versions_and_foreign_files_are_refused() {
        let mut ck = Checkpoint::new(sample(), BTreeMap::new());
        ck.metadata.insert("format_version".into(), "99".into());
        let e = Checkpoint::from_bytes(&ck.to_bytes().unwrap()).unwrap_err();
        assert!(matches!(&e, CheckpointError::Version { found } if found == "99"), "{e}");
        let foreign = sample().to_safetensors(&BTreeMap::new()).unwrap();
        assert!(matches!(Checkpoint::from_bytes(&foreign), Err(CheckpointError::Format { .. })));
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("hippo-rl-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.safetensors");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
