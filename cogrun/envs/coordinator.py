"""``SafetyCoordinator``: the paper's Coordinator (eq. 2) as an env transform."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from cogrun.envs.scalars import flag, scalar
from cogrun.envs.triggers import (
    EnergyTrigger,
    NeverTrigger,
    SetTrigger,
    ShieldTrigger,
    StallTrigger,
    Trigger,
)
from cogrun.safety import SafetyEnvelope, SafetySet

__all__ = ["REWARD_TERM", "SafetyCoordinator"]

log = logging.getLogger("cogrun")

REWARD_TERM = ("reward_terms", "rational_activation")
_NP_FLOATS = {torch.float32: np.float32, torch.float64: np.float64, torch.float16: np.float16}
FLAG_KEYS = ("rational", "fault", "emergency")


class _PolicyCalls(NamedTuple):
    """A rational policy's fast-loop methods (None where it has none)."""

    policy: Any
    control: Callable | None
    activate: Callable | None
    numpy: bool  # control() takes one numpy state (numpy_control)


@dataclass(slots=True)
class _StepState:
    """What the coordinator holds through one env step: the learning action, the fast
    sub-steps' accumulated flags, and one robot's held action with its fault check. Kept in
    one plain object changed in place: setting an attribute on a transform (an ``nn.Module``)
    costs microseconds, and the fast loop would pay it at every sub-step."""

    learning_action: torch.Tensor | None = None
    acc: dict | None = None
    held: tuple[np.ndarray, bool] | None = None


class SafetyCoordinator(Transform):
    """Hands control to a Rational-Agent whenever the safety state leaves S (eq. 2).

    At every (fast) step it checks ``safety_key`` against the trigger and applies either the
    learning action (the policy's ``action``) or the action of ``rational_policy``; control goes
    back to the learning agent when the trigger lets go (the state re-entered S). Every
    transition carries, under ``next`` like the reward (so ``("next", "rational")`` describes
    the step just taken):

    * ``rational`` (bool ``[1]``): the Rational-Agent acted in at least one fast sub-step;
    * ``rational_fraction`` (``[1]``): the share of fast sub-steps it acted in;
    * ``action_learning``: the Learning-Agent's proposal ``a_learning``; ``action_applied``: the
      action applied, averaged over the fast sub-steps (their zero-order-hold equivalent).
      (``action_actor`` is kept for the pure actor network's output, which ``BlendedActor``
      writes and which differs from the proposal once blending is on);
    * ``fault`` (bool ``[1]``): the learning action was non-finite or outside the action spec
      (counted as unsafe: the Rational-Agent acted);
    * ``emergency`` (bool ``[1]``): the Rational-Agent failed (raised, or a non-finite action)
      and the emergency action was applied instead, with an error logged on ``"cogrun"``;
    * ``("reward_terms", "rational_activation")``: −1 when the Rational-Agent acted, else 0
      (eq. 18), added to ``reward`` with weight ``activation_weight`` (ξ₄);
    * with a :class:`~cogrun.envs.triggers.StallTrigger`, ``stall`` (bool ``[1]``) and
      ``stall_fraction`` (``[1]``): the Rational-Agent held control for lack of progress alone
      (the safety trigger would have let the Learning-Agent act) in at least one sub-step, and
      in which share of them. ``rational_fraction − stall_fraction`` is the safety hand-over's.

    Args:
        rational_policy: a non-learning TensorDict module reading ``state_key`` and writing
            ``action_key`` (e.g. :class:`~cogrun.modules.LQRPolicy`); a ``control(state)``
            method, when present, is used directly (no TensorDict round trip per sub-step).
        safety_set: S, on ``safety_key``.

    Keyword Args:
        trigger: ``"set"`` (the paper), ``"energy"`` (Runtime Learning Machine: needs
            ``envelope``, with ``epsilon`` and ``dwell``), ``"shield"`` (Model Predictive
            Shielding: needs ``model`` and ``envelope``, with ``horizon``), ``"none"`` (the
            unsafe baseline: the Learning-Agent always acts), or a
            :class:`~cogrun.envs.triggers.Trigger`; a
            :class:`~cogrun.envs.triggers.StallTrigger` may name its inner trigger, which is
            built here with these arguments. The shield's ``model(state, action)``
            predicts one decision step: a fast sub-step when the env sub-steps.
        safety_key, state_key, action_key: the keys read (and written, for the action).
        activation_weight: ξ₄ of the activation reward term (0 disables it).
        hysteresis: margin S must be re-entered by before control is handed back (``"set"``).
        emergency_action: the action applied when the Rational-Agent fails; defaults to the
            base env's ``emergency_action`` attribute, else zeros clipped into the action spec.

    Fast inner loop. When the base env offers sub-steps (``substeps`` and
    ``set_supervisor(fn)``, as CogRun's MuJoCo envs do), the coordinator is called at every
    fast sub-step with plain tensors and the learning action held; otherwise it decides once
    per env step from the tensordict.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl.envs.transforms import RenameTransform
        >>> from cogrun.modules import LQRPolicy
        >>> from cogrun.safety import SafetySet
        >>> base = GymEnv("InvertedPendulum-v5")
        >>> S = SafetySet([[0.0, 1.0, 0.0, 0.0]], [-0.05], [0.05], names=["theta"])
        >>> rational = LQRPolicy([[0.5, 20.0, 0.5, 3.0]], low=-3.0, high=3.0)
        >>> env = TransformedEnv(base, RenameTransform(["observation"], ["state"],
        ...                                            create_copy=True))
        >>> _ = env.append_transform(RenameTransform(["observation"], ["safety_state"],
        ...                                          create_copy=True))
        >>> _ = env.append_transform(SafetyCoordinator(rational, S))
        >>> td = env.rollout(5, break_when_any_done=False)
        >>> td["next", "rational"].shape
        torch.Size([5, 1])
    """

    def __init__(
        self,
        rational_policy: Callable,
        safety_set: SafetySet,
        *,
        trigger: str | Trigger = "set",
        safety_key: NestedKey = "safety_state",
        state_key: NestedKey = "state",
        action_key: NestedKey = "action",
        activation_weight: float = 1.0,
        hysteresis: float = 0.0,
        envelope: SafetyEnvelope | None = None,
        epsilon: float = 1.0,
        dwell: int = 10,
        model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
        horizon: int = 20,
        safety_fn: Callable[[torch.Tensor], torch.Tensor] | None = None,
        emergency_action: torch.Tensor | None = None,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.rational_policy = rational_policy
        self.safety_set = safety_set
        self.safety_key, self.state_key, self.action_key = safety_key, state_key, action_key
        self.activation_weight = float(activation_weight)
        self.trigger = self._make_trigger(trigger, hysteresis, envelope, epsilon, dwell, model,
                                          horizon, safety_fn)
        self._records_stall = isinstance(self.trigger, StallTrigger)
        self._emergency = None if emergency_action is None else torch.as_tensor(emergency_action)
        self._supervised: bool | None = None  # decided on first use: does the env sub-step?
        self._bounds: tuple[torch.Tensor, torch.Tensor] | None = None
        self._now = _StepState()  # what one env step holds, mutated in place
        self._calls: _PolicyCalls | None = None
        self._np_bounds: tuple[np.ndarray, ...] | None = None  # () once known to be unbounded

    # ------------------------------------------------------------------ set-up
    def _make_trigger(self, trigger, hysteresis, envelope, epsilon, dwell, model, horizon,
                      safety_fn) -> Trigger:
        if isinstance(trigger, StallTrigger) and isinstance(trigger.inner, str):
            trigger.inner = self._make_trigger(trigger.inner, hysteresis, envelope, epsilon,
                                               dwell, model, horizon, safety_fn)
        if isinstance(trigger, Trigger):
            return trigger
        if trigger == "set":
            return SetTrigger(self.safety_set, hysteresis=hysteresis)
        if trigger == "energy":
            if envelope is None:
                raise ValueError("trigger='energy' needs envelope= (the P of yᵀPy >= epsilon)")
            return EnergyTrigger(envelope, epsilon=epsilon, dwell=dwell)
        if trigger == "shield":
            if model is None or envelope is None:
                raise ValueError("trigger='shield' needs model= and envelope=")
            return ShieldTrigger(model, self._rational_control, self.safety_set, envelope,
                                 horizon=horizon, safety_fn=safety_fn)
        if trigger == "none":
            return NeverTrigger()
        raise ValueError(f"trigger must be 'set', 'energy', 'shield', 'none' or a Trigger, got "
                         f"{trigger!r}")

    def _base_env(self):
        parent = self.parent
        return None if parent is None else parent.base_env

    def _setup(self) -> None:
        """Looks at the env once: does it sub-step, and what are the action bounds."""
        if self._supervised is not None:
            return
        base = self._base_env()
        # the class must define it: batched envs forward unknown attributes to their workers,
        # whose sub-steps the coordinator cannot aggregate per robot
        self._supervised = base is not None and hasattr(type(base), "set_supervisor")
        if self._supervised:
            base.set_supervisor(self.supervise)
        parent = self.parent
        if parent is not None:
            space = getattr(parent.full_action_spec[self.action_key], "space", None)
            low, high = getattr(space, "low", None), getattr(space, "high", None)
            if low is not None and high is not None:
                self._bounds = (low, high)

    def _action_bounds(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        self._setup()
        return self._bounds

    def _emergency_action(self, like: torch.Tensor) -> torch.Tensor:
        action = self._emergency
        if action is None:
            action = getattr(self._base_env(), "emergency_action", None)
            if not isinstance(action, torch.Tensor):  # e.g. what a batched env forwards
                action = None
        if action is None:
            action = torch.zeros(like.shape[-1], dtype=like.dtype, device=like.device)
            bounds = self._action_bounds()
            if bounds is not None:
                action = torch.maximum(torch.minimum(action, bounds[1]), bounds[0])
        return torch.as_tensor(action, dtype=like.dtype, device=like.device).expand_as(like)

    # ------------------------------------------------------------------ the decision
    def _policy_calls(self) -> _PolicyCalls:
        """The rational policy's methods, looked up once per policy (a submodule's attribute
        costs a microsecond through ``nn.Module.__getattr__``, a missing one an exception)."""
        policy = self.rational_policy
        calls = self._calls
        if calls is None or calls.policy is not policy:
            calls = self._calls = _PolicyCalls(
                policy, getattr(policy, "control", None), getattr(policy, "activate", None),
                bool(getattr(policy, "numpy_control", False)))
        return calls

    def _rational_control(self, state: torch.Tensor) -> torch.Tensor:
        control = self._policy_calls().control
        if control is not None:
            return control(state)
        td = TensorDict({self.state_key: state}, batch_size=state.shape[:-1])
        return self.rational_policy(td).get(self.action_key)

    def decide(self, safety_state: torch.Tensor, state: torch.Tensor,
               learning_action: torch.Tensor) -> dict[str, torch.Tensor]:
        """One fast step: the applied action and the flags, for a batch ``[..., ·]``."""
        batch = learning_action.shape[:-1]
        bounds = self._action_bounds()
        if bounds is not None:  # NaN fails both comparisons, inf the bound: one test for all
            low, high = (b.to(learning_action.device) for b in bounds)
            fault = ~((learning_action >= low) & (learning_action <= high)).all(-1)
        else:
            fault = ~torch.isfinite(learning_action).all(-1)
        hands_over = hasattr(self.rational_policy, "activate")
        was_active = None if not hands_over or self.trigger.active is None \
            else self.trigger.active.clone()
        trig_in = state if self.trigger.reads_state else safety_state
        rational = self.trigger.step(trig_in, action=learning_action, state=state).reshape(
            batch) | fault
        applied = learning_action
        emergency = torch.zeros_like(rational)
        if bool(rational.any()):
            if hands_over:
                self._hand_over(state, rational, was_active)
            try:
                a_r = self._rational_control(state).to(applied.dtype).reshape(applied.shape)
                if not bool(torch.isfinite(a_r[rational]).all()):
                    raise ValueError(f"non-finite rational action {a_r[rational].tolist()}")
            except Exception as err:  # the rational agent failed: never apply garbage
                log.error("Rational-Agent failed (%s); applying the emergency action", err)
                a_r = self._emergency_action(applied)
                emergency = rational.clone()
            applied = torch.where(rational.unsqueeze(-1), a_r, applied)
        out = {"applied": applied, "rational": rational, "fault": fault, "emergency": emergency}
        if self._records_stall:
            out["stall"] = self.trigger.stalled.reshape(batch) & ~fault
        return out

    def _hand_over(self, state, rational, was_active) -> None:
        activate = getattr(self.rational_policy, "activate", None)
        if activate is None:
            return
        rising = rational if was_active is None else rational & ~was_active.reshape(
            rational.shape)
        if bool(rising.any()):
            activate(state, mask=rising if rising.ndim else None)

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

    def _single_path(self, safety_state: torch.Tensor | np.ndarray) -> bool:
        """One robot with a set trigger (or a stall rule over one): the numpy fast path
        applies."""
        trigger = self.trigger.inner if self._records_stall else self.trigger
        return safety_state.ndim == 1 and hasattr(trigger, "step_single")

    def supervise(self, safety_state: torch.Tensor | np.ndarray,
                  state: torch.Tensor | np.ndarray,
                  learning_action: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        """The base env's per-sub-step hook: returns the action to apply and accumulates the
        transition's flags. One robot's vectors as numpy arrays (what CogRun's envs pass)
        give a float64 numpy action; tensors give a tensor."""
        numpy_in = isinstance(safety_state, np.ndarray)
        if self._single_path(safety_state):
            if numpy_in:
                y, s = safety_state, state
                a = learning_action if learning_action.dtype == np.float64 else \
                    learning_action.astype(np.float64)
            else:
                y = safety_state.detach().cpu().numpy()
                s = state.detach().cpu().numpy() if isinstance(state, torch.Tensor) else state
                a = learning_action.detach().cpu().numpy().astype(np.float64)
            applied, rational, fault, emergency = self.decide_single(y, s, a)
            acc = self._now.acc
            if acc is None:
                self._now.acc = acc = {"n": 0, "rational": 0, "stall": 0, "fault": False,
                                       "emergency": False, "applied": np.zeros(applied.shape)}
            acc["n"] += 1
            if rational:
                acc["rational"] += 1
                if self._records_stall and self.trigger.stalled and not fault:
                    acc["stall"] += 1
            acc["applied"] += applied
            acc["fault"] |= fault
            acc["emergency"] |= emergency
            if numpy_in:
                return applied
            return torch.from_numpy(np.asarray(applied, dtype=np.float64)).to(
                learning_action.dtype)
        if numpy_in:  # a trigger without a one-robot path: the tensor path, numpy back
            applied = self.supervise(torch.from_numpy(np.asarray(safety_state)),
                                     torch.from_numpy(np.asarray(state)),
                                     torch.from_numpy(np.asarray(learning_action)))
            return applied.numpy()
        out = self.decide(safety_state, state, learning_action)
        acc = self._now.acc
        if acc is None:
            self._now.acc = acc = {
                "n": torch.zeros_like(out["rational"], dtype=torch.long),
                "rational": torch.zeros_like(out["rational"], dtype=torch.long),
                "applied": torch.zeros_like(out["applied"]),
                "fault": torch.zeros_like(out["fault"]),
                "emergency": torch.zeros_like(out["emergency"]),
                "stall": torch.zeros_like(out["rational"], dtype=torch.long),
            }
        acc["n"] += 1
        acc["rational"] += out["rational"].long()
        if "stall" in out:
            acc["stall"] += out["stall"].long()
        acc["applied"] += out["applied"]
        acc["fault"] |= out["fault"]
        acc["emergency"] |= out["emergency"]
        return out["applied"]

    # ------------------------------------------------------------------ TorchRL hooks
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._setup()
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(f"SafetyCoordinator needs the learning action {self.action_key!r}")
        now = self._now
        now.learning_action, now.acc, now.held = action, None, None
        if self._supervised:
            return tensordict  # the base env calls supervise() at each fast sub-step
        for key in (self.safety_key, self.state_key):
            if tensordict.get(key, None) is None:
                raise KeyError(f"SafetyCoordinator needs {key!r} in the tensordict")
        applied = self.supervise(tensordict.get(self.safety_key), tensordict.get(self.state_key),
                                 action)
        tensordict.set(self.action_key, applied)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
              ) -> TensorDictBase:
        acc, proposed = self._now.acc, self._now.learning_action
        if acc is None:
            raise RuntimeError(
                "SafetyCoordinator saw no safety decision for this step: the base env declares "
                "sub-steps (set_supervisor) but did not call the supervisor"
            )
        if isinstance(acc["n"], int):  # the single-robot path kept plain numbers
            return self._step_single(acc, proposed, next_tensordict)
        n = acc["n"].clamp_min(1)
        rational = acc["rational"] > 0
        shape = (*rational.shape, 1)
        next_tensordict.set("rational", rational.reshape(shape))
        next_tensordict.set("rational_fraction",
                            (acc["rational"].to(torch.float32) / n).reshape(shape))
        next_tensordict.set("fault", acc["fault"].reshape(shape))
        next_tensordict.set("emergency", acc["emergency"].reshape(shape))
        if self._records_stall:
            next_tensordict.set("stall", (acc["stall"] > 0).reshape(shape))
            next_tensordict.set("stall_fraction",
                                (acc["stall"].to(torch.float32) / n).reshape(shape))
        next_tensordict.set("action_learning", proposed.clone())
        applied = acc["applied"] / n.unsqueeze(-1).to(acc["applied"].dtype)
        next_tensordict.set("action_applied", applied.to(proposed.dtype).reshape(proposed.shape))
        term = -rational.to(torch.float32).reshape(shape)
        next_tensordict.set(REWARD_TERM, term)
        if self.activation_weight:
            reward = next_tensordict.get("reward")
            next_tensordict.set("reward", reward + self.activation_weight * term.to(reward.dtype))
        self._now.acc = self._now.learning_action = None
        return next_tensordict

    def _step_single(self, acc: dict, proposed: torch.Tensor, next_tensordict: TensorDictBase
                     ) -> TensorDictBase:
        """:meth:`_step` for one robot: the same keys, from plain numbers, in few tensor ops
        (each costs microseconds)."""
        n, rational = max(acc["n"], 1), acc["rational"] > 0
        applied = acc["applied"] / n
        np_dtype = _NP_FLOATS.get(proposed.dtype)
        out = {"rational": flag(rational), "rational_fraction": scalar(acc["rational"] / n),
               "fault": flag(acc["fault"]), "emergency": flag(acc["emergency"]),
               REWARD_TERM: scalar(-float(rational)), "action_learning": proposed.clone(),
               "action_applied": (torch.from_numpy(applied.astype(np_dtype)) if np_dtype
                                  else torch.from_numpy(applied).to(proposed.dtype)
                                  ).reshape(proposed.shape)}
        if self._records_stall:
            out["stall"], out["stall_fraction"] = flag(acc["stall"] > 0), scalar(acc["stall"] / n)
        if self.activation_weight and rational:  # the term is −1, else 0
            out["reward"] = next_tensordict.get("reward") - self.activation_weight
        for key, value in out.items():  # (one set each: cheaper than update's checks)
            next_tensordict.set(key, value)
        self._now.acc = self._now.learning_action = None
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
               ) -> TensorDictBase:
        self._setup()
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if reset is not None and bool(reset.all()):
            reset = None
        self.trigger.reset(None if reset is None else reset.bool())
        deactivate = getattr(self.rational_policy, "deactivate", None)
        if deactivate is not None:
            deactivate(None if reset is None else reset.reshape(-1).bool())
        batch, device = tensordict_reset.batch_size, tensordict_reset.device
        for key in FLAG_KEYS:
            tensordict_reset.set(key, torch.zeros((*batch, 1), dtype=torch.bool, device=device))
        tensordict_reset.set("rational_fraction", torch.zeros((*batch, 1), device=device))
        if self._records_stall:
            tensordict_reset.set("stall", torch.zeros((*batch, 1), dtype=torch.bool,
                                                      device=device))
            tensordict_reset.set("stall_fraction", torch.zeros((*batch, 1), device=device))
        tensordict_reset.set(REWARD_TERM, torch.zeros((*batch, 1), device=device))
        if self.parent is not None:
            zero = self.parent.full_action_spec[self.action_key].zero()
            tensordict_reset.set("action_learning", zero)
            tensordict_reset.set("action_applied", zero.clone())
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        batch = observation_spec.shape
        device = observation_spec.device
        action_spec = parent.full_action_spec[self.action_key] if parent is not None else None
        flag = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=device)
        for key in FLAG_KEYS:
            observation_spec[key] = flag.clone()
        observation_spec["rational_fraction"] = Bounded(0.0, 1.0, shape=(*batch, 1),
                                                        device=device)
        if self._records_stall:
            observation_spec["stall"] = flag.clone()
            observation_spec["stall_fraction"] = Bounded(0.0, 1.0, shape=(*batch, 1),
                                                         device=device)
        if action_spec is not None:
            free = Unbounded(shape=action_spec.shape, dtype=action_spec.dtype, device=device)
            observation_spec["action_learning"] = free.clone()
            observation_spec["action_applied"] = free.clone()
        if "reward_terms" not in observation_spec:
            observation_spec["reward_terms"] = Composite(shape=batch, device=device)
        observation_spec[REWARD_TERM] = Unbounded(shape=(*batch, 1), device=device)
        return observation_spec
