//! Points averaged over seeds; a page and a PNG from snapshot curves.

use super::*;

/// Points of several seeds at one update count average their scores and CPU-seconds, and
/// the standard error is over the seeds.
#[test]
fn seed_points_average_into_one_point() {
    let mut m = BTreeMap::new();
    m.insert(
        10,
        vec![
            SeedPoint {
                seed: 0,
                updates: 10,
                cpu_s: 100.0,
                score: 40.0,
            },
            SeedPoint {
                seed: 1,
                updates: 10,
                cpu_s: 110.0,
                score: 60.0,
            },
        ],
    );
    m.insert(
        5,
        vec![SeedPoint {
            seed: 0,
            updates: 5,
            cpu_s: 50.0,
            score: 20.0,
        }],
    );
    let p = points(&m);
    assert_eq!(p.len(), 2);
    assert_eq!((p[0].updates, p[0].seeds, p[0].sem), (5, 1, 0.0));
    assert_eq!((p[1].cpu_s, p[1].mean), (105.0, 50.0));
    // Sample std of (40, 60) is 14.14; over sqrt(2): 10.
    assert!((p[1].sem - 10.0).abs() < 1e-12);
}

/// A snapshot directory is read into per-seed points and a page with a PNG per setting.
#[test]
fn snapshot_curves_make_a_page_and_a_png() {
    let tmp = tempfile::tempdir().unwrap();
    for (seed, score) in [(0, 30.0), (1, 50.0)] {
        let d = tmp
            .path()
            .join("curves/hopper-foot-friction/ours")
            .join(format!("seed{seed}"));
        std::fs::create_dir_all(&d).unwrap();
        let pts = serde_json::json!({"config": {}, "points": [
            {"updates": 4000, "train_cpu_s": 80.0 + seed as f64, "resumed_at": 0, "normalized_mean": score, "normalized_std": 5.0, "episodes": 30},
            {"updates": 8000, "train_cpu_s": 160.0, "resumed_at": 0, "normalized_mean": score + 10.0, "normalized_std": 5.0, "episodes": 30}
        ]});
        std::fs::write(d.join("points.json"), pts.to_string()).unwrap();
    }
    let out = tmp.path().join("docs/curves.md");
    write(&CurvesOptions {
        snapshots: Some(tmp.path().join("curves")),
        grid_runs: vec![],
        table1: tmp.path().join("absent.json"),
        out: out.clone(),
    })
    .unwrap();
    let page = std::fs::read_to_string(&out).unwrap();
    assert!(
        page.contains("| ours | 4000 | 80 | 40.0 ± 10.0 | 2 | 30.0, 50.0 |"),
        "{page}"
    );
    assert!(
        page.contains("| ours | 8000 | 160 | 50.0 ± 10.0 | 2 |"),
        "{page}"
    );
    let png = tmp.path().join("docs/curves/hopper-foot-friction.png");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    let json: serde_json::Value = read_json(&tmp.path().join("docs/curves/curves.json")).unwrap();
    assert_eq!(
        json["hopper-foot-friction"]["methods"]["ours"][1]["updates"],
        8000
    );

    // A point without its CPU-seconds is an error naming the file.
    let bad = tmp.path().join("curves/hopper-foot-friction/ours/seed2");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(
        bad.join("points.json"),
        r#"{"points": [{"updates": 1, "train_cpu_s": null, "normalized_mean": 1.0}]}"#,
    )
    .unwrap();
    let e = write(&CurvesOptions {
        snapshots: Some(tmp.path().join("curves")),
        grid_runs: vec![],
        table1: tmp.path().join("absent.json"),
        out,
    })
    .unwrap_err();
    assert!(e.chain().contains("seed2"), "{}", e.chain());

    // One point per training seed: a second source of the same seed and count is dropped.
    let mut c = Curves::new();
    for score in [1.0, 2.0] {
        add(
            &mut c,
            "s",
            "m",
            SeedPoint {
                seed: 0,
                updates: 4,
                cpu_s: 1.0,
                score,
            },
        );
    }
    assert_eq!(c[&("s".into(), "m".into())][&4].len(), 1);
    assert_eq!(c[&("s".into(), "m".into())][&4][0].score, 1.0);
}
