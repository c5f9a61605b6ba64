"""Python client of the offdyn planning service (``offdyn.planner.v1.Planner`` over gRPC).

    from offdyn_client import PlannerClient
    client = PlannerClient("127.0.0.1:50051")
    plan = client.plan("default", state)          # plan.action, plan.planned_states, ...
"""

from .client import (
    TARGET_CONTEXT,
    ModelInfo,
    Plan,
    PlannerClient,
    PlannerError,
    PlanSession,
)
from .gym import GymPolicy
from .score import normalized_score

__all__ = [
    "TARGET_CONTEXT",
    "GymPolicy",
    "ModelInfo",
    "Plan",
    "PlannerClient",
    "PlannerError",
    "PlanSession",
    "normalized_score",
]
__version__ = "0.1.0"
