//! HDF5 reading and writing on real files: the committed h5py fixtures in D4RL's exact layout
//! (see scripts/fixtures/make_d4rl_fixture.py for their contents), round trips of our own files,
//! byte determinism, atomic writes and each kind of bad input.

use std::path::{Path, PathBuf};

use offdyn_data::{DataError, Dataset, METADATA_ATTR, read_hdf5, read_hdf5_expect, write_hdf5};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("fixtures")
        .join(name)
}

const N: usize = 30;
const OBS: usize = 11;
const ACT: usize = 3;

fn expected_obs(i: usize, j: usize) -> f32 {
    (i as f64 + j as f64 / 100.0) as f32
}

#[test]
fn reads_h5py_d4rl_layout_with_gzip_and_timeouts() {
    let path = fixture("d4rl_tiny.hdf5");
    // The fixture really is gzip-compressed (so the reader is exercised on deflate chunks).
    let raw = hdf5::File::open(&path).expect("open fixture");
    for key in [
        "observations",
        "actions",
        "rewards",
        "terminals",
        "timeouts",
    ] {
        let filters = raw.dataset(key).expect(key).filters();
        assert!(
            filters
                .iter()
                .any(|f| matches!(f, hdf5::filters::Filter::Deflate(_))),
            "{key} not gzip: {filters:?}"
        );
    }
    drop(raw);

    let ds = read_hdf5_expect(&path, OBS, ACT).expect("read fixture");
    assert_eq!((ds.len(), ds.obs_dim, ds.act_dim), (N, OBS, ACT));
    for i in 0..N {
        for j in 0..OBS {
            assert_eq!(ds.obs(i)[j], expected_obs(i, j), "obs[{i},{j}]");
        }
        for k in 0..ACT {
            let want = ((3 * i + k) as f64 / 100.0 - 0.5) as f32;
            assert_eq!(ds.action(i)[k], want, "act[{i},{k}]");
        }
        assert_eq!(ds.rewards[i], (1.0 + i as f64 / 10.0) as f32);
        let last = [9, 21, 29].contains(&i);
        let want_next: Vec<f32> = (0..OBS)
            .map(|j| {
                if last {
                    expected_obs(i, j) + 0.5
                } else {
                    expected_obs(i + 1, j)
                }
            })
            .collect();
        assert_eq!(ds.next_obs(i), &want_next[..], "next_obs[{i}]");
        assert_eq!(ds.terminals[i], i == 9);
        assert_eq!(ds.timeouts[i], i == 21);
    }
    let lens: Vec<usize> = ds.episodes().iter().map(|e| e.len).collect();
    assert_eq!(lens, vec![10, 12, 8]);

    let meta = &ds.metadata["d4rl_metadata"];
    assert_eq!(meta["algorithm"], "SAC", "fixed-length ASCII: {meta}");
    assert_eq!(meta["iteration"], 7);
    assert_eq!(
        meta["policy/nonlinearity"], "relu",
        "variable-length UTF-8: {meta}"
    );
    assert_eq!(
        meta["policy/output_distribution_scale"],
        serde_json::json!([0.5, 0.25])
    );
    assert!(
        meta.get("policy/fc0/weight").is_none(),
        "large arrays are not copied"
    );
}

#[test]
fn derives_missing_next_observations_and_reads_float_flags() {
    let ds = read_hdf5(fixture("d4rl_nonext.hdf5")).expect("read");
    assert_eq!(ds.len(), N);
    assert_eq!(ds.rewards[3], 1.3f32, "rewards stored as (N, 1)");
    assert!(ds.terminals[9] && ds.timeouts[21]);
    for i in 0..N {
        let src = if [9, 21, 29].contains(&i) { i } else { i + 1 };
        assert_eq!(ds.next_obs(i), ds.obs(src), "next_obs[{i}]");
    }
    // The unfinished final run is closed as a timeout; no other flag changes.
    assert!(ds.timeouts[29] && !ds.terminals[29]);
    assert_eq!(ds.timeouts.iter().filter(|&&t| t).count(), 2);
    assert_eq!(ds.metadata["next_observations_derived"], true);
}

fn assert_names(err: &DataError, file: &str, field: &str) {
    let msg = err.to_string();
    assert!(msg.contains(file), "error does not name file {file}: {msg}");
    assert!(
        msg.contains(&format!("`{field}`")),
        "error does not name field {field}: {msg}"
    );
}

#[test]
fn bad_fixture_files_give_errors_naming_file_and_field() {
    let err = read_hdf5(fixture("bad_missing_actions.hdf5")).expect_err("missing");
    assert!(matches!(&err, DataError::MissingField { field, .. } if field == "actions"));
    assert_names(&err, "bad_missing_actions.hdf5", "actions");

    let err = read_hdf5(fixture("bad_len_rewards.hdf5")).expect_err("short rewards");
    assert!(
        matches!(
            &err,
            DataError::LengthMismatch {
                expected: 30,
                found: 29,
                ..
            }
        ),
        "{err}"
    );
    assert_names(&err, "bad_len_rewards.hdf5", "rewards");

    let err = read_hdf5(fixture("bad_nan_obs.hdf5")).expect_err("nan");
    assert!(matches!(&err, DataError::NonFinite { row: 5, col: 2, value, .. } if value.is_nan()));
    assert_names(&err, "bad_nan_obs.hdf5", "observations");

    let err = read_hdf5_expect(fixture("d4rl_tiny.hdf5"), 17, ACT).expect_err("walker dims");
    assert!(
        matches!(
            &err,
            DataError::WrongDim {
                expected: 17,
                found: 11,
                ..
            }
        ),
        "{err}"
    );
    assert_names(&err, "d4rl_tiny.hdf5", "observations");
    let err = read_hdf5_expect(fixture("d4rl_tiny.hdf5"), OBS, 6).expect_err("act dims");
    assert_names(&err, "d4rl_tiny.hdf5", "actions");

    let err = read_hdf5(fixture("no_such_file.hdf5")).expect_err("absent");
    assert!(matches!(err, DataError::Io { .. }), "{err}");
}

/// A small dataset of our own: 2 episodes plus a tail, odd values, metadata.
fn own_dataset(n: usize) -> Dataset {
    let (od, ad) = (4, 2);
    let f = |i: usize| ((i * 7919) % 113) as f32 / 7.0 - 3.0;
    Dataset {
        obs_dim: od,
        act_dim: ad,
        observations: (0..n * od).map(f).collect(),
        actions: (0..n * ad).map(|i| f(i + 5) / 4.0).collect(),
        rewards: (0..n).map(|i| f(i + 11)).collect(),
        next_observations: (0..n * od).map(|i| f(i + od)).collect(),
        terminals: (0..n).map(|i| i == 3).collect(),
        timeouts: (0..n).map(|i| i == 8).collect(),
        metadata: serde_json::json!({
            "env": "hopper", "variant": {"gravity": 0.5}, "seed": 3, "policy": "expert",
            "return_stats": {"mean": 12.5}
        }),
    }
}

#[test]
fn own_files_round_trip_in_d4rl_layout() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("own.hdf5");
    let ds = own_dataset(11);
    write_hdf5(&ds, &path).expect("write");
    assert!(
        !dir.path().join("own.hdf5.tmp").exists(),
        "temporary file left behind"
    );
    assert_eq!(read_hdf5(&path).expect("read"), ds);

    // The layout is D4RL's: bool flags, float32 arrays, (N,) vectors, gzip, JSON attribute.
    let raw = hdf5::File::open(&path).expect("open");
    use hdf5::types::{FloatSize, TypeDescriptor};
    let td = |k: &str| {
        raw.dataset(k)
            .and_then(|d| d.dtype())
            .and_then(|t| t.to_descriptor())
    };
    assert_eq!(td("terminals").expect("dtype"), TypeDescriptor::Boolean);
    assert_eq!(td("timeouts").expect("dtype"), TypeDescriptor::Boolean);
    assert_eq!(
        td("observations").expect("dtype"),
        TypeDescriptor::Float(FloatSize::U4)
    );
    assert_eq!(raw.dataset("rewards").expect("rewards").shape(), vec![11]);
    assert_eq!(
        raw.dataset("next_observations").expect("next").shape(),
        vec![11, 4]
    );
    let filters = raw.dataset("actions").expect("actions").filters();
    assert!(
        filters
            .iter()
            .any(|f| matches!(f, hdf5::filters::Filter::Deflate(_)))
    );
    assert!(raw.attr(METADATA_ATTR).is_ok());

    // Empty datasets round-trip too (no chunking for zero rows).
    let empty = Dataset {
        obs_dim: 4,
        act_dim: 2,
        metadata: serde_json::json!({"note": "empty"}),
        ..Dataset::default()
    };
    let epath = dir.path().join("empty.hdf5");
    write_hdf5(&empty, &epath).expect("write empty");
    assert_eq!(read_hdf5(&epath).expect("read empty"), empty);
}

#[test]
fn same_dataset_gives_same_bytes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ds = own_dataset(40);
    let (a, b) = (dir.path().join("a.hdf5"), dir.path().join("b.hdf5"));
    write_hdf5(&ds, &a).expect("write a");
    // A later write must not differ by any embedded time.
    std::thread::sleep(std::time::Duration::from_millis(1100));
    write_hdf5(&ds, &b).expect("write b");
    let (ba, bb) = (std::fs::read(&a).expect("a"), std::fs::read(&b).expect("b"));
    assert_eq!(ba, bb, "two writes of the same dataset differ");
    // And a different dataset gives different bytes (the comparison can fail).
    let mut other = ds.clone();
    other.rewards[0] += 1.0;
    write_hdf5(&other, &b).expect("write other");
    assert_ne!(ba, std::fs::read(&b).expect("b"));
}

#[test]
fn failed_writes_leave_nothing_behind() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("d.hdf5");
    let good = own_dataset(11);
    write_hdf5(&good, &path).expect("write good");
    let before = std::fs::read(&path).expect("read bytes");

    let mut nan = good.clone();
    nan.observations[9] = f32::NAN;
    let err = write_hdf5(&nan, &path).expect_err("NaN must not be written");
    assert!(
        matches!(&err, DataError::NonFinite { row: 2, col: 1, .. }),
        "{err}"
    );
    assert_names(&err, "d.hdf5", "observations");

    let mut short = good.clone();
    short.timeouts.pop();
    let err = write_hdf5(&short, &path).expect_err("short timeouts");
    assert_names(&err, "d.hdf5", "timeouts");

    assert_eq!(
        std::fs::read(&path).expect("read bytes"),
        before,
        "existing file changed"
    );
    assert!(!dir.path().join("d.hdf5.tmp").exists());

    // A fresh path that fails leaves no file at all.
    let fresh = dir.path().join("fresh.hdf5");
    assert!(write_hdf5(&nan, &fresh).is_err());
    assert!(!fresh.exists() && !dir.path().join("fresh.hdf5.tmp").exists());
    let missing_dir = dir.path().join("no/such/dir/x.hdf5");
    assert!(write_hdf5(&good, &missing_dir).is_err());
    assert!(!dir.path().join("no").exists());
}

#[test]
fn bad_files_written_around_our_validation() {
    // Files a careless writer could produce, made with the hdf5 crate directly.
    let dir = tempfile::tempdir().expect("tempdir");
    let write_raw = |name: &str, f: &dyn Fn(&hdf5::File)| {
        let p = dir.path().join(name);
        let file = hdf5::File::create(&p).expect("create");
        f(&file);
        file.close().expect("close");
        p
    };
    let put = |file: &hdf5::File, key: &str, data: &[f32], shape: &[usize]| {
        file.new_dataset::<f32>()
            .shape(shape)
            .create(key)
            .expect("create")
            .write_raw(data)
            .expect("write");
    };
    let base = |file: &hdf5::File| {
        put(file, "observations", &[0.0; 8], &[4, 2]);
        put(file, "actions", &[0.0; 4], &[4, 1]);
        put(file, "rewards", &[0.0; 4], &[4]);
        put(file, "terminals", &[0.0; 4], &[4]);
    };
    let ok = write_raw("ok.hdf5", &base);
    let ds = read_hdf5(&ok).expect("minimal file without timeouts or next_observations");
    assert!(ds.timeouts[3] && ds.timeouts.iter().filter(|&&t| t).count() == 1);

    let p = write_raw("inf_next.hdf5", &|f| {
        base(f);
        put(
            f,
            "next_observations",
            &[0.0, 0.0, 0.0, f32::INFINITY, 0.0, 0.0, 0.0, 0.0],
            &[4, 2],
        );
    });
    let err = read_hdf5(&p).expect_err("inf");
    assert_names(&err, "inf_next.hdf5", "next_observations");

    let p = write_raw("nan_reward.hdf5", &|f| {
        put(f, "observations", &[0.0; 8], &[4, 2]);
        put(f, "actions", &[0.0; 4], &[4, 1]);
        put(f, "rewards", &[0.0, f32::NAN, 0.0, 0.0], &[4]);
        put(f, "terminals", &[0.0; 4], &[4]);
    });
    assert_names(
        &read_hdf5(&p).expect_err("nan"),
        "nan_reward.hdf5",
        "rewards",
    );

    let p = write_raw("flat_obs.hdf5", &|f| {
        put(f, "observations", &[0.0; 8], &[8]);
        put(f, "actions", &[0.0; 4], &[4, 1]);
        put(f, "rewards", &[0.0; 4], &[4]);
        put(f, "terminals", &[0.0; 4], &[4]);
    });
    let err = read_hdf5(&p).expect_err("rank 1 observations");
    assert!(matches!(err, DataError::BadShape { .. }), "{err}");
    assert_names(&err, "flat_obs.hdf5", "observations");

    let p = write_raw("wide_next.hdf5", &|f| {
        base(f);
        put(f, "next_observations", &[0.0; 12], &[4, 3]);
    });
    assert_names(
        &read_hdf5(&p).expect_err("dim"),
        "wide_next.hdf5",
        "next_observations",
    );

    let p = write_raw("bad_meta.hdf5", &|f| {
        base(f);
        let v: hdf5::types::VarLenUnicode = "{not json".parse().expect("string");
        f.new_attr::<hdf5::types::VarLenUnicode>()
            .shape(())
            .create(METADATA_ATTR)
            .and_then(|a| a.write_scalar(&v))
            .expect("attr");
    });
    let err = read_hdf5(&p).expect_err("bad json");
    assert!(matches!(err, DataError::Metadata { .. }), "{err}");
    assert_names(&err, "bad_meta.hdf5", METADATA_ATTR);
}

#[test]
fn writing_into_a_missing_directory_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no-such-dir").join("d.hdf5");
    let err = write_hdf5(&own_dataset(4), &path).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("does not exist"), "{msg}");
    assert!(msg.contains("no-such-dir"), "{msg}");
    assert!(!path.exists());
}

/// A child process started while an HDF5 file is open inherits its descriptor (the C library
/// opens files without close-on-exec), and with it the file's `flock`, until the child exits.
/// Tests that run `git` on one thread while another writes a dataset hit exactly this: the
/// dataset, renamed into place, then refused to open with "unable to lock file, errno = 11".
/// Our files are replaced only by atomic rename, never written in place, so reads and writes do
/// not take HDF5's advisory lock.
#[test]
fn a_child_holding_an_inherited_descriptor_does_not_block_reading() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("held.hdf5");
    let ds = own_dataset(9);
    write_hdf5(&ds, &path).expect("write");

    // Open with HDF5's default (locking) access, as any other program would, and start a child
    // while the file is open; then close our handle. The child still holds the lock.
    let held = hdf5::File::open_rw(&path).expect("open rw");
    let mut child = std::process::Command::new("sleep")
        .arg("30")
        .spawn()
        .expect("spawn sleep");
    held.close().expect("close");

    let read = read_hdf5(&path);
    let rewritten = write_hdf5(&ds, &path).and_then(|()| read_hdf5(&path));
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(
        read.expect("read while a child holds the old descriptor"),
        ds
    );
    assert_eq!(rewritten.expect("write and read again"), ds);
}

#[test]
fn the_content_hash_follows_the_transitions_not_the_file_bytes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ds = own_dataset(40);
    // Pinned: the hash is a function of the arrays alone, so it is the same on every machine
    // and under every HDF5 library (this value fails if the encoding ever changes).
    assert_eq!(
        ds.content_sha256(),
        "3bb59c98e56a743c0a7cf15b4b05a85590f5bc72b667294d4c2c7a989a367fe9",
        "the content encoding changed; datasets' recorded content hashes would no longer match"
    );
    // The metadata (the collector's revision, say) changes the file's bytes, not the content.
    let (a, b) = (dir.path().join("a.hdf5"), dir.path().join("b.hdf5"));
    write_hdf5(&ds, &a).expect("write a");
    let mut later = ds.clone();
    later.metadata["revision"] = "0123abc".into();
    write_hdf5(&later, &b).expect("write b");
    assert_ne!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let (ra, rb) = (read_hdf5(&a).unwrap(), read_hdf5(&b).unwrap());
    assert_eq!(ra.content_sha256(), ds.content_sha256());
    assert_eq!(rb.content_sha256(), ds.content_sha256());
    // A file written by h5py (another HDF5 library, gzip level and layout) hashes as the same
    // arrays written by us.
    let theirs = read_hdf5(fixture("d4rl_tiny.hdf5")).expect("fixture");
    let ours = dir.path().join("ours.hdf5");
    write_hdf5(&theirs, &ours).expect("rewrite");
    assert_ne!(
        std::fs::read(fixture("d4rl_tiny.hdf5")).unwrap(),
        std::fs::read(&ours).unwrap()
    );
    assert_eq!(
        read_hdf5(&ours).unwrap().content_sha256(),
        theirs.content_sha256()
    );
    // One bit of one value, or one flag, changes it.
    let mut bit = ds.clone();
    bit.observations[17] = f32::from_bits(bit.observations[17].to_bits() ^ 1);
    assert_ne!(bit.content_sha256(), ds.content_sha256());
    let mut flag = ds.clone();
    flag.timeouts[9] = !flag.timeouts[9];
    assert_ne!(flag.content_sha256(), ds.content_sha256());
    // Moving a value from one array to the next is a different dataset too.
    let mut shifted = ds.clone();
    let x = shifted.actions.pop().unwrap();
    shifted.rewards.insert(0, x);
    shifted.rewards.pop();
    assert_ne!(shifted.content_sha256(), ds.content_sha256());
}
