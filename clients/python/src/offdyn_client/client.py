"""The planning service's client: plans as numpy arrays, errors as exceptions."""

from __future__ import annotations

import json
import queue
import threading
from dataclasses import dataclass, field
from typing import Any, Iterator, Optional, Sequence

import grpc
import numpy as np

from ._proto import planner_pb2 as pb
from ._proto import planner_pb2_grpc as pb_grpc

#: The paper's target context ``[return, dynamics score, inverse context] = [1, 1, 0]``: what a
#: request without a context is conditioned on.
TARGET_CONTEXT = (1.0, 1.0, 0.0)

_SAMPLERS = {"ddpm": pb.SAMPLER_DDPM, "ddim": pb.SAMPLER_DDIM}
_CANDIDATE_RULES = {
    "best_dynamics_score": pb.CANDIDATE_RULE_BEST_DYNAMICS_SCORE,
    "mean": pb.CANDIDATE_RULE_MEAN,
}
_KINDS = {
    pb.MODEL_KIND_DIFFUSION_PLANNER: "diffusion_planner",
    pb.MODEL_KIND_VALUE_GUIDED_DIFFUSER: "value_guided_diffuser",
    pb.MODEL_KIND_POLICY: "policy",
}


class PlannerError(Exception):
    """A request the service refused or could not answer.

    ``code`` is the gRPC status (``grpc.StatusCode``, e.g. ``INVALID_ARGUMENT`` for a state of
    the wrong length, ``NOT_FOUND`` for an unknown model, ``UNAUTHENTICATED`` without the
    server's token) and ``message`` the server's explanation.
    """

    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message


@dataclass
class Plan:
    """One planned trajectory."""

    #: The action to execute now, shape ``(act_dim,)``.
    action: np.ndarray
    #: Planned states, shape ``(horizon, obs_dim)``.
    planned_states: np.ndarray
    #: Planned actions, shape ``(horizon, act_dim)``.
    planned_actions: np.ndarray
    #: Name of the model that answered.
    model: str
    #: ``diffusion_planner``, ``value_guided_diffuser`` or ``policy``.
    kind: str
    #: Requests in the batch this one ran in.
    batch_size: int
    #: ``queue_us``, ``inference_us``, ``total_us``.
    timings: dict = field(default_factory=dict)
    #: The request's ``request_id``, echoed.
    request_id: str = ""

    @property
    def horizon(self) -> int:
        """Rows of the planned trajectory."""
        return self.planned_states.shape[0]


@dataclass
class ModelInfo:
    """Static description of a loaded model (``GetModel``)."""

    name: str
    kind: str
    env: str
    obs_dim: int
    act_dim: int
    horizon: int
    default_steps: int
    max_steps: int
    default_guidance: float
    preset: str
    context_set: str
    max_candidates: int
    max_batch: int
    #: Accepted range of each state component (empty arrays: any finite state).
    state_low: np.ndarray
    state_high: np.ndarray
    #: The bundle's provenance (command, config, datasets, git revision, evaluation).
    provenance: dict


def _model_info(m: "pb.ModelInfo") -> ModelInfo:
    try:
        prov = json.loads(m.provenance_json) if m.provenance_json else {}
    except json.JSONDecodeError:
        prov = {"raw": m.provenance_json}
    return ModelInfo(
        name=m.name,
        kind=_KINDS.get(m.kind, "unspecified"),
        env=m.env,
        obs_dim=m.obs_dim,
        act_dim=m.act_dim,
        horizon=m.horizon,
        default_steps=m.default_steps,
        max_steps=m.max_steps,
        default_guidance=m.default_guidance,
        preset=m.preset,
        context_set=m.context_set,
        max_candidates=m.max_candidates,
        max_batch=m.max_batch,
        state_low=np.asarray(m.state_low, dtype=np.float32),
        state_high=np.asarray(m.state_high, dtype=np.float32),
        provenance=prov,
    )


def _plan(r: "pb.PlanResponse") -> Plan:
    h, o, a = r.horizon, r.obs_dim, r.act_dim
    return Plan(
        action=np.asarray(r.action, dtype=np.float32),
        planned_states=np.asarray(r.planned_states, dtype=np.float32).reshape(h, o),
        planned_actions=np.asarray(r.planned_actions, dtype=np.float32).reshape(h, a),
        model=r.model,
        kind=_KINDS.get(r.kind, "unspecified"),
        batch_size=r.batch_size,
        timings={
            "queue_us": r.timings.queue_us,
            "inference_us": r.timings.inference_us,
            "total_us": r.timings.total_us,
        },
        request_id=r.request_id,
    )


def _request(
    model: str,
    state: Sequence[float],
    context: Optional[Sequence[float]],
    overrides: dict,
    request_id: str = "",
) -> "pb.PlanRequest":
    state = np.asarray(state, dtype=np.float64).ravel()
    req = pb.PlanRequest(model=model, state=state.tolist(), request_id=request_id)
    if context is not None:
        c = [float(x) for x in context]
        if len(c) != 3:
            raise ValueError(
                f"context must be [return, dynamics_score, inverse_context], got {len(c)} values"
            )
        req.context.CopyFrom(
            pb.Context(**{"return": c[0], "dynamics_score": c[1], "inverse_context": c[2]})
        )
    ov = _overrides(**overrides)
    if ov is not None:
        req.overrides.CopyFrom(ov)
    return req


def _overrides(
    guidance: Optional[float] = None,
    steps: Optional[int] = None,
    seed: Optional[int] = None,
    candidates: Optional[int] = None,
    sampler: Optional[str] = None,
    ddim_eta: Optional[float] = None,
    warm_start_steps: Optional[int] = None,
    warm_start_shift: Optional[int] = None,
    noise_scale: Optional[float] = None,
    candidate_rule: Optional[str] = None,
) -> Optional["pb.Overrides"]:
    fields: dict[str, Any] = {}
    if guidance is not None:
        fields["guidance_weight"] = float(guidance)
    if steps is not None:
        fields["denoising_steps"] = int(steps)
    if seed is not None:
        fields["seed"] = int(seed)
    if candidates is not None:
        fields["candidates"] = int(candidates)
    if sampler is not None:
        if sampler not in _SAMPLERS:
            raise ValueError(f"sampler must be one of {sorted(_SAMPLERS)}, got {sampler!r}")
        fields["sampler"] = _SAMPLERS[sampler]
    if ddim_eta is not None:
        fields["ddim_eta"] = float(ddim_eta)
    if warm_start_steps is not None:
        fields["warm_start_steps"] = int(warm_start_steps)
    if warm_start_shift is not None:
        fields["warm_start_shift"] = int(warm_start_shift)
    if noise_scale is not None:
        fields["noise_scale"] = float(noise_scale)
    if candidate_rule is not None:
        if candidate_rule not in _CANDIDATE_RULES:
            raise ValueError(
                f"candidate_rule must be one of {sorted(_CANDIDATE_RULES)}, got {candidate_rule!r}"
            )
        fields["candidate_rule"] = _CANDIDATE_RULES[candidate_rule]
    return pb.Overrides(**fields) if fields else None


class PlannerClient:
    """A connection to an ``offdyn-server``.

    ``address`` is ``host:port``; ``token`` is sent as ``authorization: Bearer <token>`` (the
    server's ``--auth-token``); ``tls_ca`` is the path of a PEM CA certificate to connect over
    TLS (the server's ``--tls-cert``). ``timeout`` (seconds) bounds each unary call.
    """

    def __init__(
        self,
        address: str,
        token: Optional[str] = None,
        tls_ca: Optional[str] = None,
        timeout: float = 30.0,
    ):
        if tls_ca is not None:
            with open(tls_ca, "rb") as f:
                creds = grpc.ssl_channel_credentials(root_certificates=f.read())
            self._channel = grpc.secure_channel(address, creds)
        else:
            self._channel = grpc.insecure_channel(address)
        self._stub = pb_grpc.PlannerStub(self._channel)
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self.timeout = timeout

    def close(self) -> None:
        """Close the channel."""
        self._channel.close()

    def __enter__(self) -> "PlannerClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, method, request):
        try:
            return method(request, timeout=self.timeout, metadata=self._metadata)
        except grpc.RpcError as e:
            raise PlannerError(e.code(), e.details() or "") from None

    def plan(
        self,
        model: str,
        state: Sequence[float],
        context: Optional[Sequence[float]] = None,
        **overrides,
    ) -> Plan:
        """Plan once from ``state`` (length ``obs_dim``), conditioned on ``context``
        (``[return, dynamics_score, inverse_context]``; the target context ``[1, 1, 0]`` when
        ``None``). Overrides: ``guidance``, ``steps``, ``seed`` (the same seed, state and context
        give the same plan), ``candidates``, ``sampler`` (``"ddpm"`` or ``"ddim"``),
        ``ddim_eta``, ``noise_scale`` (the noise each reverse step adds, in ``[0, 10]``; 0: every
        step lands on its posterior mean), ``candidate_rule`` (``"best_dynamics_score"`` or
        ``"mean"``: how the ``candidates`` become the plan). Raises :class:`PlannerError` with the server's code and
        message."""
        return _plan(self._call(self._stub.Plan, _request(model, state, context, overrides)))

    def list_models(self) -> list[ModelInfo]:
        """Every model the server loaded."""
        r = self._call(self._stub.ListModels, pb.ListModelsRequest())
        return [_model_info(m) for m in r.models]

    def get_model(self, name: str) -> ModelInfo:
        """One loaded model (``PlannerError`` with ``NOT_FOUND`` if unknown)."""
        return _model_info(self._call(self._stub.GetModel, pb.GetModelRequest(name=name)))

    def stream(self, model: str) -> "PlanSession":
        """A ``PlanStream`` session for one episode: :meth:`PlanSession.step` plans each step,
        optionally warm-started from the previous plan."""
        return PlanSession(self, model)


_CLOSE = object()


class PlanSession:
    """One ``PlanStream``: requests answered in order, one per :meth:`step`. A failed step
    raises :class:`PlannerError` and the stream stays open. Use as a context manager or call
    :meth:`close`."""

    def __init__(self, client: PlannerClient, model: str):
        self.model = model
        self._requests: "queue.Queue[Any]" = queue.Queue()
        self._lock = threading.Lock()
        self._n = 0

        def requests() -> Iterator["pb.PlanRequest"]:
            while True:
                r = self._requests.get()
                if r is _CLOSE:
                    return
                yield r

        self._call = client._stub.PlanStream(requests(), metadata=client._metadata)
        self._responses = iter(self._call)

    def step(
        self,
        state: Sequence[float],
        context: Optional[Sequence[float]] = None,
        **overrides,
    ) -> Plan:
        """Plan from ``state``. Besides :meth:`PlannerClient.plan`'s overrides:
        ``warm_start_steps`` (re-noise the previous plan, shifted by ``warm_start_shift`` rows,
        default 1, to that diffusion step and denoise from there; the first step is cold)."""
        with self._lock:
            self._n += 1
            rid = str(self._n)
            self._requests.put(_request(self.model, state, context, overrides, rid))
            try:
                r = next(self._responses)
            except grpc.RpcError as e:
                raise PlannerError(e.code(), e.details() or "") from None
            except StopIteration:
                raise PlannerError(grpc.StatusCode.UNAVAILABLE, "the stream ended") from None
        if r.WhichOneof("outcome") == "error":
            raise PlannerError(_status(r.error.code), r.error.message)
        return _plan(r.plan)

    def close(self) -> None:
        """End the stream."""
        self._requests.put(_CLOSE)
        self._call.cancel()

    def __enter__(self) -> "PlanSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _status(n: int) -> grpc.StatusCode:
    """The ``grpc.StatusCode`` of a numeric code (``UNKNOWN`` if out of range)."""
    for c in grpc.StatusCode:
        if c.value[0] == n:
            return c
    return grpc.StatusCode.UNKNOWN
