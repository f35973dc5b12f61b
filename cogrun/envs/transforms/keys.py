"""The ``SafetyCoordinator``'s keys and what it holds through one env step: the keys it reads and
writes (:class:`CoordinatorKeys`, renamed by ``set_keys``), their specs, their values at a reset
and at the end of a step (:func:`step_values`, the one place that makes them), the tally of
the fast sub-steps' decisions (:class:`Tally`), the rational policy's fast-loop methods and
the per-step state."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from cogrun.checks import renamed_keys
from cogrun.envs.scalars import flag, scalar

__all__ = ["REWARD_TERM", "CoordinatorKeys", "Tally", "step_values"]

REWARD_TERM = ("reward_terms", "rational_activation")
_NP_FLOATS = {torch.float32: np.float32, torch.float64: np.float64, torch.float16: np.float16}


@dataclass
class CoordinatorKeys:
    """The keys a :class:`~cogrun.envs.SafetyCoordinator` reads and writes, by name: rename
    any of them with ``coordinator.set_keys(name=key)`` (TorchRL's losses name theirs the same
    way). Read: ``safety_state`` (y, checked against S), ``state`` (the Rational-Agent's
    input), ``action`` (the learning action; without sub-steps the applied one is written back
    there). Written under ``next`` at every step (:meth:`written`, the coordinator's
    ``out_keys``): ``rational``, ``rational_fraction``, ``fault``, ``emergency``,
    ``action_learning``, ``action_applied``, ``reward_term`` (ξ₄'s term, added to ``reward``)
    and, with a :class:`~cogrun.envs.StallTrigger`, ``stall`` and ``stall_fraction``.

    Examples:
        >>> keys = CoordinatorKeys(rational=("coordinator", "rational"))
        >>> keys.written(stall=False)[:2]
        [('coordinator', 'rational'), 'rational_fraction']
    """

    safety_state: NestedKey = "safety_state"
    state: NestedKey = "state"
    action: NestedKey = "action"
    reward: NestedKey = "reward"
    rational: NestedKey = "rational"
    rational_fraction: NestedKey = "rational_fraction"
    fault: NestedKey = "fault"
    emergency: NestedKey = "emergency"
    action_learning: NestedKey = "action_learning"
    action_applied: NestedKey = "action_applied"
    reward_term: NestedKey = REWARD_TERM
    stall: NestedKey = "stall"  # these two with a StallTrigger only
    stall_fraction: NestedKey = "stall_fraction"

    def written(self, stall: bool) -> list[NestedKey]:
        """The keys written at every step, in this order (the two stall keys with ``stall``)."""
        names = _WRITTEN if stall else _WRITTEN[:-2]
        return [getattr(self, name) for name in names]

    def renamed(self, **keys: NestedKey) -> CoordinatorKeys:
        """A copy with ``keys`` renamed; an unknown name, or two keys the same, is an error
        that names them."""
        return renamed_keys(self, "SafetyCoordinator", **keys)


_WRITTEN = ("rational", "rational_fraction", "fault", "emergency", "action_learning",
            "action_applied", "reward_term", "stall", "stall_fraction")


class _PolicyCalls(NamedTuple):
    """A rational policy's fast-loop methods (None where it has none)."""

    policy: Any
    control: Callable | None
    activate: Callable | None
    numpy: bool  # control() takes one numpy state (numpy_control)


@dataclass(slots=True)
class Tally:
    """The decisions of one env step's fast sub-steps, added up: how many sub-steps (``n``),
    in how many the Rational-Agent acted (``rational``) or held control for a stall alone
    (``stall``), the sum of the applied actions, and whether any had a fault or an emergency.
    One robot's are plain numbers (the fast loop's), a batch's are tensors; :meth:`add` is the
    same for both."""

    n: Any
    rational: Any
    stall: Any
    applied: Any
    fault: Any
    emergency: Any

    @classmethod
    def like(cls, rational: Any, applied: Any) -> Tally:
        """Zeros shaped like one sub-step's ``rational`` flag(s) and ``applied`` action."""
        if isinstance(rational, torch.Tensor):
            def count() -> torch.Tensor:
                return torch.zeros_like(rational, dtype=torch.long)
            return cls(count(), count(), count(), torch.zeros_like(applied),
                       torch.zeros_like(rational), torch.zeros_like(rational))
        return cls(0, 0, 0, np.zeros(np.shape(applied)), False, False)

    def add(self, applied: Any, rational: Any, fault: Any, emergency: Any, stall: Any) -> None:
        """One sub-step's decision (a flag counts 1 where it is set)."""
        self.n += 1
        self.rational += rational
        self.stall += stall
        self.applied += applied
        self.fault |= fault
        self.emergency |= emergency


def step_values(keys: CoordinatorKeys, tally: Tally, proposed: torch.Tensor, stall: bool
                ) -> tuple[dict[NestedKey, torch.Tensor], Any]:
    """The coordinator's keys at the end of an env step, from its :class:`Tally` and the
    learning action ``proposed``, and where the Rational-Agent acted (a bool, or a batch's
    tensor). One robot's come from plain numbers in few tensor ops (each costs microseconds,
    :mod:`cogrun.envs.scalars`); a batch's are its tensors reshaped to ``[..., 1]``."""
    if isinstance(tally.n, int):
        n, rational = max(tally.n, 1), tally.rational > 0
        applied = tally.applied / n
        np_dtype = _NP_FLOATS.get(proposed.dtype)
        out = {keys.rational: flag(rational), keys.rational_fraction: scalar(tally.rational / n),
               keys.fault: flag(tally.fault), keys.emergency: flag(tally.emergency),
               keys.reward_term: scalar(-float(rational)),
               keys.action_learning: proposed.clone(),
               keys.action_applied: (torch.from_numpy(applied.astype(np_dtype)) if np_dtype
                                     else torch.from_numpy(applied).to(proposed.dtype)
                                     ).reshape(proposed.shape)}
        if stall:
            out[keys.stall] = flag(tally.stall > 0)
            out[keys.stall_fraction] = scalar(tally.stall / n)
        return out, rational
    n = tally.n.clamp_min(1)
    rational = tally.rational > 0
    shape = (*rational.shape, 1)
    applied = tally.applied / n.unsqueeze(-1).to(tally.applied.dtype)
    out = {keys.rational: rational.reshape(shape),
           keys.rational_fraction: (tally.rational.to(torch.float32) / n).reshape(shape),
           keys.fault: tally.fault.reshape(shape), keys.emergency: tally.emergency.reshape(shape),
           keys.reward_term: -rational.to(torch.float32).reshape(shape),
           keys.action_learning: proposed.clone(),
           keys.action_applied: applied.to(proposed.dtype).reshape(proposed.shape)}
    if stall:
        out[keys.stall] = (tally.stall > 0).reshape(shape)
        out[keys.stall_fraction] = (tally.stall.to(torch.float32) / n).reshape(shape)
    return out, rational


@dataclass(slots=True)
class _StepState:
    """What the coordinator holds through one env step: the learning action, the fast
    sub-steps' :class:`Tally`. Kept in
    one plain object changed in place: setting an attribute on a transform (an ``nn.Module``)
    costs microseconds, and the fast loop would pay it at every sub-step."""

    learning_action: torch.Tensor | None = None
    acc: Tally | None = None
    lock: Any = None  # a wall-clock env's decision lock (its fast thread adds under it)

    def take(self) -> Tally | None:
        """The step's :class:`Tally`, handed over whole: a wall-clock env's next decision
        starts the next one. A step with none, on such an env, was held by its emergency
        action (the data went stale): one sub-step of it."""
        if self.lock is None:
            acc, self.acc = self.acc, None
            return acc
        with self.lock:
            acc, self.acc = self.acc, None
        return acc


def write_reset_keys(td: TensorDictBase, keys: CoordinatorKeys, stall: bool,
                     zero_action: torch.Tensor | None) -> None:
    """The coordinator's keys at a reset: no hand-over, no fault, zero shares and terms, the
    zero action (``zero_action``, where the action spec is known)."""
    batch, device = td.batch_size, td.device
    for key in (keys.rational, keys.fault, keys.emergency):
        td.set(key, torch.zeros((*batch, 1), dtype=torch.bool, device=device))
    td.set(keys.rational_fraction, torch.zeros((*batch, 1), device=device))
    if stall:
        td.set(keys.stall, torch.zeros((*batch, 1), dtype=torch.bool, device=device))
        td.set(keys.stall_fraction, torch.zeros((*batch, 1), device=device))
    td.set(keys.reward_term, torch.zeros((*batch, 1), device=device))
    if zero_action is not None:
        td.set(keys.action_learning, zero_action)
        td.set(keys.action_applied, zero_action.clone())


def add_key_specs(observation_spec: Composite, keys: CoordinatorKeys, stall: bool,
                  action_spec: Any | None) -> Composite:
    """``observation_spec`` with a spec for every key the coordinator writes (and the
    composites of nested ones)."""
    batch = observation_spec.shape
    device = observation_spec.device
    flag = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=device)
    share = Bounded(0.0, 1.0, shape=(*batch, 1), device=device)
    specs = {keys.rational: flag, keys.fault: flag, keys.emergency: flag,
             keys.rational_fraction: share}
    if stall:
        specs[keys.stall], specs[keys.stall_fraction] = flag, share
    if action_spec is not None:
        free = Unbounded(shape=action_spec.shape, dtype=action_spec.dtype, device=device)
        specs[keys.action_learning] = specs[keys.action_applied] = free
    specs[keys.reward_term] = Unbounded(shape=(*batch, 1), device=device)
    for key, spec in specs.items():
        for i in range(1, len(key) if isinstance(key, tuple) else 0):  # its composites
            if key[:i] not in observation_spec.keys(True):
                observation_spec[key[:i]] = Composite(shape=batch, device=device)
        observation_spec[key] = spec.clone()
    return observation_spec
