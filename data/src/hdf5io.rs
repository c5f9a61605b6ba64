//! Reading and writing datasets in the D4RL HDF5 layout.
//!
//! Layout (as D4RL's files written by h5py): `observations` (N, obs_dim) f32, `actions`
//! (N, act_dim) f32, `rewards` (N,) f32, `terminals` (N,) bool, `timeouts` (N,) bool,
//! `next_observations` (N, obs_dim) f32, all gzip-compressed and chunked along rows. offdyn's
//! metadata is one JSON document in the root attribute [`METADATA_ATTR`] (a UTF-8 string).
//!
//! The reader also accepts real D4RL files: flags stored as floats or integers, rewards as
//! (N, 1), `next_observations` absent (derived, see [`read_hdf5`]), `timeouts` absent (all
//! false), and D4RL's own `metadata/*` datasets (small ones are copied into the JSON metadata
//! under `"d4rl_metadata"`). `infos/*` is ignored.
//!
//! Writing is atomic and deterministic: the file is written to a temporary file beside `path`,
//! synced and renamed over it; on any error the temporary file is removed and `path` is left as
//! it was. Object
//! timestamps are disabled, so the same [`Dataset`] always gives the same bytes.
//!
//! Neither reading nor writing takes HDF5's advisory file lock (`flock`). Files are only ever
//! replaced by rename, so the lock guards nothing here, and it breaks reads: the C library opens
//! files without close-on-exec, so any child process started while a file is open (a `git` run
//! for provenance, a spawned server) inherits the descriptor and holds the lock until it exits,
//! and the next open fails with "unable to lock file, errno = 11".

use std::path::Path;
use std::str::FromStr;

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};

use crate::dataset::{Dataset, check_finite};
use crate::error::{DataError, Result};

/// Name of the root attribute holding offdyn's metadata as a JSON string.
pub const METADATA_ATTR: &str = "offdyn_metadata_json";

/// gzip level of every array (h5py's default for `compression="gzip"`).
const GZIP_LEVEL: u8 = 4;
/// Target bytes per chunk.
const CHUNK_BYTES: usize = 256 * 1024;
/// D4RL `metadata/*` datasets with more elements than this (policy weights) are not copied.
const MAX_METADATA_ELEMS: usize = 64;

fn h5err(path: &Path, field: &str) -> impl FnOnce(hdf5::Error) -> DataError {
    let path = path.to_path_buf();
    let field = field.to_string();
    move |source| DataError::Hdf5 {
        path,
        field,
        source,
    }
}

// ---------------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------------

/// Writes `ds` to `path` in the D4RL layout (gzip), atomically: the dataset is validated first
/// ([`Dataset::validate`]), then written to a temporary file beside `path`
/// (`offdyn_planner::io::write_atomic_with`), synced and renamed over `path`. On any error the
/// temporary file is removed and an existing file at `path` is untouched.
pub fn write_hdf5(ds: &Dataset, path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    ds.validate_at(path)?;
    let json = serde_json::to_string(&ds.metadata).map_err(|source| DataError::Metadata {
        path: path.to_path_buf(),
        field: METADATA_ATTR.into(),
        source,
    })?;
    // HDF5's own error for a missing directory is empty; say what is wrong instead.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        return Err(DataError::Io {
            path: path.to_path_buf(),
            op: "create (its directory does not exist)",
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("no directory {}", dir.display()),
            ),
        });
    }
    let result = offdyn_planner::io::write_atomic_with(
        path,
        |p, source| DataError::Io {
            path: p.to_path_buf(),
            op: "write atomically",
            source,
        },
        |tmp| {
            write_file(ds, &json, path, tmp)?;
            std::fs::File::open(tmp)
                .and_then(|f| f.sync_all())
                .map_err(|source| DataError::Io {
                    path: tmp.to_path_buf(),
                    op: "sync",
                    source,
                })
        },
    );
    if result.is_ok() {
        tracing::debug!(path = %path.display(), transitions = ds.len(), "wrote dataset");
    }
    result
}

fn write_file(ds: &Dataset, json: &str, path: &Path, tmp: &Path) -> Result<()> {
    let file = hdf5::File::with_options()
        .with_fcpl(|p| p.obj_track_times(false))
        .with_fapl(|p| p.file_locking(false))
        .create(tmp)
        .map_err(h5err(path, "<file>"))?;
    let n = ds.len();
    write_array(
        &file,
        path,
        "observations",
        &ds.observations,
        n,
        Some(ds.obs_dim),
    )?;
    write_array(&file, path, "actions", &ds.actions, n, Some(ds.act_dim))?;
    write_array(&file, path, "rewards", &ds.rewards, n, None)?;
    write_array(&file, path, "terminals", &ds.terminals, n, None)?;
    write_array(&file, path, "timeouts", &ds.timeouts, n, None)?;
    write_array(
        &file,
        path,
        "next_observations",
        &ds.next_observations,
        n,
        Some(ds.obs_dim),
    )?;
    let value = VarLenUnicode::from_str(json).map_err(|e| DataError::Hdf5 {
        path: path.to_path_buf(),
        field: METADATA_ATTR.into(),
        source: hdf5::Error::from(e.to_string()),
    })?;
    file.new_attr::<VarLenUnicode>()
        .shape(())
        .create(METADATA_ATTR)
        .and_then(|a| a.write_scalar(&value))
        .map_err(h5err(path, METADATA_ATTR))?;
    file.close().map_err(h5err(path, "<file>"))
}

/// Writes `data` as an `(n,)` (`dim == None`) or `(n, dim)` dataset, gzip-compressed.
fn write_array<T: hdf5::H5Type>(
    file: &hdf5::File,
    path: &Path,
    name: &str,
    data: &[T],
    n: usize,
    dim: Option<usize>,
) -> Result<()> {
    let width = dim.unwrap_or(1);
    let row_bytes = width * std::mem::size_of::<T>();
    let chunk_rows = (CHUNK_BYTES / row_bytes.max(1)).clamp(1, n.max(1));
    let mut builder = file.new_dataset::<T>().obj_track_times(false);
    if n > 0 {
        builder = match dim {
            Some(_) => builder.chunk((chunk_rows, width)),
            None => builder.chunk(chunk_rows),
        }
        .deflate(GZIP_LEVEL);
    }
    let created = match dim {
        Some(d) => builder.shape((n, d)).create(name),
        None => builder.shape(n).create(name),
    };
    created
        .and_then(|d| if n > 0 { d.write_raw(data) } else { Ok(()) })
        .map_err(h5err(path, name))
}

// ---------------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------------

/// Reads a dataset in the D4RL layout (ours or a real D4RL file) and validates it.
///
/// Required keys: `observations`, `actions`, `rewards`, `terminals`. `timeouts` is optional
/// (D4RL v0 files lack it; all false then). If `next_observations` is absent it is derived:
/// within an episode `next_observations[i] = observations[i + 1]`; the last transition of each
/// episode gets a copy of its own observation (its true successor is not in the file), and if
/// that transition carries neither flag (the file's trailing unfinished run) it is marked as a
/// timeout so no learner bootstraps through the placeholder. The metadata then records
/// `"next_observations_derived": true`.
///
/// Errors name the file and field: missing key, wrong rank or zero width, row counts that differ
/// from `observations`, non-numeric element types, NaN or infinity in any float field.
pub fn read_hdf5(path: impl AsRef<Path>) -> Result<Dataset> {
    read_impl(path.as_ref(), None)
}

/// [`read_hdf5`], and additionally fails with [`DataError::WrongDim`] unless the file's
/// observation and action dimensions are `obs_dim` and `act_dim` (checked before the arrays are
/// read).
pub fn read_hdf5_expect(path: impl AsRef<Path>, obs_dim: usize, act_dim: usize) -> Result<Dataset> {
    read_impl(path.as_ref(), Some((obs_dim, act_dim)))
}

fn read_impl(path: &Path, expect: Option<(usize, usize)>) -> Result<Dataset> {
    std::fs::metadata(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        op: "open",
        source,
    })?;
    let file = hdf5::File::with_options()
        .with_fapl(|p| p.file_locking(false))
        .open(path)
        .map_err(h5err(path, "<file>"))?;

    let obs = open(&file, path, "observations")?;
    let act = open(&file, path, "actions")?;
    let rew = open(&file, path, "rewards")?;
    let term = open(&file, path, "terminals")?;
    let tout = optional(&file, path, "timeouts")?;
    let next = optional(&file, path, "next_observations")?;

    let (n, obs_dim) = matrix_shape(path, "observations", &obs)?;
    let (n_act, act_dim) = matrix_shape(path, "actions", &act)?;
    if let Some((eo, ea)) = expect {
        for (field, expected, found) in [("observations", eo, obs_dim), ("actions", ea, act_dim)] {
            if expected != found {
                return Err(DataError::WrongDim {
                    path: path.to_path_buf(),
                    field: field.into(),
                    expected,
                    found,
                });
            }
        }
    }
    check_rows(path, "actions", n_act, n)?;
    check_rows(path, "rewards", vector_len(path, "rewards", &rew)?, n)?;
    check_rows(path, "terminals", vector_len(path, "terminals", &term)?, n)?;
    if let Some(t) = &tout {
        check_rows(path, "timeouts", vector_len(path, "timeouts", t)?, n)?;
    }
    if let Some(nx) = &next {
        let (n_next, next_dim) = matrix_shape(path, "next_observations", nx)?;
        check_rows(path, "next_observations", n_next, n)?;
        if next_dim != obs_dim {
            return Err(DataError::WrongDim {
                path: path.to_path_buf(),
                field: "next_observations".into(),
                expected: obs_dim,
                found: next_dim,
            });
        }
    }

    let observations = read_floats(path, "observations", &obs)?;
    check_finite(path, "observations", &observations, obs_dim)?;
    let actions = read_floats(path, "actions", &act)?;
    let rewards = read_floats(path, "rewards", &rew)?;
    let terminals = read_flags(path, "terminals", &term)?;
    let mut timeouts = match &tout {
        Some(t) => read_flags(path, "timeouts", t)?,
        None => {
            tracing::warn!(path = %path.display(), "no `timeouts` field; treating all as false");
            vec![false; n]
        }
    };
    let mut metadata = read_metadata(&file, path)?;
    let next_observations = match &next {
        Some(nx) => read_floats(path, "next_observations", nx)?,
        None => {
            let derived = derive_next(&observations, obs_dim, &terminals, &mut timeouts);
            if let serde_json::Value::Object(m) = &mut metadata {
                m.insert("next_observations_derived".into(), true.into());
            }
            derived
        }
    };
    let ds = Dataset {
        obs_dim,
        act_dim,
        observations,
        actions,
        rewards,
        next_observations,
        terminals,
        timeouts,
        metadata,
    };
    ds.validate_at(path)?;
    tracing::debug!(path = %path.display(), transitions = n, "read dataset");
    Ok(ds)
}

fn open(file: &hdf5::File, path: &Path, field: &str) -> Result<hdf5::Dataset> {
    optional(file, path, field)?.ok_or_else(|| DataError::MissingField {
        path: path.to_path_buf(),
        field: field.into(),
    })
}

fn optional(file: &hdf5::File, path: &Path, field: &str) -> Result<Option<hdf5::Dataset>> {
    if !file.link_exists(field) {
        return Ok(None);
    }
    file.dataset(field).map(Some).map_err(h5err(path, field))
}

fn matrix_shape(path: &Path, field: &str, d: &hdf5::Dataset) -> Result<(usize, usize)> {
    let shape = d.shape();
    match shape[..] {
        [n, w] if w > 0 => Ok((n, w)),
        _ => Err(DataError::BadShape {
            path: path.to_path_buf(),
            field: field.into(),
            shape,
            why: "expected (N, dim) with dim > 0".into(),
        }),
    }
}

fn vector_len(path: &Path, field: &str, d: &hdf5::Dataset) -> Result<usize> {
    let shape = d.shape();
    match shape[..] {
        [n] | [n, 1] => Ok(n),
        _ => Err(DataError::BadShape {
            path: path.to_path_buf(),
            field: field.into(),
            shape,
            why: "expected (N,) or (N, 1)".into(),
        }),
    }
}

fn check_rows(path: &Path, field: &str, found: usize, expected: usize) -> Result<()> {
    if found == expected {
        Ok(())
    } else {
        Err(DataError::LengthMismatch {
            path: path.to_path_buf(),
            field: field.into(),
            reference: "observations".into(),
            expected,
            found,
        })
    }
}

fn descriptor(path: &Path, field: &str, d: &hdf5::Dataset) -> Result<TypeDescriptor> {
    d.dtype()
        .and_then(|t| t.to_descriptor())
        .map_err(h5err(path, field))
}

fn bad_type(path: &Path, field: &str, td: &TypeDescriptor) -> DataError {
    DataError::BadType {
        path: path.to_path_buf(),
        field: field.into(),
        dtype: format!("{td:?}"),
    }
}

/// Reads a numeric field as f32 (HDF5 converts f64 and integers).
fn read_floats(path: &Path, field: &str, d: &hdf5::Dataset) -> Result<Vec<f32>> {
    match descriptor(path, field, d)? {
        TypeDescriptor::Float(_) | TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) => {
            d.read_raw::<f32>().map_err(h5err(path, field))
        }
        td => Err(bad_type(path, field, &td)),
    }
}

/// Reads a flag field stored as bool, float or integer (non-zero is true).
fn read_flags(path: &Path, field: &str, d: &hdf5::Dataset) -> Result<Vec<bool>> {
    match descriptor(path, field, d)? {
        TypeDescriptor::Boolean => d.read_raw::<bool>().map_err(h5err(path, field)),
        TypeDescriptor::Float(_) => {
            let v = d.read_raw::<f64>().map_err(h5err(path, field))?;
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return Err(DataError::NonFinite {
                    path: path.to_path_buf(),
                    field: field.into(),
                    row: k,
                    col: 0,
                    value: v[k] as f32,
                });
            }
            Ok(v.into_iter().map(|x| x != 0.0).collect())
        }
        TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) => {
            let v = d.read_raw::<i64>().map_err(h5err(path, field))?;
            Ok(v.into_iter().map(|x| x != 0).collect())
        }
        td => Err(bad_type(path, field, &td)),
    }
}

/// `next_observations` for a file without them (see [`read_hdf5`]).
fn derive_next(obs: &[f32], dim: usize, terminals: &[bool], timeouts: &mut [bool]) -> Vec<f32> {
    let n = terminals.len();
    let mut next = vec![0.0f32; obs.len()];
    for i in 0..n {
        let last = terminals[i] || timeouts[i] || i + 1 == n;
        let src = if last { i } else { i + 1 };
        next[i * dim..(i + 1) * dim].copy_from_slice(&obs[src * dim..(src + 1) * dim]);
        if i + 1 == n && !terminals[i] {
            timeouts[i] = true;
        }
    }
    next
}

/// offdyn's JSON attribute (or `{}`), plus D4RL's small `metadata/*` datasets under
/// `"d4rl_metadata"`.
fn read_metadata(file: &hdf5::File, path: &Path) -> Result<serde_json::Value> {
    let mut meta = if file
        .attr_names()
        .map_err(h5err(path, "<attributes>"))?
        .iter()
        .any(|a| a == METADATA_ATTR)
    {
        let attr = file
            .attr(METADATA_ATTR)
            .map_err(h5err(path, METADATA_ATTR))?;
        let s: VarLenUnicode = attr.read_scalar().map_err(h5err(path, METADATA_ATTR))?;
        serde_json::from_str(s.as_str()).map_err(|source| DataError::Metadata {
            path: path.to_path_buf(),
            field: METADATA_ATTR.into(),
            source,
        })?
    } else {
        serde_json::Value::Object(Default::default())
    };
    if file.link_exists("metadata") {
        let group = file.group("metadata").map_err(h5err(path, "metadata"))?;
        let mut d4rl = serde_json::Map::new();
        collect_metadata(&group, path, &mut d4rl)?;
        if !d4rl.is_empty() {
            match &mut meta {
                serde_json::Value::Object(m) => {
                    m.insert("d4rl_metadata".into(), d4rl.into());
                }
                other => {
                    *other = serde_json::json!({ "metadata": other.take(), "d4rl_metadata": d4rl });
                }
            }
        }
    }
    Ok(meta)
}

fn collect_metadata(
    group: &hdf5::Group,
    path: &Path,
    out: &mut serde_json::Map<String, serde_json::Value>,
) -> Result<()> {
    for d in group.datasets().map_err(h5err(path, "metadata"))? {
        let name = d.name();
        let key = name.strip_prefix("/metadata/").unwrap_or(&name).to_string();
        if d.size() > MAX_METADATA_ELEMS {
            tracing::debug!(key, size = d.size(), "skipping large D4RL metadata entry");
            continue;
        }
        if let Some(v) = metadata_value(&d) {
            out.insert(key, v);
        } else {
            tracing::debug!(key, "skipping D4RL metadata entry of unsupported type");
        }
    }
    for g in group.groups().map_err(h5err(path, "metadata"))? {
        collect_metadata(&g, path, out)?;
    }
    Ok(())
}

/// A small metadata dataset as JSON: numbers and bools (scalar or array) and strings.
fn metadata_value(d: &hdf5::Dataset) -> Option<serde_json::Value> {
    use serde_json::Value;
    let td = d.dtype().and_then(|t| t.to_descriptor()).ok()?;
    let one_or_many = |v: Vec<Value>| {
        if d.is_scalar() {
            v.into_iter().next()
        } else {
            Some(Value::Array(v))
        }
    };
    match td {
        TypeDescriptor::Boolean => one_or_many(
            d.read_raw::<bool>()
                .ok()?
                .into_iter()
                .map(Value::from)
                .collect(),
        ),
        TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) => one_or_many(
            d.read_raw::<i64>()
                .ok()?
                .into_iter()
                .map(Value::from)
                .collect(),
        ),
        TypeDescriptor::Float(_) => one_or_many(
            d.read_raw::<f64>()
                .ok()?
                .into_iter()
                .map(|x| serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number))
                .collect(),
        ),
        TypeDescriptor::VarLenUnicode => {
            one_or_many(strings(d.read_raw::<VarLenUnicode>().ok()?, |s| {
                s.as_str().to_string()
            }))
        }
        TypeDescriptor::VarLenAscii => {
            one_or_many(strings(d.read_raw::<VarLenAscii>().ok()?, |s| {
                s.as_str().to_string()
            }))
        }
        TypeDescriptor::FixedAscii(n) if n <= 1024 => {
            one_or_many(strings(d.read_raw::<FixedAscii<1024>>().ok()?, |s| {
                s.as_str().to_string()
            }))
        }
        TypeDescriptor::FixedUnicode(n) if n <= 1024 => {
            one_or_many(strings(d.read_raw::<FixedUnicode<1024>>().ok()?, |s| {
                s.as_str().to_string()
            }))
        }
        _ => None,
    }
}

fn strings<T>(v: Vec<T>, f: impl Fn(&T) -> String) -> Vec<serde_json::Value> {
    v.iter().map(|s| serde_json::Value::String(f(s))).collect()
}
