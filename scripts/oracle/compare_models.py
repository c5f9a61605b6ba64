"""Check that offdyn's MJCF assets compile to the same physics as Gymnasium's v4 assets.

For each of hopper, walker2d and half_cheetah this compiles both XML files with Python
`mujoco==3.17.0`, compares every numeric array of the compiled `MjModel` that bears on the
physics (bit for bit), the physics options, and then steps both models with the same random
controls and checks that the states stay bit-identical. Visual-only data (textures, materials,
lights, cameras, names) is ignored.

Usage: .venv/bin/python scripts/oracle/compare_models.py   (exit status 1 on any difference)
"""

import os
import sys
import tempfile

import gymnasium
import mujoco
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
GYM_ASSETS = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets")
OURS = os.path.join(ROOT, "envs", "assets")
MODELS = ["hopper", "walker2d", "half_cheetah"]

# Prefixes of MjModel fields that do not influence the dynamics.
VISUAL = (
    "name_", "names", "tex_", "mat_", "light_", "cam_", "geom_rgba", "geom_matid", "site_",
    "skin_", "text_", "numeric_", "tuple_", "key_", "mesh_", "hfield_", "paths", "geom_user",
    "body_user", "jnt_user", "actuator_user", "geom_group", "ntex", "nmat", "nlight", "ncam",
    "nnames", "npaths", "nuser", "ntext", "nnumeric", "nsite", "signature", "body_bvh",
    "bvh_", "nbvh", "geom_dataid", "geom_aabb", "geom_rbound", "nsensor", "flex_", "actuator_plugin",
    "narena", "nbuffer", "nstack", "nconmax", "njmax", "nmeshdegmax", "npolygonmax",
)


def numeric_fields(model):
    out = {}
    for name in dir(model):
        if name.startswith("_") or name.startswith(VISUAL):
            continue
        try:
            value = getattr(model, name)
        except Exception:  # noqa: BLE001 - some properties raise for absent features
            continue
        if isinstance(value, np.ndarray) and value.dtype != object:
            out[name] = value
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[name] = np.asarray(value)
    return out


def struct_fields(obj):
    out = {}
    for name in dir(obj):
        if name.startswith("_"):
            continue
        value = getattr(obj, name)
        if isinstance(value, (int, float, np.ndarray)):
            out[name] = np.asarray(value)
    return out


def compare(a, b, what):
    bad = []
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            bad.append(f"{what}.{name}: present in only one model")
            continue
        x, y = a[name], b[name]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            bad.append(f"{what}.{name}: gymnasium {x.ravel()[:12]} vs offdyn {y.ravel()[:12]}")
    return bad


def rollout(model, actions, qpos0, qvel0):
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    data.qvel[:] = qvel0
    mujoco.mj_forward(model, data)
    states = []
    for a in actions:
        data.ctrl[:] = a
        mujoco.mj_step(model, data, nstep=4)
        mujoco.mj_rnePostConstraint(model, data)
        states.append(np.concatenate([data.qpos, data.qvel, data.cfrc_ext.ravel()]))
    return np.array(states)


def main():
    # MuJoCo appends its warnings (settotalmass is deprecated) to MUJOCO_LOG.TXT in the
    # working directory; keep that out of the repo.
    os.chdir(tempfile.mkdtemp(prefix="offdyn-oracle-"))
    failures = []
    for m in MODELS:
        gym_model = mujoco.MjModel.from_xml_path(os.path.join(GYM_ASSETS, f"{m}.xml"))
        our_model = mujoco.MjModel.from_xml_path(os.path.join(OURS, f"{m}.xml"))
        bad = compare(numeric_fields(gym_model), numeric_fields(our_model), m)
        bad += compare(struct_fields(gym_model.opt), struct_fields(our_model.opt), f"{m}.opt")
        bad += compare(
            {k: v for k, v in struct_fields(gym_model.stat).items() if k == "meaninertia"
             or k == "meanmass" or k == "meansize"},
            {k: v for k, v in struct_fields(our_model.stat).items() if k == "meaninertia"
             or k == "meanmass" or k == "meansize"},
            f"{m}.stat",
        )
        rng = np.random.default_rng(7)
        lo, hi = gym_model.actuator_ctrlrange.T
        actions = rng.uniform(lo * 1.2, hi * 1.2, size=(300, gym_model.nu))
        qpos0 = gym_model.qpos0 + rng.uniform(-0.1, 0.1, gym_model.nq)
        qvel0 = rng.normal(0, 0.1, gym_model.nv)
        ra = rollout(gym_model, actions, qpos0, qvel0)
        rb = rollout(our_model, actions, qpos0, qvel0)
        if not np.array_equal(ra, rb):
            step = int(np.argmax(np.any(ra != rb, axis=1)))
            bad.append(f"{m}: trajectories differ from step {step}")
        print(f"{m}: {'OK' if not bad else f'{len(bad)} differences'}")
        failures += bad
    for line in failures:
        print("  " + line)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
