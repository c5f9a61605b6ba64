"""The Python client against a real offdyn-server: plans, errors, streams, a Gymnasium episode."""

import os

import grpc
import numpy as np
import pytest

from offdyn_client import GymPolicy, PlannerClient, PlannerError, normalized_score

from conftest import TOKEN


@pytest.fixture
def client(address):
    with PlannerClient(address) as c:
        yield c


@pytest.fixture
def info(client):
    return client.get_model("default")


def state_of(info, seed=0):
    """A state inside the model's accepted range: its normalizer's mean plus a little noise."""
    mid = (info.state_low + info.state_high) / 2
    return mid + np.random.default_rng(seed).normal(0.0, 0.05, info.obs_dim)


def test_models_are_listed_and_described(client, info):
    names = [m.name for m in client.list_models()]
    assert names == ["default"]
    assert info.kind == "diffusion_planner"
    assert info.env == "halfcheetah-total-mass"
    assert (info.obs_dim, info.act_dim) == (17, 6)
    assert info.state_low.shape == info.state_high.shape == (17,)
    assert np.all(info.state_low < info.state_high)
    assert "git_revision" in info.provenance and "config" in info.provenance


def test_a_plan_has_its_shapes_and_is_the_same_for_the_same_seed(client, info):
    s = state_of(info)
    p = client.plan("default", s, seed=7)
    assert p.action.shape == (info.act_dim,)
    assert p.planned_states.shape == (info.horizon, info.obs_dim)
    assert p.planned_actions.shape == (info.horizon, info.act_dim)
    assert p.kind == "diffusion_planner" and p.model == "default"
    for a in (p.action, p.planned_states, p.planned_actions):
        assert np.all(np.isfinite(a))
    # The first planned state is the given one (inpainted), to float32 precision.
    np.testing.assert_allclose(p.planned_states[0], s.astype(np.float32), rtol=1e-5, atol=1e-5)
    q = client.plan("default", s, seed=7)
    np.testing.assert_array_equal(p.planned_states, q.planned_states)
    np.testing.assert_array_equal(p.action, q.action)
    r = client.plan("default", s, seed=8)
    assert not np.array_equal(p.planned_states, r.planned_states)
    # Overrides and an explicit context reach the server.
    d = client.plan("default", s, [1.0, 1.0, 0.0], seed=7, sampler="ddim", ddim_eta=0.0, steps=5)
    assert np.all(np.isfinite(d.planned_states))
    # The noise scale reaches the server: the same seed at two scales gives two plans.
    quiet = client.plan("default", s, seed=7, noise_scale=0.0)
    loud = client.plan("default", s, seed=7, noise_scale=1.0)
    assert not np.array_equal(quiet.planned_states, loud.planned_states)
    # The candidate rule reaches the server: the mean of 4 candidates is not the best of them.
    best = client.plan("default", s, seed=7, candidates=4, candidate_rule="best_dynamics_score")
    mean = client.plan("default", s, seed=7, candidates=4, candidate_rule="mean")
    assert not np.array_equal(best.planned_states, mean.planned_states)


@pytest.mark.parametrize(
    "call, code, words",
    [
        (lambda c, s: c.plan("default", s[:5]), grpc.StatusCode.INVALID_ARGUMENT, "17"),
        (lambda c, s: c.plan("nope", s), grpc.StatusCode.NOT_FOUND, "nope"),
        (lambda c, s: c.get_model("nope"), grpc.StatusCode.NOT_FOUND, "nope"),
        (
            lambda c, s: c.plan("default", np.where(np.arange(17) == 3, np.nan, s)),
            grpc.StatusCode.INVALID_ARGUMENT,
            "finite",
        ),
        (
            lambda c, s: c.plan("default", np.where(np.arange(17) == 0, 1e38, s)),
            grpc.StatusCode.INVALID_ARGUMENT,
            "accepts state[0] within",
        ),
        (lambda c, s: c.plan("default", s, [9.0, 1.0, 0.0]), grpc.StatusCode.INVALID_ARGUMENT, "return"),
        (lambda c, s: c.plan("default", s, guidance=1e9), grpc.StatusCode.INVALID_ARGUMENT, "guidance"),
        (lambda c, s: c.plan("default", s, steps=100000), grpc.StatusCode.INVALID_ARGUMENT, "steps"),
        (lambda c, s: c.plan("default", s, candidates=100000), grpc.StatusCode.INVALID_ARGUMENT, "candidates"),
        (lambda c, s: c.plan("default", s, ddim_eta=0.5), grpc.StatusCode.INVALID_ARGUMENT, "ddim"),
        (lambda c, s: c.plan("default", s, noise_scale=-1.0), grpc.StatusCode.INVALID_ARGUMENT, "noise_scale"),
    ],
)
def test_each_bad_request_raises_with_its_code(client, info, call, code, words):
    with pytest.raises(PlannerError) as e:
        call(client, state_of(info))
    assert e.value.code == code, e.value
    assert words in e.value.message.lower() or words in e.value.message, e.value.message


def test_bad_arguments_are_refused_before_sending(client, info):
    with pytest.raises(ValueError, match="context"):
        client.plan("default", state_of(info), [1.0, 1.0])
    with pytest.raises(ValueError, match="sampler"):
        client.plan("default", state_of(info), sampler="euler")
    with pytest.raises(ValueError, match="candidate_rule"):
        client.plan("default", state_of(info), candidate_rule="median")


def test_the_token_is_required_and_accepted(token_address, info):
    with PlannerClient(token_address) as c:
        with pytest.raises(PlannerError) as e:
            c.plan("default", state_of(info))
        assert e.value.code == grpc.StatusCode.UNAUTHENTICATED
    with PlannerClient(token_address, token=TOKEN) as c:
        assert c.plan("default", state_of(info), seed=1).action.shape == (6,)


def test_a_stream_of_twenty_warm_started_steps(client, info):
    with client.stream("default") as session:
        s = state_of(info)
        prev = None
        for i in range(20):
            kw = {"seed": i}
            if i > 0:
                kw["warm_start_steps"] = 3
            p = session.step(s, **kw)
            assert p.request_id == str(i + 1)
            assert np.all(np.isfinite(p.planned_states)) and np.all(np.isfinite(p.action))
            # Follow the plan: the next state is the plan's second one.
            prev, s = p, p.planned_states[1]
        assert prev is not None
        # A failed step raises with its code; the stream goes on.
        with pytest.raises(PlannerError) as e:
            session.step(s[:3])
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
        assert session.step(s, seed=1).action.shape == (6,)


def test_a_gymnasium_episode_runs_through_the_service(client):
    if os.environ.get("OFFDYN_REQUIRE_GYM") != "1":
        pytest.importorskip("gymnasium")
        pytest.importorskip("mujoco")
    import gymnasium
    import mujoco

    env = gymnasium.make("HalfCheetah-v4", max_episode_steps=40)
    # The default model's target dynamics: the cheetah's total mass set to 7 (from 14).
    m, d = env.unwrapped.model, env.unwrapped.data
    mujoco.mj_setTotalmass(m, 7.0)
    mujoco.mj_setConst(m, d)
    obs, _ = env.reset(seed=0)
    total, steps = 0.0, 0
    with GymPolicy(client, "default", action_space=env.action_space, seed=0) as policy:
        done = False
        while not done:
            a = policy(obs)
            assert a.shape == env.action_space.shape and np.all(np.isfinite(a))
            assert env.action_space.contains(a)
            obs, r, term, trunc, _ = env.step(a)
            total += float(r)
            steps += 1
            done = term or trunc
    assert steps == 40
    assert np.isfinite(normalized_score("HalfCheetah-v4", total))
