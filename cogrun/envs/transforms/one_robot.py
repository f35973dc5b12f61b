"""The ``SafetyCoordinator``'s one-robot path: its decision on one robot's numpy vectors.

The coordinator decides at every fast sub-step. For a batch it decides on tensors
(:meth:`~cogrun.envs.SafetyCoordinator.decide`); for one robot the same rule runs here in plain
Python and numpy, because one robot's decision on tensors cost about 20 µs against 4.5 µs
(``docs/benchmarks.md``, "The safety layer"). The tests of
``tests/envs/transforms/test_coordinator.py`` hold the two paths equal.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import torch

from cogrun.envs.transforms.keys import _PolicyCalls
from cogrun.envs.transforms.triggers import Trigger

__all__ = ["OneRobotPath"]

log = logging.getLogger("cogrun")


class OneRobotPath:
    """One robot's decision at a fast sub-step, on float64 numpy vectors: the fault check of
    the learning action, the trigger's ``step_single``, the hand-over and the Rational-Agent's
    action (or the emergency action when it fails).

    It reads only what it is given: the ``trigger`` (with ``one_robot``), ``calls`` (the
    rational policy's fast-loop methods, looked up by the coordinator), ``rational_control``
    (the policy through a tensordict, for a policy without ``control``), ``emergency`` (the
    emergency action like a given action) and ``bounds`` (the action spec's ``(low, high)``,
    or ``None``).
    """

    def __init__(self, trigger: Trigger, calls: Callable[[], _PolicyCalls],
                 rational_control: Callable[[torch.Tensor], torch.Tensor],
                 emergency: Callable[[torch.Tensor], torch.Tensor],
                 bounds: Callable[[], tuple[torch.Tensor, torch.Tensor] | None]) -> None:
        self.trigger, self.calls = trigger, calls
        self.rational_control, self.emergency, self.bounds = rational_control, emergency, bounds
        self._np_bounds: tuple[np.ndarray, ...] | None = None  # () once known to be unbounded
        self.held: tuple[np.ndarray, bool] | None = None  # the step's action and its fault

    def decide(self, safety_state: np.ndarray, state: np.ndarray | torch.Tensor,
               learning_action: np.ndarray) -> tuple[np.ndarray, bool, bool, bool]:
        """``(applied, rational, fault, emergency)`` for one robot (``state`` a vector or a
        tensor)."""
        fault = self.fault(learning_action)
        trigger = self.trigger
        was_active = trigger.active_single()
        rational = trigger.step_single(safety_state, state=state) or fault
        if not rational:
            return learning_action, False, fault, False
        calls = self.calls()
        if isinstance(state, np.ndarray) and not calls.numpy:
            state = torch.from_numpy(state)  # a policy that has not said it takes numpy
        if calls.activate is not None and not was_active:
            calls.activate(state)
        try:
            a_r = calls.control(state) if calls.control is not None else \
                self.rational_control(state)
            a_r = np.asarray(a_r, dtype=np.float64).reshape(learning_action.shape)
            if not np.isfinite(a_r).all():
                raise ValueError(f"non-finite rational action {a_r.tolist()}")
        except Exception as err:  # the rational agent failed: never apply garbage
            log.error("Rational-Agent failed (%s); applying the emergency action", err)
            like = torch.from_numpy(np.asarray(learning_action, dtype=np.float64))
            return self.emergency(like).numpy(), True, fault, True
        return a_r, True, fault, False

    def fault(self, action: np.ndarray) -> bool:
        """Whether one robot's learning action is non-finite or outside the action spec. The
        action is held for the env step, so the answer is kept for that array until the next
        step (:attr:`held`, cleared by the coordinator)."""
        held = self.held
        if held is not None and held[0] is action:
            return held[1]
        if self._np_bounds is None:
            bounds = self.bounds()
            self._np_bounds = () if bounds is None else tuple(
                b.detach().cpu().numpy().astype(np.float64).reshape(-1) for b in bounds)
        bounds = self._np_bounds
        if bounds:  # NaN fails both comparisons, inf the bound: one test for all
            fault = not bool(((action >= bounds[0]) & (action <= bounds[1])).all())
        else:
            fault = not bool(np.isfinite(action).all())
        self.held = (action, fault)
        return fault
