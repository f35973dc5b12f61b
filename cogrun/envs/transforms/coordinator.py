"""``SafetyCoordinator``: the paper's Coordinator (eq. 2) as an env transform."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from cogrun.envs.transforms.one_robot import _OneRobotPath
from cogrun.envs.transforms.triggers import StallTrigger, Trigger, as_trigger
from cogrun.safety import SafetySet

__all__ = ["REWARD_TERM", "SafetyCoordinator"]

log = logging.getLogger("cogrun")

REWARD_TERM = ("reward_terms", "rational_activation")
# the trigger settings the coordinator took before triggers held their own
_MOVED = {"hysteresis": "SetTrigger(hysteresis=...)",
          "envelope": "EnergyTrigger(envelope, ...) or ShieldTrigger(model, envelope, ...)",
          "epsilon": "EnergyTrigger(envelope, epsilon=...)",
          "dwell": "EnergyTrigger(envelope, dwell=...)", "model": "ShieldTrigger(model, ...)",
          "horizon": "ShieldTrigger(..., horizon=...)",
          "safety_fn": "ShieldTrigger(..., safety_fn=...)"}


class _OutKeys(NamedTuple):
    """Where the coordinator writes (``out_keys``, in this order)."""

    rational: NestedKey = "rational"
    rational_fraction: NestedKey = "rational_fraction"
    fault: NestedKey = "fault"
    emergency: NestedKey = "emergency"
    action_learning: NestedKey = "action_learning"
    action_applied: NestedKey = "action_applied"
    reward_term: NestedKey = REWARD_TERM
    stall: NestedKey = "stall"  # these two with a StallTrigger only
    stall_fraction: NestedKey = "stall_fraction"


def _out_keys(out_keys: Sequence[NestedKey] | None, stall: bool) -> list[NestedKey]:
    """The keys to write: ``out_keys`` checked against the order of :class:`_OutKeys`."""
    default = list(_OutKeys())[:9 if stall else 7]
    if out_keys is None:
        return default
    if isinstance(out_keys, str | Mapping):
        raise TypeError(f"out_keys is a sequence of {len(default)} keys, in the order "
                        f"{default}; got {out_keys!r}")
    keys = [unravel_key(k) for k in out_keys]
    if len(keys) != len(default):
        more = " (a StallTrigger's two included)" if stall else ""
        raise ValueError(f"out_keys needs {len(default)} keys{more}, in the order {default}; "
                         f"got {len(keys)}: {keys}")
    if len(set(keys)) != len(keys) or "reward" in keys:
        raise ValueError(f"out_keys must differ from each other and from 'reward', got {keys}")
    return keys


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


class SafetyCoordinator(_OneRobotPath, Transform):
    """Hands control to a Rational-Agent whenever the safety state leaves S (eq. 2).

    At every (fast) step it checks ``safety_key`` against the trigger and applies either the
    learning action (the policy's ``action``) or the action of ``rational_policy``; control goes
    back to the learning agent when the trigger lets go (the state re-entered S). Every
    transition carries, under ``next`` like the reward (so ``("next", "rational")`` describes
    the step just taken), these keys (the defaults: ``out_keys`` renames them, in this order):

    * ``rational`` (bool ``[1]``): the Rational-Agent acted in at least one fast sub-step;
    * ``rational_fraction`` (``[1]``): the share of fast sub-steps it acted in;
    * ``fault`` (bool ``[1]``): the learning action was non-finite or outside the action spec
      (counted as unsafe: the Rational-Agent acted);
    * ``emergency`` (bool ``[1]``): the Rational-Agent failed (raised, or a non-finite action)
      and the emergency action was applied instead, with an error logged on ``"cogrun"``;
    * ``action_learning``: the Learning-Agent's proposal ``a_learning``; ``action_applied``: the
      action applied, averaged over the fast sub-steps (their zero-order-hold equivalent).
      (``action_actor`` is kept for the pure actor network's output, which ``BlendedActor``
      writes and which differs from the proposal once blending is on);
    * ``("reward_terms", "rational_activation")``: −1 when the Rational-Agent acted, else 0
      (eq. 18), added to ``reward`` with weight ``activation_weight`` (ξ₄);
    * with a :class:`~cogrun.envs.StallTrigger`, ``stall`` (bool ``[1]``) and
      ``stall_fraction`` (``[1]``): the Rational-Agent held control for lack of progress alone
      (the safety trigger would have let the Learning-Agent act) in at least one sub-step, and
      in which share of them. ``rational_fraction − stall_fraction`` is the safety hand-over's.

    Args:
        rational_policy: a non-learning TensorDict module reading ``state_key`` and writing
            ``action_key`` (e.g. :class:`~cogrun.modules.LQRPolicy`); a ``control(state)``
            method, when present, is used directly (no TensorDict round trip per sub-step).
        safety_set: S, on ``safety_key``.

    Keyword Args:
        trigger: when the Rational-Agent acts: a :class:`~cogrun.envs.Trigger` with
            its settings (``SetTrigger(hysteresis=0.1)``, ``EnergyTrigger(envelope, epsilon=,
            dwell=)``, ``ShieldTrigger(model, envelope, horizon=)``, a ``StallTrigger`` over
            one), or the name of one without settings: ``"set"`` (the paper, ``SetTrigger()``)
            or ``"none"`` (the unsafe baseline: the Learning-Agent always acts). The
            coordinator binds it (:meth:`~cogrun.envs.Trigger.bind`): S and the
            shield's backup, where the trigger was built without them, are ``safety_set`` and
            ``rational_policy``.
        safety_key, state_key, action_key: the keys read (and written, for the action).
        out_keys: the keys written, in the order above (``OUT_KEYS``, then ``STALL_OUT_KEYS``
            with a ``StallTrigger``); the defaults when ``None``. ``reward`` is summed into.
        activation_weight: ξ₄ of the activation reward term (0 disables it).
        emergency_action: the action applied when the Rational-Agent fails; defaults to the
            base env's ``emergency_action`` attribute, else zeros clipped into the action spec.

    Fast inner loop. When the base env offers sub-steps (``substeps`` and
    ``set_supervisor(fn)``, as CogRun's MuJoCo envs do), the coordinator is called at every
    fast sub-step with plain tensors and the learning action held; otherwise it decides once
    per env step from the tensordict.

    Two decision paths, one rule: :meth:`decide` on tensors (any batch: batched envs, Gym envs)
    and :meth:`decide_single` on one robot's numpy vectors (the fast loop of CogRun's envs,
    with the trigger's ``step_single``). The second exists because it runs at every fast
    sub-step: one robot's decision on tensors cost about 20 µs, in numpy 4.5 µs (one core,
    ``docs/benchmarks.md``). Tests hold the two equal (flags and applied actions, NaN and
    out-of-spec actions included).

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl.envs.transforms import RenameTransform
        >>> from cogrun.envs.transforms.triggers import SetTrigger
        >>> from cogrun.modules import LQRPolicy
        >>> from cogrun.safety import SafetySet
        >>> base = GymEnv("InvertedPendulum-v5")
        >>> S = SafetySet([[0.0, 1.0, 0.0, 0.0]], [-0.05], [0.05], names=["theta"])
        >>> rational = LQRPolicy([[0.5, 20.0, 0.5, 3.0]], low=-3.0, high=3.0)
        >>> env = TransformedEnv(base, RenameTransform(["observation"], ["state"],
        ...                                            create_copy=True))
        >>> _ = env.append_transform(RenameTransform(["observation"], ["safety_state"],
        ...                                          create_copy=True))
        >>> keys = [*SafetyCoordinator.OUT_KEYS[:-1], ("coordinator", "activation")]
        >>> _ = env.append_transform(SafetyCoordinator(
        ...     rational, S, trigger=SetTrigger(hysteresis=0.01), out_keys=keys))
        >>> td = env.rollout(5, break_when_any_done=False)
        >>> td["next", "rational"].shape, td["next", "coordinator", "activation"].shape
        (torch.Size([5, 1]), torch.Size([5, 1]))
    """

    OUT_KEYS: tuple[NestedKey, ...] = tuple(_OutKeys())[:7]
    STALL_OUT_KEYS: tuple[NestedKey, ...] = tuple(_OutKeys())[7:]

    def __init__(
        self,
        rational_policy: Callable,
        safety_set: SafetySet,
        *,
        trigger: str | Trigger = "set",
        safety_key: NestedKey = "safety_state",
        state_key: NestedKey = "state",
        action_key: NestedKey = "action",
        out_keys: Sequence[NestedKey] | None = None,
        activation_weight: float = 1.0,
        emergency_action: torch.Tensor | None = None,
        **moved: Any,
    ) -> None:
        for name in moved:
            if name not in _MOVED:
                raise TypeError(f"SafetyCoordinator got an unexpected keyword argument {name!r}")
            raise TypeError(f"SafetyCoordinator({name}=) is a setting of the trigger now: pass "
                            f"trigger={_MOVED[name]}")
        trigger = as_trigger(trigger)
        stall = isinstance(trigger, StallTrigger)
        super().__init__(in_keys=[], out_keys=_out_keys(out_keys, stall))
        self._keys = _OutKeys(*self.out_keys)
        self.rational_policy = rational_policy
        self.safety_set = safety_set
        self.safety_key, self.state_key, self.action_key = safety_key, state_key, action_key
        self.activation_weight = float(activation_weight)
        self.trigger = trigger.bind(safety_set, self._rational_control)
        self._records_stall = stall
        self._emergency = None if emergency_action is None else torch.as_tensor(emergency_action)
        self._supervised: bool | None = None  # decided on first use: does the env sub-step?
        self._bounds: tuple[torch.Tensor, torch.Tensor] | None = None
        self._now = _StepState()  # what one env step holds, mutated in place
        self._calls: _PolicyCalls | None = None
        self._np_bounds: tuple[np.ndarray, ...] | None = None  # () once known to be unbounded

    # ------------------------------------------------------------------ set-up
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The coordinator acts inside env steps only; called on data, it leaves it as is."""
        return tensordict

    _call = forward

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
        k = self._keys
        next_tensordict.set(k.rational, rational.reshape(shape))
        next_tensordict.set(k.rational_fraction,
                            (acc["rational"].to(torch.float32) / n).reshape(shape))
        next_tensordict.set(k.fault, acc["fault"].reshape(shape))
        next_tensordict.set(k.emergency, acc["emergency"].reshape(shape))
        if self._records_stall:
            next_tensordict.set(k.stall, (acc["stall"] > 0).reshape(shape))
            next_tensordict.set(k.stall_fraction,
                                (acc["stall"].to(torch.float32) / n).reshape(shape))
        next_tensordict.set(k.action_learning, proposed.clone())
        applied = acc["applied"] / n.unsqueeze(-1).to(acc["applied"].dtype)
        next_tensordict.set(k.action_applied,
                            applied.to(proposed.dtype).reshape(proposed.shape))
        term = -rational.to(torch.float32).reshape(shape)
        next_tensordict.set(k.reward_term, term)
        if self.activation_weight:
            reward = next_tensordict.get("reward")
            next_tensordict.set("reward", reward + self.activation_weight * term.to(reward.dtype))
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
        k = self._keys
        for key in (k.rational, k.fault, k.emergency):
            tensordict_reset.set(key, torch.zeros((*batch, 1), dtype=torch.bool, device=device))
        tensordict_reset.set(k.rational_fraction, torch.zeros((*batch, 1), device=device))
        if self._records_stall:
            tensordict_reset.set(k.stall, torch.zeros((*batch, 1), dtype=torch.bool,
                                                      device=device))
            tensordict_reset.set(k.stall_fraction, torch.zeros((*batch, 1), device=device))
        tensordict_reset.set(k.reward_term, torch.zeros((*batch, 1), device=device))
        if self.parent is not None:
            zero = self.parent.full_action_spec[self.action_key].zero()
            tensordict_reset.set(k.action_learning, zero)
            tensordict_reset.set(k.action_applied, zero.clone())
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        batch = observation_spec.shape
        device = observation_spec.device
        action_spec = parent.full_action_spec[self.action_key] if parent is not None else None
        flag = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=device)
        share = Bounded(0.0, 1.0, shape=(*batch, 1), device=device)
        k = self._keys
        specs = {k.rational: flag, k.fault: flag, k.emergency: flag, k.rational_fraction: share}
        if self._records_stall:
            specs[k.stall], specs[k.stall_fraction] = flag, share
        if action_spec is not None:
            free = Unbounded(shape=action_spec.shape, dtype=action_spec.dtype, device=device)
            specs[k.action_learning] = specs[k.action_applied] = free
        specs[k.reward_term] = Unbounded(shape=(*batch, 1), device=device)
        for key, spec in specs.items():
            for i in range(1, len(key) if isinstance(key, tuple) else 0):  # its composites
                if key[:i] not in observation_spec.keys(True):
                    observation_spec[key[:i]] = Composite(shape=batch, device=device)
            observation_spec[key] = spec.clone()
        return observation_spec
