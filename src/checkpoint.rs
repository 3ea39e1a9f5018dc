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
//! Every file carries a checksum (CRC-32C, in the metadata entry `checksum`) over all its other
//! bytes, and nothing is decoded from a file whose checksum does not match: a flipped bit anywhere
//! (length, header, metadata, any tensor) is refused with [`CheckpointError::Damaged`]. See
//! [`checksum_of`] for exactly what is covered.
//!
//! [`Checkpoint::write`] writes with [`write_atomic`]: a temporary file in the same folder, `fsync`,
//! then a rename over the old file and an `fsync` of the folder. A crash at any point leaves either
//! the old checkpoint or the new one, never a torn file. It also keeps the checkpoint it replaces
//! beside the new one ([`previous_path`]), so that one damaged file never loses a run.

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

/// The `format` entry of every checkpoint's metadata.
pub const FORMAT: &str = "hippo-rl-checkpoint";
/// The format version this crate writes. Version 2 added the checksum; version 1 files (no
/// checksum) are still read, unverified.
pub const VERSION: u32 = 2;
/// The oldest format version this crate reads.
pub const OLDEST_VERSION: u32 = 1;
/// The metadata key of the checksum, whose value is `crc32c:` and 8 lowercase hex digits.
pub const CHECKSUM_KEY: &str = "checksum";
const CHECKSUM_PREFIX: &str = "crc32c:";
const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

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
        "not a readable hippo-rl checkpoint ({reason}); the file may be truncated, damaged or written by another program: use an intact checkpoint (the examples keep the previous one beside it, `checkpoint.prev.safetensors`), or start afresh"
    )]
    Format {
        /// What failed to parse.
        reason: String,
    },
    /// A checkpoint of another format version.
    #[error(
        "format version {found}, but this hippo-rl ({}) reads versions {OLDEST_VERSION} to {VERSION}: load it with the hippo-rl version that wrote it",
        env!("CARGO_PKG_VERSION")
    )]
    Version {
        /// The version found in the file.
        found: String,
    },
    /// The file's checksum does not match its bytes: it changed after it was written (a disk, a
    /// copy or a transfer flipped bits). Nothing was decoded from it.
    #[error(
        "checkpoint {path} is damaged: {problem}, so its bytes changed after it was written (disk, copy or transfer) and nothing was loaded from it. {}",
        match previous {
            Some(p) => format!("The previous checkpoint is kept beside it: resume from {p} (one checkpoint older; with the examples, `--resume {p}`)"),
            None => "No previous checkpoint is kept beside it: restore the file from a copy, or start afresh".to_string(),
        }
    )]
    Damaged {
        /// The file (`<bytes>` when decoded from memory).
        path: String,
        /// What did not match.
        problem: String,
        /// The previous checkpoint kept beside it ([`previous_path`]), when that file exists.
        previous: Option<String>,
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
    /// A model's framework failed while its state was saved or restored (see [`Persist`]).
    #[error("cannot {action} the state of `{prefix}`: {source}")]
    ModelState {
        /// `save` or `restore`.
        action: &'static str,
        /// The tensors' prefix (`policy.`, `value.`).
        prefix: String,
        /// The framework's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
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
    /// A [`CheckpointError::ModelState`] for saving (`save == true`) or restoring the state under
    /// `prefix`.
    pub fn model_state(
        save: bool,
        prefix: &str,
        source: impl Into<Box<dyn std::error::Error + Send + Sync + 'static>>,
    ) -> Self {
        CheckpointError::ModelState {
            action: if save { "save" } else { "restore" },
            prefix: prefix.to_string(),
            source: source.into(),
        }
    }

    /// Attaches the file name to an error about the file's contents.
    pub fn in_file(self, path: &Path) -> Self {
        match self {
            CheckpointError::Damaged { problem, .. } => {
                let prev = previous_path(path);
                let previous = prev.is_file().then(|| prev.display().to_string());
                CheckpointError::Damaged { path: path.display().to_string(), problem, previous }
            }
            e @ (CheckpointError::Io { .. } | CheckpointError::InFile { .. }) => e,
            e => CheckpointError::InFile { path: path.display().to_string(), source: Box::new(e) },
        }
    }
}

/// The values of one tensor.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum TensorData {
    /// 64-bit floats (`F64`).
    F64(Vec<f64>),
    /// 32-bit floats (`F32`): the weights and optimiser moments of `f32` networks.
    F32(Vec<f32>),
    /// 64-bit unsigned integers (`U64`).
    U64(Vec<u64>),
    /// Bytes (`U8`).
    U8(Vec<u8>),
}

impl TensorData {
    fn dtype(&self) -> Dtype {
        match self {
            TensorData::F64(_) => Dtype::F64,
            TensorData::F32(_) => Dtype::F32,
            TensorData::U64(_) => Dtype::U64,
            TensorData::U8(_) => Dtype::U8,
        }
    }

    fn dtype_name(&self) -> &'static str {
        match self {
            TensorData::F64(_) => "F64",
            TensorData::F32(_) => "F32",
            TensorData::U64(_) => "U64",
            TensorData::U8(_) => "U8",
        }
    }

    fn len(&self) -> usize {
        match self {
            TensorData::F64(v) => v.len(),
            TensorData::F32(v) => v.len(),
            TensorData::U64(v) => v.len(),
            TensorData::U8(v) => v.len(),
        }
    }

    fn le_bytes(&self) -> Vec<u8> {
        match self {
            TensorData::F64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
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

    /// Adds an `F32` tensor.
    #[track_caller]
    pub fn insert_f32(&mut self, name: impl Into<String>, shape: &[usize], data: &[f32]) {
        self.insert(name, shape, TensorData::F32(data.to_vec()));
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

    /// The `F32` tensor `name`, which must have exactly `shape`.
    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<&[f32], CheckpointError> {
        match &self.checked(name, shape, "F32")?.data {
            TensorData::F32(v) => Ok(v),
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

    /// Decodes a safetensors file: its tensors (F64, F32, U64 and U8 only) and its metadata.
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
                Dtype::F32 => TensorData::F32(
                    raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect(),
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
    /// Adds the state as tensors named `{prefix}...`. A model whose framework can fail while
    /// reading its state out (a device, a kernel) returns [`CheckpointError::ModelState`]; the
    /// crate's own types never fail.
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError>;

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

    /// Decodes and checks the checksum, the format and the version. Never panics, whatever the
    /// bytes. The `checksum` entry is checked and then left out of [`Checkpoint::metadata`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        verify(bytes)?;
        let (tensors, mut metadata) = Tensors::from_safetensors(bytes)?;
        metadata.remove(CHECKSUM_KEY);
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

    /// The safetensors bytes, with the `checksum` entry (see [`checksum_of`]).
    pub fn to_bytes(&self) -> Result<Vec<u8>, CheckpointError> {
        let mut metadata = self.metadata.clone();
        metadata.insert(CHECKSUM_KEY.into(), checksum_text(0));
        let mut bytes = self.tensors.to_safetensors(&metadata)?;
        let at = checksum_digits(&bytes, &checksum_text(0)).ok_or_else(|| CheckpointError::Format {
            reason: "the checksum entry is not in the header as written".into(),
        })?;
        let digits = format!("{:08x}", checksum_of(&bytes, at));
        bytes[at..at + 8].copy_from_slice(digits.as_bytes());
        Ok(bytes)
    }

    /// Writes the file atomically (see [`write_atomic`]) and keeps the file it replaces as
    /// [`previous_path`]`(path)`: after a crash, or when the newest file turns out damaged, the
    /// previous checkpoint is still there. A file it replaces that does not read as an intact
    /// checkpoint (a damaged one a run was resumed around) is not kept: the kept file stays the
    /// last intact one.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), CheckpointError> {
        let path = path.as_ref();
        let bytes = self.to_bytes().map_err(|e| e.in_file(path))?;
        let old_is_intact = std::fs::read(path).is_ok_and(|old| verify(&old).is_ok());
        let keep = previous_path(path);
        write_atomic_keeping(path, &bytes, old_is_intact.then_some(keep.as_path()))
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

/// Where [`Checkpoint::write`] keeps the checkpoint it replaced: `run/checkpoint.safetensors` keeps
/// `run/checkpoint.prev.safetensors` (a name without an extension gets `.prev`).
pub fn previous_path(path: &Path) -> std::path::PathBuf {
    let stem = path.file_stem().unwrap_or_default();
    let mut name = stem.to_os_string();
    name.push(".prev");
    if let Some(ext) = path.extension() {
        name.push(".");
        name.push(ext);
    }
    path.with_file_name(name)
}

/// The CRC-32C (Castagnoli, the iSCSI polynomial) of a checkpoint file's bytes with the 8 hex digits
/// of its own checksum entry, at `digits..digits + 8`, read as `00000000`: everything else is
/// covered, the 8-byte header length, the header JSON with every metadata entry, and every tensor
/// byte. CRC-32C detects every change of up to 3 bits in files below 256 MiB (its Hamming
/// distance is 4 up to 2^31 bits) and any other change with probability 1 - 2^-32.
///
/// To check a file elsewhere (Python, say): read the `checksum` entry of the metadata
/// (`crc32c:` and 8 hex digits), find `"checksum":"crc32c:` in the header JSON, set the 8 digits
/// after it to ASCII `0`s, and compute the CRC-32C of the whole file.
pub fn checksum_of(bytes: &[u8], digits: usize) -> u32 {
    let mut d = CRC32C.digest();
    d.update(&bytes[..digits]);
    d.update(b"00000000");
    d.update(&bytes[digits + 8..]);
    d.finalize()
}

fn checksum_text(crc: u32) -> String {
    format!("{CHECKSUM_PREFIX}{crc:08x}")
}

fn damaged(problem: String) -> CheckpointError {
    CheckpointError::Damaged { path: "<bytes>".into(), problem, previous: None }
}

/// The offset of the 8 digits of the entry `"checksum":"VALUE"` in the header JSON, when it
/// occurs there exactly once.
fn checksum_digits(bytes: &[u8], value: &str) -> Option<usize> {
    let n = usize::try_from(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?)).ok()?;
    let header = bytes.get(8..8usize.checked_add(n)?)?;
    let needle = format!("\"{CHECKSUM_KEY}\":\"{value}\"");
    let needle = needle.as_bytes();
    let mut hits = header.windows(needle.len()).enumerate().filter(|(_, w)| *w == needle).map(|(i, _)| i);
    let first = hits.next()?;
    if hits.next().is_some() {
        return None;
    }
    // the 8 digits end just before the needle's closing quote; the header starts at byte 8
    let closing_quote = 8 + first + needle.len() - 1;
    Some(closing_quote - 8)
}

/// The checks of [`Checkpoint::from_bytes`] that need only the header and the raw bytes: the
/// checksum first (whatever the version says: a flipped bit in the version is damage, not another
/// version), then the format and the version. No tensor is decoded.
fn verify(bytes: &[u8]) -> Result<(), CheckpointError> {
    let (_, header) =
        SafeTensors::read_metadata(bytes).map_err(|e| CheckpointError::Format { reason: e.to_string() })?;
    let meta = header.metadata().clone().unwrap_or_default();
    let stored = meta.get(CHECKSUM_KEY);
    if let Some(stored) = stored {
        verify_checksum(bytes, stored)?;
    }
    match meta.get("format") {
        Some(f) if f == FORMAT => {}
        Some(f) => return Err(CheckpointError::Format { reason: format!("its format is `{f}`, not `{FORMAT}`") }),
        None => return Err(CheckpointError::Format { reason: "its metadata has no `format` entry".into() }),
    }
    let version = match meta.get("format_version") {
        Some(v) => match v.parse::<u32>() {
            Ok(n) if (OLDEST_VERSION..=VERSION).contains(&n) => n,
            _ => return Err(CheckpointError::Version { found: v.clone() }),
        },
        None => return Err(CheckpointError::Version { found: "none".into() }),
    };
    if stored.is_none() && version >= 2 {
        return Err(damaged(format!("it has no `{CHECKSUM_KEY}` entry (format version {version} always has one)")));
    }
    // version 1 was written before checksums: read unverified
    Ok(())
}

fn verify_checksum(bytes: &[u8], stored: &str) -> Result<(), CheckpointError> {
    let well_formed = stored.len() == CHECKSUM_PREFIX.len() + 8
        && stored.starts_with(CHECKSUM_PREFIX)
        && stored[CHECKSUM_PREFIX.len()..].bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
    if !well_formed {
        return Err(damaged(format!("its checksum entry `{stored}` is not `{CHECKSUM_PREFIX}` and 8 hex digits")));
    }
    let at = checksum_digits(bytes, stored)
        .ok_or_else(|| damaged("its checksum entry is not in the header as this crate writes it".into()))?;
    let computed = checksum_text(checksum_of(bytes, at));
    if computed != stored {
        return Err(damaged(format!("its checksum says {stored} but its bytes give {computed}")));
    }
    Ok(())
}

/// Writes `bytes` to `path` so that a crash leaves either the old file or the new one: a temporary
/// file next to it is written and `fsync`ed, renamed over `path`, and the folder is `fsync`ed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    write_atomic_keeping(path, bytes, None)
}

/// [`write_atomic`], and when `keep` is given and `path` exists, the old file is first made
/// `keep` (a hard link, or a copy where links are not possible, renamed into place), so that
/// `path` exists at every moment and `keep` is the file `path` was before.
pub fn write_atomic_keeping(path: &Path, bytes: &[u8], keep: Option<&Path>) -> Result<(), CheckpointError> {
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
        if let Some(keep) = keep.filter(|_| path.is_file()) {
            let mut kept_name = std::ffi::OsString::from(".");
            kept_name.push(keep.file_name().unwrap_or_default());
            kept_name.push(format!(".tmp-{}", std::process::id()));
            let kept_tmp = keep.with_file_name(kept_name);
            let _ = std::fs::remove_file(&kept_tmp);
            if std::fs::hard_link(path, &kept_tmp).is_err() {
                std::fs::copy(path, &kept_tmp).map_err(io("copy", &kept_tmp))?;
                std::fs::File::open(&kept_tmp).and_then(|f| f.sync_all()).map_err(io("fsync", &kept_tmp))?;
            }
            std::fs::rename(&kept_tmp, keep).map_err(io("rename into place", keep))?;
        }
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

    #[test]
    fn the_checksum_covers_every_byte_and_is_left_out_of_the_metadata() {
        let ck = Checkpoint::new(sample(), BTreeMap::new());
        let bytes = ck.to_bytes().unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let stored = header.metadata().clone().unwrap()[CHECKSUM_KEY].clone();
        let at = checksum_digits(&bytes, &stored).unwrap();
        assert_eq!(&bytes[at..at + 8], &stored.as_bytes()[CHECKSUM_PREFIX.len()..]);
        assert_eq!(stored, checksum_text(checksum_of(&bytes, at)));
        assert!(!Checkpoint::from_bytes(&bytes).unwrap().metadata.contains_key(CHECKSUM_KEY));
        // every single-bit flip of this small file is refused
        let mut refused = 0;
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(Checkpoint::from_bytes(&b).is_err(), "bit {bit} flipped still loads");
            refused += 1;
        }
        assert_eq!(refused, bytes.len() * 8);
    }

    #[test]
    fn version_1_without_checksum_is_read_and_version_2_without_one_is_damaged() {
        let mut meta = BTreeMap::from([("format".to_string(), FORMAT.to_string())]);
        meta.insert("format_version".into(), "1".into());
        let v1 = sample().to_safetensors(&meta).unwrap();
        assert_eq!(Checkpoint::from_bytes(&v1).unwrap().tensors, sample());
        meta.insert("format_version".into(), "2".into());
        let v2 = sample().to_safetensors(&meta).unwrap();
        let e = Checkpoint::from_bytes(&v2).unwrap_err();
        assert!(
            matches!(&e, CheckpointError::Damaged { problem, .. } if problem.contains("no `checksum` entry")),
            "{e}"
        );
    }

    #[test]
    fn write_keeps_the_previous_file_and_the_error_names_it() {
        assert_eq!(
            previous_path(Path::new("run/checkpoint.safetensors")),
            Path::new("run/checkpoint.prev.safetensors")
        );
        assert_eq!(previous_path(Path::new("ck")), Path::new("ck.prev"));
        let dir = std::env::temp_dir().join(format!("hippo-rl-keep-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.safetensors");
        let first = Checkpoint::new(sample(), BTreeMap::from([("user.n".to_string(), "1".to_string())]));
        let second = Checkpoint::new(sample(), BTreeMap::from([("user.n".to_string(), "2".to_string())]));
        first.write(&path).unwrap();
        assert!(!previous_path(&path).exists(), "nothing to keep on the first write");
        second.write(&path).unwrap();
        assert_eq!(Checkpoint::read(&path).unwrap(), second);
        assert_eq!(Checkpoint::read(previous_path(&path)).unwrap(), first);
        let mut b = std::fs::read(&path).unwrap();
        let last = b.len() - 1;
        b[last] ^= 4;
        std::fs::write(&path, &b).unwrap();
        let e = Checkpoint::read(&path).unwrap_err();
        let msg = e.to_string();
        let prev = previous_path(&path).display().to_string();
        assert!(matches!(&e, CheckpointError::Damaged { previous: Some(p), .. } if *p == prev), "{e}");
        assert!(msg.contains(&path.display().to_string()) && msg.contains("damaged") && msg.contains(&prev), "{msg}");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "no temporary file is left: {names:?}");
        // writing over the damaged file keeps the intact previous one, not the damaged one
        let third = Checkpoint::new(sample(), BTreeMap::from([("user.n".to_string(), "3".to_string())]));
        third.write(&path).unwrap();
        assert_eq!(Checkpoint::read(&path).unwrap(), third);
        assert_eq!(Checkpoint::read(previous_path(&path)).unwrap(), first);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
