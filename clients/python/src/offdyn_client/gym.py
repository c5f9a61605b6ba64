"""Gymnasium glue: the planning service as an ``obs -> action`` policy."""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .client import PlannerClient, PlanSession


class GymPolicy:
    """A callable ``obs -> action`` for a Gymnasium environment, planning every step through
    the service over one ``PlanStream`` (call :meth:`reset` at each episode's start).

    ``context`` defaults to the target context ``[1, 1, 0]``; ``warm_start_steps`` warm-starts
    each plan from the previous one; other keyword arguments are the plan overrides of
    :meth:`PlannerClient.plan` (e.g. ``seed``). With ``action_space`` (a
    ``gymnasium.spaces.Box``) actions are clipped into it and cast to its dtype.
    """

    def __init__(
        self,
        client: PlannerClient,
        model: str,
        context: Optional[Sequence[float]] = None,
        action_space=None,
        warm_start_steps: Optional[int] = None,
        **overrides,
    ):
        self.client = client
        self.model = model
        self.context = context
        self.action_space = action_space
        self.warm_start_steps = warm_start_steps
        self.overrides = overrides
        self._session: Optional[PlanSession] = None
        self._steps = 0
        #: The last plan (its trajectory, timings and batch size).
        self.last_plan = None

    def reset(self) -> None:
        """Start a new episode: a new stream, so the first plan is cold."""
        self.close()
        self._session = self.client.stream(self.model)
        self._steps = 0

    def __call__(self, obs) -> np.ndarray:
        if self._session is None:
            self.reset()
        ov = dict(self.overrides)
        if self.warm_start_steps is not None and self._steps > 0:
            ov["warm_start_steps"] = self.warm_start_steps
        plan = self._session.step(obs, self.context, **ov)
        self._steps += 1
        self.last_plan = plan
        action = plan.action
        if self.action_space is not None:
            action = np.clip(action, self.action_space.low, self.action_space.high).astype(
                self.action_space.dtype
            )
        return action

    def close(self) -> None:
        """End the current stream."""
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> "GymPolicy":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
