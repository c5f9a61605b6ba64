//! End to end: the real `offdyn-server` and `offdyn-client` binaries on loopback.
//!
//! A test cannot use `env!("CARGO_BIN_EXE_...")` for binaries of other packages, so the first
//! test that needs them runs `cargo build -p offdyn-server -p offdyn-client` once (same target
//! directory and profile as this test binary, found from `std::env::current_exe()`:
//! `<target>/<profile>/deps/e2e_client-*`) and uses `<target>/<profile>/offdyn-{server,client}`.
//! Cargo has released its build lock by the time tests run, so the nested build only waits
//! for other builds, and finds everything fresh when `cargo test` already built the
//! workspace. Set `OFFDYN_SERVER_BIN` and `OFFDYN_CLIENT_BIN` to test prebuilt binaries instead.
//!
//! Models are untrained bundles of the `tiny` preset written by
//! `offdyn_models::write_untrained_bundle`: the right shapes, random weights, real inference.

use std::collections::BTreeSet;
use std::ffi::OsStr;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use offdyn_models::{Preset, write_untrained_bundle};
use serde_json::Value;

struct Bins {
    server: PathBuf,
    client: PathBuf,
}

fn bins() -> &'static Bins {
    static BINS: OnceLock<Bins> = OnceLock::new();
    BINS.get_or_init(|| {
        if let (Ok(s), Ok(c)) = (
            std::env::var("OFFDYN_SERVER_BIN"),
            std::env::var("OFFDYN_CLIENT_BIN"),
        ) {
            return Bins {
                server: PathBuf::from(s),
                client: PathBuf::from(c),
            };
        }
        let exe = std::env::current_exe().expect("path of the test binary");
        // <target>/<profile>/deps/e2e_client-HASH
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("test binary lives in <target>/<profile>/deps")
            .to_path_buf();
        let target_dir = profile_dir
            .parent()
            .expect("<target>/<profile>")
            .to_path_buf();
        let profile = match profile_dir.file_name().and_then(|n| n.to_str()) {
            Some("debug") => "dev".to_string(),
            Some(other) => other.to_string(),
            None => "dev".to_string(),
        };
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .args([
                "build",
                "-p",
                "offdyn-server",
                "-p",
                "offdyn-client",
                "--profile",
                &profile,
            ])
            .env("CARGO_TARGET_DIR", &target_dir)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .status()
            .expect("run cargo build");
        assert!(
            status.success(),
            "cargo build -p offdyn-server -p offdyn-client failed"
        );
        let bins = Bins {
            server: profile_dir.join("offdyn-server"),
            client: profile_dir.join("offdyn-client"),
        };
        assert!(
            bins.server.exists() && bins.client.exists(),
            "binaries not found in {}",
            profile_dir.display()
        );
        bins
    })
}

/// A port nothing listens on right now.
/// A loopback port no other test of this process was given: the OS may hand a just-released
/// ephemeral port out again before the first server bound it, and two servers would then race
/// for one port (the loser exits, and its test talks to the other test's server).
fn free_port() -> u16 {
    static GIVEN: Mutex<BTreeSet<u16>> = Mutex::new(BTreeSet::new());
    loop {
        let l = TcpListener::bind("127.0.0.1:0").expect("bind an ephemeral port");
        let port = l.local_addr().expect("local addr").port();
        if GIVEN.lock().unwrap_or_else(|e| e.into_inner()).insert(port) {
            return port;
        }
    }
}

/// Bundles written once per test process.
fn bundles() -> &'static (tempfile::TempDir, PathBuf, PathBuf) {
    static B: OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> = OnceLock::new();
    B.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let hopper = dir.path().join("hopper-foot-friction");
        write_untrained_bundle(&hopper, "hopper-foot-friction", 11, 3, Preset::Tiny, 0)
            .expect("hopper bundle");
        let cheetah = dir.path().join("halfcheetah");
        write_untrained_bundle(&cheetah, "halfcheetah", 17, 6, Preset::Tiny, 1)
            .expect("cheetah bundle");
        (dir, hopper, cheetah)
    })
}

/// A running `offdyn-server`, killed on drop.
struct Server {
    child: Child,
    addr: String,
    metrics: String,
}

impl Server {
    fn start() -> Server {
        let (_, hopper, cheetah) = bundles();
        let (port, mport) = (free_port(), free_port());
        let child = Command::new(&bins().server)
            .arg("--model")
            .arg(format!("hop={}", hopper.display()))
            .arg("--model")
            .arg(format!("cheetah={}", cheetah.display()))
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .args(["--metrics-listen", &format!("127.0.0.1:{mport}")])
            .args(["--log", "warn"])
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start offdyn-server");
        let mut server = Server {
            child,
            addr: format!("127.0.0.1:{port}"),
            metrics: format!("127.0.0.1:{mport}"),
        };
        // The server listens only once every model is loaded and warmed up.
        let deadline = Instant::now() + Duration::from_secs(120);
        while TcpStream::connect(&server.addr).is_err() {
            if let Ok(Some(status)) = server.child.try_wait() {
                panic!("offdyn-server exited during start-up: {status}");
            }
            assert!(
                Instant::now() < deadline,
                "offdyn-server did not listen within 120 s"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        server
    }

    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Sum of `offdyn_requests_total` over every label set, from `/metrics`.
    fn requests_served(&self) -> f64 {
        let Ok(mut s) = TcpStream::connect(&self.metrics) else {
            return 0.0;
        };
        let _ = s.write_all(b"GET /metrics HTTP/1.0\r\nHost: localhost\r\n\r\n");
        let mut body = String::new();
        let _ = s.read_to_string(&mut body);
        body.lines()
            .filter(|l| l.starts_with("offdyn_requests_total"))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `offdyn-client` with `args`, not reading `OFFDYN_SERVER` from the environment.
fn client_command<S: AsRef<OsStr>>(args: &[S]) -> Command {
    let mut c = Command::new(&bins().client);
    c.args(args).env_remove("OFFDYN_SERVER");
    c
}

/// Runs `offdyn-client` with `args` to the end.
fn client<S: AsRef<OsStr>>(args: &[S]) -> Output {
    client_command(args).output().expect("run offdyn-client")
}

/// Starts `offdyn-client` with `args`, its output piped.
fn spawn_client<S: AsRef<OsStr>>(args: &[S]) -> Child {
    client_command(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start offdyn-client")
}

/// `eval --server <server> --model <model> --env <env>`, then `extra`, then (with `out`)
/// `--out <out> --no-progress`.
fn eval_args(
    server: &str,
    model: &str,
    env: &str,
    out: Option<&Path>,
    extra: &[&str],
) -> Vec<String> {
    let mut args: Vec<String> = ["eval", "--server", server, "--model", model, "--env", env]
        .iter()
        .chain(extra)
        .map(|a| a.to_string())
        .collect();
    if let Some(out) = out {
        let out = out.to_str().expect("utf-8 path").to_string();
        args.extend(["--out".to_string(), out, "--no-progress".to_string()]);
    }
    args
}

/// Waits (up to 60 s) until `server` has answered `n` plans.
fn wait_for_requests(server: &Server, n: f64, name: &str) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while server.requests_served() < n {
        assert!(Instant::now() < deadline, "{name} never got {n} requests");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A finished client's standard error.
fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn text(o: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn read_json(path: &Path) -> Value {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn jsonl(path: &Path) -> Vec<Value> {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    t.lines()
        .map(|l| serde_json::from_str(l).expect("JSONL line parses"))
        .collect()
}

#[test]
fn eval_runs_two_episodes_and_writes_the_summary() {
    let server = Server::start();
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    let o = client(&eval_args(
        &server.url(),
        "hop",
        "hopper-foot-friction",
        Some(&run),
        &[
            "--episodes",
            "2",
            "--seeds",
            "0",
            "--concurrency",
            "2",
            "--max-steps",
            "20",
        ],
    ));
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("normalized score"), "{stdout}");

    let s = read_json(&run.join("summary.json"));
    assert_eq!(s["command"], "eval");
    assert_eq!(s["episodes"]["requested"], 2);
    assert_eq!(s["episodes"]["completed"], 2);
    assert_eq!(s["episodes"]["failed"], 0);
    assert_eq!(s["model"]["name"], "hop");
    assert_eq!(s["model"]["obs_dim"], 11);
    assert_eq!(s["model"]["env"], "hopper-foot-friction");
    assert_eq!(s["env"]["name"], "hopper-foot-friction");
    assert_eq!(s["servers"][0], server.url());
    assert_eq!(s["config"]["max_steps"], 20);
    assert!(s["git_revision"].as_str().is_some_and(|r| !r.is_empty()));
    assert_eq!(s["per_seed"][0]["seed"], 0);
    assert_eq!(s["per_seed"][0]["completed"], 2);
    for key in ["return", "normalized_score", "length"] {
        for stat in ["mean", "std", "min", "max"] {
            assert!(
                s[key][stat].as_f64().is_some_and(f64::is_finite),
                "{key}.{stat}: {s}"
            );
        }
    }
    let len = s["length"]["max"].as_f64().expect("length");
    assert!((1.0..=20.0).contains(&len), "episode length {len}");
    assert!(
        s["throughput"]["env_steps_per_s"]
            .as_f64()
            .is_some_and(|v| v > 0.0)
    );
    assert!(
        s["throughput"]["plans_per_s"]
            .as_f64()
            .is_some_and(|v| v > 0.0)
    );
    assert!(
        s["plan_latency"]["p50_ms"]
            .as_f64()
            .is_some_and(|v| v > 0.0)
    );

    let episodes = jsonl(&run.join("episodes.jsonl"));
    assert_eq!(episodes.len(), 2);
    for e in &episodes {
        assert_eq!(e["status"], "ok", "{e}");
        assert!(e["plans"].as_u64().is_some_and(|p| p >= 1), "{e}");
        let r = e["return"].as_f64().expect("return");
        let score = e["normalized_score"].as_f64().expect("score");
        // D4RL hopper: 100 * (r + 20.272305) / (3234.3 + 20.272305).
        assert!(
            (score - 100.0 * (r + 20.272305) / (3234.3 + 20.272305)).abs() < 1e-6,
            "{e}"
        );
    }
    // The two episodes start from different seeded states.
    assert_ne!(episodes[0]["reset_seed"], episodes[1]["reset_seed"]);
    // The summary's statistics are those of the episodes it summarizes (population std).
    for (key, field) in [
        ("return", "return"),
        ("normalized_score", "normalized_score"),
        ("length", "length"),
    ] {
        let xs: Vec<f64> = episodes
            .iter()
            .map(|e| e[field].as_f64().expect("episode value"))
            .collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        let min = xs.iter().copied().fold(f64::INFINITY, f64::min);
        let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for (stat, want) in [("mean", mean), ("std", std), ("min", min), ("max", max)] {
            let got = s[key][stat].as_f64().expect("summary value");
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "{key}.{stat}: {got} vs {want}"
            );
        }
    }
    let seed_mean = s["per_seed"][0]["normalized_score"]["mean"]
        .as_f64()
        .expect("seed mean");
    assert!((seed_mean - s["normalized_score"]["mean"].as_f64().expect("mean")).abs() < 1e-9);
}

#[test]
fn unknown_env_is_refused_before_any_connection() {
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    // Nothing listens on this port: the env must be refused before the client tries it.
    let nowhere = format!("127.0.0.1:{}", free_port());
    let o = client(&eval_args(
        &nowhere,
        "hop",
        "hopper-moon-gravity",
        Some(&run),
        &[],
    ));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let err = stderr(&o);
    assert!(
        err.contains("hopper-moon-gravity") && err.contains("unknown environment"),
        "{err}"
    );
    assert!(
        err.contains("hopper-foot-friction"),
        "the error should list valid names: {err}"
    );
    assert!(!run.join("episodes.jsonl").exists());
}

#[test]
fn mismatched_model_and_env_are_refused_before_any_episode() {
    let server = Server::start();
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    let o = client(&eval_args(
        &server.url(),
        "cheetah",
        "hopper-foot-friction",
        Some(&run),
        &[],
    ));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let err = stderr(&o);
    assert!(
        err.contains("11-dim states") && err.contains("17-dim states"),
        "{err}"
    );
    assert!(!run.join("episodes.jsonl").exists(), "no episode may start");
    assert_eq!(
        server.requests_served(),
        0.0,
        "no Plan call may reach the server"
    );

    let o = client(&eval_args(&server.url(), "nope", "hopper", Some(&run), &[]));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let err = stderr(&o);
    assert!(err.contains("NOT_FOUND") && err.contains("hop"), "{err}");
}

#[test]
fn unreachable_server_is_a_clear_error_within_the_connect_timeout() {
    // Refused connection: immediate.
    let addr = format!("127.0.0.1:{}", free_port());
    let t = Instant::now();
    let o = client(&eval_args(
        &addr,
        "hop",
        "hopper",
        None,
        &["--connect-timeout", "2s"],
    ));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let err = stderr(&o);
    assert!(
        err.contains("cannot reach any planning server") && err.contains(&addr),
        "{err}"
    );
    assert!(
        t.elapsed() < Duration::from_secs(15),
        "took {:?}",
        t.elapsed()
    );

    // A socket that accepts TCP but never speaks HTTP/2: only the connect timeout ends it.
    let silent = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = silent.local_addr().expect("addr").to_string();
    let t = Instant::now();
    let o = client(&[
        "load",
        "--server",
        &addr,
        "--model",
        "hop",
        "--requests",
        "1",
        "--connect-timeout",
        "1s",
    ]);
    let took = t.elapsed();
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let err = stderr(&o);
    assert!(
        err.contains("connect timeout") && err.contains(&addr),
        "{err}"
    );
    assert!(
        took >= Duration::from_secs(1) && took < Duration::from_secs(15),
        "took {took:?}"
    );
}

#[test]
fn stopping_one_of_two_servers_loses_no_episode() {
    let a = Server::start();
    let b = Server::start();
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    let child = spawn_client(&eval_args(
        &format!("{},{}", a.url(), b.url()),
        "cheetah",
        "halfcheetah",
        Some(&run),
        &[
            "--episodes",
            "4",
            "--concurrency",
            "4",
            "--max-steps",
            "400",
        ],
    ));
    // Kill server a once it has answered some plans, while episodes are running on it.
    wait_for_requests(&a, 20.0, "server a");
    let mut a = a;
    a.child.kill().expect("kill server a");
    let _ = a.child.wait();
    let o = child.wait_with_output().expect("client finishes");
    assert!(o.status.success(), "{}", text(&o));
    let s = read_json(&run.join("summary.json"));
    assert_eq!(s["episodes"]["completed"], 4, "{s}");
    assert_eq!(s["episodes"]["failed"], 0, "{s}");
    assert!(
        s["failovers"].as_u64().is_some_and(|f| f >= 1),
        "no episode moved servers: {s}"
    );
    assert!(b.requests_served() > 0.0);
    for e in jsonl(&run.join("episodes.jsonl")) {
        assert_eq!(e["length"], 400, "{e}");
    }
}

#[test]
fn server_dying_mid_run_fails_the_episodes_without_hanging() {
    let mut server = Server::start();
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    let child = spawn_client(&eval_args(
        &server.url(),
        "cheetah",
        "halfcheetah",
        Some(&run),
        &[
            "--episodes",
            "2",
            "--concurrency",
            "2",
            "--max-steps",
            "1000",
            "--retries",
            "3",
        ],
    ));
    wait_for_requests(&server, 10.0, "server");
    server.child.kill().expect("kill server");
    let t = Instant::now();
    let o = child.wait_with_output().expect("client finishes");
    assert!(
        t.elapsed() < Duration::from_secs(30),
        "client took {:?} after the server died",
        t.elapsed()
    );
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    let s = read_json(&run.join("summary.json"));
    assert_eq!(s["episodes"]["failed"], 2, "{s}");
    let episodes = jsonl(&run.join("episodes.jsonl"));
    assert_eq!(episodes.len(), 2);
    for e in episodes {
        assert_eq!(e["status"], "failed", "{e}");
        assert!(
            e["error"]
                .as_str()
                .is_some_and(|m| m.contains("plan failed")),
            "{e}"
        );
        assert!(
            e["length"].as_u64().is_some_and(|l| l > 0 && l < 1000),
            "{e}"
        );
    }
}

#[test]
fn sweep_and_load_write_their_reports() {
    let server = Server::start();
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("sweep");
    let o = client(&[
        "sweep",
        "--server",
        &server.url(),
        "--model",
        "ours=cheetah",
        "--model",
        "again=cheetah",
        "--masses",
        "5,10.5",
        "--episodes",
        "1",
        "--max-steps",
        "5",
        "--source-context",
        "1,-1,0.7",
        "--out",
        run.to_str().expect("utf-8"),
        "--no-progress",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let p = read_json(&run.join("points.json"));
    let points = p["points"].as_array().expect("points");
    assert_eq!(points.len(), 4);
    assert_eq!(points[0]["label"], "ours");
    assert_eq!(points[0]["mass"], 5.0);
    // Below the target mass: the target context; 10.5 kg is halfway from 7 to 14.
    assert_eq!(points[0]["context"], serde_json::json!([1.0, 1.0, 0.0]));
    let mid: Vec<f64> = points[1]["context"]
        .as_array()
        .expect("ctx")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert!(
        (mid[1] - 0.0).abs() < 1e-6 && (mid[2] - 0.35).abs() < 1e-6,
        "{mid:?}"
    );
    assert_eq!(points[1]["env"], "halfcheetah-mass-10.5");
    let png = std::fs::read(run.join("sweep.png")).expect("plot written");
    assert_eq!(&png[1..4], b"PNG");

    let json = out.path().join("load.json");
    let o = client(&[
        "load",
        "--server",
        &server.url(),
        "--model",
        "hop",
        "--concurrency",
        "4",
        "--requests",
        "40",
        "--mode",
        "stream",
        "--json-out",
        json.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let r = read_json(&json);
    assert_eq!(r["requests"], 40);
    assert_eq!(r["by_code"]["OK"], 40);
    for k in ["p50_ms", "p90_ms", "p99_ms", "max_ms"] {
        assert!(
            r["latency_ok"][k].as_f64().is_some_and(|v| v > 0.0),
            "{k}: {r}"
        );
    }
    assert!(String::from_utf8_lossy(&o.stdout).contains("p99"));
}

#[test]
fn eval_runs_on_a_user_variant_from_a_variants_file_and_on_a_family() {
    let server = Server::start();
    let out = tempfile::tempdir().expect("tempdir");
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../envs/examples/odrl-shifts.json");
    let file = file.to_str().expect("utf-8 path");
    let short = ["--episodes", "1", "--seeds", "0", "--max-steps", "20"];
    // A variant of the user's file, through the service.
    let run = out.path().join("user");
    let mut extra = vec!["--variants", file];
    extra.extend(short);
    let o = client(&eval_args(
        &server.url(),
        "hop",
        "hopper-odrl-gravity-0.5",
        Some(&run),
        &extra,
    ));
    assert!(o.status.success(), "{}", text(&o));
    let s = read_json(&run.join("summary.json"));
    assert_eq!(s["env"]["name"], "hopper-odrl-gravity-0.5");
    assert_eq!(s["env"]["kind"], "hopper");
    assert!(s["env"]["edits"].to_string().contains("gravity"), "{s}");
    assert_eq!(s["episodes"]["completed"], 1);
    // The same name without the file is unknown, and said so before any episode.
    let o = client(&eval_args(
        &server.url(),
        "hop",
        "hopper-odrl-gravity-0.5",
        None,
        &short,
    ));
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("hopper-odrl-gravity-0.5"),
        "{}",
        text(&o)
    );
    // A parametric family needs no file.
    let run = out.path().join("family");
    let o = client(&eval_args(
        &server.url(),
        "hop",
        "hopper-gravity-0.5",
        Some(&run),
        &short,
    ));
    assert!(o.status.success(), "{}", text(&o));
    let s = read_json(&run.join("summary.json"));
    assert_eq!(s["env"]["name"], "hopper-gravity-0.5");
    assert_eq!(s["episodes"]["completed"], 1);
}
