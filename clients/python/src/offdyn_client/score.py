"""D4RL's normalized score, as the offdyn reports compute it."""

# D4RL's reference returns (d4rl/infos.py): (random policy, expert policy), per environment.
_REFERENCE = {
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
    "halfcheetah": (-280.178953, 12135.0),
}


def normalized_score(env: str, episode_return: float) -> float:
    """``100 * (return - random) / (expert - random)`` for ``env`` (``hopper``, ``walker2d``,
    ``halfcheetah``, a variant such as ``halfcheetah-total-mass``, or a Gymnasium id such as
    ``HalfCheetah-v4``)."""
    key = env.lower().split("-")[0]
    if key not in _REFERENCE:
        raise ValueError(f"no D4RL reference returns for {env!r} (known: {sorted(_REFERENCE)})")
    lo, hi = _REFERENCE[key]
    return 100.0 * (episode_return - lo) / (hi - lo)
