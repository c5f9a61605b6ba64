//! Smoke test: libmujoco from the wheel links and runs.
use mujoco_rs::prelude::*;

#[test]
fn loads_and_steps() {
    let m = MjModel::from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='0.1'/></body></worldbody></mujoco>",
    )
    .unwrap();
    let mut d = m.make_data();
    d.step();
    assert!(d.time() > 0.0);
}
