"""The ``SafetyCoordinator``'s one-robot path: its decision on one robot's numpy vectors.

The coordinator decides at every fast sub-step. For a batch it decides on tensors
(:meth:`~cogrun.envs.SafetyCoordinator.decide`); for one robot the same rule runs here in plain
Python and numpy, because one robot's decision on tensors cost about 20 µs against 4.5 µs
(``docs/benchmarks.md``, "The safety layer"), and the per-step keys are built from plain
numbers. The tests of ``tests/envs/transforms/test_coordinator.py`` hold the two paths equal.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from tensordict import TensorDictBase

from cogrun.envs.scalars import flag, scalar

__all__: list[str] = []

log = logging.getLogger("cogrun")

_NP_FLOATS = {torch.float32: np.float32, torch.float64: np.float64, torch.float16: np.float16}


class _OneRobotPath:
    """The one-robot methods of :class:`~cogrun.envs.SafetyCoordinator` (a mixin: they read
    its trigger, its keys, its per-step state ``_now`` and its policy calls)."""

    def decide_single(self, safety_state: np.ndarray, state: np.ndarray | torch.Tensor,
                      learning_action: np.ndarray) -> tuple[np.ndarray, bool, bool, bool]:
        """:meth:`decide` for one robot (a trigger with ``step_single``; float64 numpy vectors,
        ``state`` a vector or a tensor): the same decision without tensor dispatch, for the
        fast loop. Returns ``(applied, rational, fault, emergency)``."""
        fault = self._fault_single(learning_action)
        trigger = self.trigger
        was_active = trigger.active_single()
        rational = trigger.step_single(safety_state, state=state) or fault
        if not rational:
            return learning_action, False, fault, False
        calls = self._policy_calls()
        if isinstance(state, np.ndarray) and not calls.numpy:
            state = torch.from_numpy(state)  # a policy that has not said it takes numpy
        if calls.activate is not None and not was_active:
            calls.activate(state)
        try:
            a_r = calls.control(state) if calls.control is not None else \
                self._rational_control(state)
            a_r = np.asarray(a_r, dtype=np.float64).reshape(learning_action.shape)
            if not np.isfinite(a_r).all():
                raise ValueError(f"non-finite rational action {a_r.tolist()}")
        except Exception as err:  # the rational agent failed: never apply garbage
            log.error("Rational-Agent failed (%s); applying the emergency action", err)
            like = torch.from_numpy(np.asarray(learning_action, dtype=np.float64))
            return self._emergency_action(like).numpy(), True, fault, True
        return a_r, True, fault, False

    def _fault_single(self, action: np.ndarray) -> bool:
        """Whether one robot's learning action is non-finite or outside the action spec. The
        action is held for the env step, so the answer is kept for that array until the next
        step."""
        held = self._now.held
        if held is not None and held[0] is action:
            return held[1]
        if self._np_bounds is None:
            bounds = self._action_bounds()
            self._np_bounds = () if bounds is None else tuple(
                b.detach().cpu().numpy().astype(np.float64).reshape(-1) for b in bounds)
        bounds = self._np_bounds
        if bounds:  # NaN fails both comparisons, inf the bound: one test for all
            fault = not bool(((action >= bounds[0]) & (action <= bounds[1])).all())
        else:
            fault = not bool(np.isfinite(action).all())
        self._now.held = (action, fault)
        return fault

    def _step_single(self, acc: dict, proposed: torch.Tensor, next_tensordict: TensorDictBase
                     ) -> TensorDictBase:
        """:meth:`_step` for one robot: the same keys, from plain numbers, in few tensor ops
        (each costs microseconds)."""
        n, rational = max(acc["n"], 1), acc["rational"] > 0
        applied = acc["applied"] / n
        np_dtype = _NP_FLOATS.get(proposed.dtype)
        k = self._keys
        out = {k.rational: flag(rational), k.rational_fraction: scalar(acc["rational"] / n),
               k.fault: flag(acc["fault"]), k.emergency: flag(acc["emergency"]),
               k.reward_term: scalar(-float(rational)), k.action_learning: proposed.clone(),
               k.action_applied: (torch.from_numpy(applied.astype(np_dtype)) if np_dtype
                                  else torch.from_numpy(applied).to(proposed.dtype)
                                  ).reshape(proposed.shape)}
        if self._records_stall:
            out[k.stall], out[k.stall_fraction] = flag(acc["stall"] > 0), scalar(
                acc["stall"] / n)
        if self.activation_weight and rational:  # the term is −1, else 0
            out["reward"] = next_tensordict.get("reward") - self.activation_weight
        for key, value in out.items():  # (one set each: cheaper than update's checks)
            next_tensordict.set(key, value)
        self._now.acc = self._now.learning_action = None
        return next_tensordict
