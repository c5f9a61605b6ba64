"""Record Gymnasium v4 runs under offdyn's parameter edits, as the oracle of every edit kind.

Reads the variants of envs/examples/odrl-shifts.json (a user's variants file that uses every
edit kind a variants file adds: gravity, friction_scale, mass_scale, joint_damping,
joint_armature, gear_scale, geom_size_scale, joint_range), applies each variant's edits to
Gymnasium's own model with MuJoCo's Python bindings, independently of offdyn's code, rolls out
fixed actions and writes what Gymnasium returns to envs/tests/fixtures/gymnasium_v4_edits.json,
which envs/tests/oracle_edits.rs replays to 1e-9.

How an edit is applied here (the reading offdyn's ParamEdit documents):
- runtime edits change `env.unwrapped.model` in place (`model.opt.gravity`,
  `model.geom_friction[:, 0]`, `model.body_mass` and `model.body_inertia`, `model.dof_damping`,
  `model.dof_armature`, `model.actuator_gear`, `model.jnt_range` and `model.jnt_limited`),
  then `mujoco.mj_setConst` recomputes the derived constants;
- `geom_size_scale` goes through `mujoco.MjSpec` on Gymnasium's XML (size entries times the
  factor; a `fromto` segment stretched about its midpoint), is compiled, and the compiled model
  replaces the env's model and data before the runtime edits.

Usage (from the repo root, the virtual environment of make_fixtures.py):
  .venv/bin/python scripts/oracle/make_fixtures_edits.py
"""

import json
import os
import tempfile
import warnings

import gymnasium as gym
import mujoco
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
VARIANTS = os.path.join(ROOT, "envs", "examples", "odrl-shifts.json")
OUT = os.path.join(ROOT, "envs", "tests", "fixtures", "gymnasium_v4_edits.json")
GYM_IDS = {"hopper": "Hopper-v4", "walker2d": "Walker2d-v4", "halfcheetah": "HalfCheetah-v4"}
STEPS = 120
SIZE_EDITS = ("geom_size", "geom_size_scale")


def floats(x):
    return [float(v) for v in np.asarray(x, dtype=np.float64).ravel()]


def ids(model, objtype, names, count):
    if names is None:
        return list(range(count))
    out = []
    for n in names:
        i = mujoco.mj_name2id(model, objtype, n)
        if i < 0:
            raise SystemExit(f"no object named {n!r}")
        out.append(i)
    return out


def joint_dofs(model, j):
    n = {mujoco.mjtJoint.mjJNT_FREE: 6, mujoco.mjtJoint.mjJNT_BALL: 3}.get(model.jnt_type[j], 1)
    a = model.jnt_dofadr[j]
    return list(range(a, a + n))


def recompiled(xml_path, base_model, edits):
    """Gymnasium's XML through MjSpec with the size edits applied, compiled."""
    spec = mujoco.MjSpec.from_file(xml_path)
    for e in edits:
        if e["edit"] == "geom_size":
            spec.geom(e["geom"]).size[e["index"]] = e["value"]
        elif e["edit"] == "geom_size_scale":
            s = e["scale"]
            names = e.get("geoms")
            if names is None:
                names = [mujoco.mj_id2name(base_model, mujoco.mjtObj.mjOBJ_GEOM, g)
                         for g in range(base_model.ngeom) if base_model.geom_bodyid[g] != 0]
            for n in names:
                g = spec.geom(n)
                g.size = np.asarray(g.size) * s
                ft = np.array(g.fromto, dtype=np.float64)
                if np.all(np.isfinite(ft)):
                    for k in range(3):
                        a, b = ft[k], ft[k + 3]
                        c = (a + b) / 2.0
                        h = (b - a) / 2.0 * s
                        ft[k], ft[k + 3] = c - h, c + h
                    g.fromto = ft
    return spec.compile()


def apply_runtime(m, e):
    kind = e["edit"]
    if kind == "gravity":
        if "scale" in e:
            m.opt.gravity[:] = m.opt.gravity * e["scale"]
        else:
            m.opt.gravity[:] = e["vector"]
    elif kind == "friction_scale":
        for g in ids(m, mujoco.mjtObj.mjOBJ_GEOM, e.get("geoms"), m.ngeom):
            m.geom_friction[g, 0] *= e["scale"]
    elif kind == "mass_scale":
        for b in ids(m, mujoco.mjtObj.mjOBJ_BODY, e.get("bodies"), m.nbody):
            m.body_mass[b] *= e["scale"]
            m.body_inertia[b] *= e["scale"]
    elif kind in ("joint_damping", "joint_armature"):
        field = m.dof_damping if kind == "joint_damping" else m.dof_armature
        for j in ids(m, mujoco.mjtObj.mjOBJ_JOINT, e.get("joints"), m.njnt):
            for d in joint_dofs(m, j):
                field[d] = e["set"] if "set" in e else field[d] * e["scale"]
    elif kind == "gear_scale":
        for a in ids(m, mujoco.mjtObj.mjOBJ_ACTUATOR, e.get("actuators"), m.nu):
            m.actuator_gear[a] *= e["scale"]
    elif kind == "joint_range":
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, e["joint"])
        m.jnt_range[j] = [e["low"], e["high"]]
        m.jnt_limited[j] = 1
    else:
        raise SystemExit(f"edit kind {kind!r} is not reproduced here")


def make_env(v):
    env = gym.make(GYM_IDS[v["base"]])
    base = env.unwrapped
    edits = v["edits"]
    if any(e["edit"] in SIZE_EDITS for e in edits):
        base.model = recompiled(base.fullpath, base.model, edits)
        base.data = mujoco.MjData(base.model)
    runtime = [e for e in edits if e["edit"] not in SIZE_EDITS]
    for e in runtime:
        apply_runtime(base.model, e)
    if runtime:
        mujoco.mj_setConst(base.model, mujoco.MjData(base.model))
    return env


def episode(env, seed, rng):
    env.reset(seed=seed)
    base = env.unwrapped
    nu = env.action_space.shape[0]
    ep = {"seed": seed, "qpos": floats(base.data.qpos), "qvel": floats(base.data.qvel),
          "actions": [], "obs": [], "rewards": [], "terminated": [], "truncated": []}
    bias = rng.uniform(-0.5, 0.5, size=nu)
    for _ in range(STEPS):
        action = np.asarray(np.round(bias + rng.normal(0.0, 0.4, size=nu), 4), dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        ep["actions"].append(floats(action))
        ep["obs"].append(floats(obs))
        ep["rewards"].append(float(reward))
        ep["terminated"].append(bool(terminated))
        ep["truncated"].append(bool(truncated))
        if terminated or truncated:
            break
    return ep


def model_fields(m):
    return {
        "gravity": floats(m.opt.gravity),
        "geom_friction": floats(m.geom_friction),
        "geom_size": floats(m.geom_size),
        "body_mass": floats(m.body_mass),
        "body_inertia": floats(m.body_inertia),
        "dof_damping": floats(m.dof_damping),
        "dof_armature": floats(m.dof_armature),
        "actuator_gear": floats(m.actuator_gear),
        "jnt_range": floats(m.jnt_range),
        "jnt_limited": [int(x) for x in m.jnt_limited],
    }


def main():
    os.chdir(tempfile.mkdtemp(prefix="offdyn-oracle-"))
    warnings.simplefilter("ignore")
    with open(VARIANTS) as f:
        variants = json.load(f)["variants"]
    fixture = {
        "about": "Written by scripts/oracle/make_fixtures_edits.py; do not edit by hand.",
        "gymnasium": gym.__version__,
        "mujoco": mujoco.__version__,
        "variants": [],
    }
    for i, v in enumerate(variants):
        env = make_env(v)
        rng = np.random.default_rng(1000 + i)
        eps = [episode(env, 200 + 10 * i + k, rng) for k in range(2)]
        fixture["variants"].append({
            "name": v["name"], "base": v["base"], "edits": v["edits"],
            "model": model_fields(env.unwrapped.model), "episodes": eps,
        })
        n = sum(len(e["rewards"]) for e in eps)
        print(f"{v['name']}: {n} steps")
        env.close()
    tmp = OUT + ".partial"
    with open(tmp, "w") as f:
        json.dump(fixture, f, separators=(",", ":"))
        f.write("\n")
    os.replace(tmp, OUT)
    print(f"wrote {OUT} ({os.path.getsize(OUT)} bytes)")


if __name__ == "__main__":
    main()
