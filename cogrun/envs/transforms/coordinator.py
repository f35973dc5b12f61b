"""``SafetyCoordinator``: the paper's Coordinator (eq. 2) as an env transform."""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite
from torchrl.envs.transforms import Transform

from cogrun.envs.contract import sub_steps
from cogrun.envs.transforms.keys import (
    REWARD_TERM,
    CoordinatorKeys,
    Tally,
    _PolicyCalls,
    _StepState,
    add_key_specs,
    step_values,
    write_reset_keys,
)
from cogrun.envs.transforms.one_robot import OneRobotPath
from cogrun.envs.transforms.stall import StallTrigger
from cogrun.envs.transforms.triggers import Trigger, as_trigger
from cogrun.safety import SafetySet

__all__ = ["REWARD_TERM", "SafetyCoordinator"]

log = logging.getLogger("cogrun")


class SafetyCoordinator(Transform):
    """Hands control to a Rational-Agent whenever the safety state leaves S (eq. 2).

    At every (fast) step it checks ``safety_key`` against the trigger and applies either the
    learning action (the policy's ``action``) or the action of ``rational_policy``; control goes
    back to the learning agent when the trigger lets go (the state re-entered S). Every
    transition carries, under ``next`` like the reward (so ``("next", "rational")`` describes
    the step just taken), these keys (their default names: :meth:`set_keys` renames any of them,
as it renames the keys read, ``safety_state``, ``state`` and ``action``; ``out_keys`` lists
them as named, :class:`~cogrun.envs.transforms.keys.CoordinatorKeys` documents them):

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
        rational_policy: a non-learning TensorDict module reading the ``state`` key and writing
            the ``action`` key (e.g. :class:`~cogrun.modules.LQRPolicy`); a ``control(state)``
            method, when present, is used directly (no TensorDict round trip per sub-step).
        safety_set: S, on the ``safety_state`` key.

    Keyword Args:
        trigger: when the Rational-Agent acts: a :class:`~cogrun.envs.Trigger` with
            its settings (``SetTrigger(hysteresis=0.1)``, ``EnergyTrigger(envelope, epsilon=,
            dwell=)``, ``ShieldTrigger(model, envelope, horizon=)``, a ``StallTrigger`` over
            one), or the name of one without settings: ``"set"`` (the paper, ``SetTrigger()``)
            or ``"none"`` (the unsafe baseline: the Learning-Agent always acts). The
            coordinator binds it (:meth:`~cogrun.envs.Trigger.bind`): S and the
            shield's backup, where the trigger was built without them, are ``safety_set`` and
            ``rational_policy``.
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
        >>> coordinator = SafetyCoordinator(rational, S, trigger=SetTrigger(hysteresis=0.01))
        >>> _ = env.append_transform(
        ...     coordinator.set_keys(reward_term=("coordinator", "activation")))
        >>> td = env.rollout(5, break_when_any_done=False)
        >>> td["next", "rational"].shape, td["next", "coordinator", "activation"].shape
        (torch.Size([5, 1]), torch.Size([5, 1]))
    """

    OUT_KEYS: tuple[NestedKey, ...] = tuple(CoordinatorKeys().written(stall=False))
    STALL_OUT_KEYS: tuple[NestedKey, ...] = tuple(CoordinatorKeys().written(stall=True)[7:])

    def __init__(
        self,
        rational_policy: Callable,
        safety_set: SafetySet,
        *,
        trigger: str | Trigger = "set",
        activation_weight: float = 1.0,
        emergency_action: torch.Tensor | None = None,
    ) -> None:
        trigger = as_trigger(trigger)
        stall = isinstance(trigger, StallTrigger)
        self._keys = CoordinatorKeys()
        super().__init__(in_keys=[], out_keys=self._keys.written(stall))
        self.rational_policy = rational_policy
        self.safety_set = safety_set
        self.activation_weight = float(activation_weight)
        self.trigger = trigger.bind(safety_set, self._rational_control)
        self._records_stall = stall
        self._emergency = None if emergency_action is None else torch.as_tensor(emergency_action)
        self._supervised: bool | None = None  # decided on first use: does the env sub-step?
        self._bounds: tuple[torch.Tensor, torch.Tensor] | None = None
        self._now = _StepState()  # what one env step holds, mutated in place
        self._calls: _PolicyCalls | None = None
        self._one = OneRobotPath(self.trigger, self._policy_calls, self._rational_control,
                                 self._emergency_action, self._action_bounds)

    # ------------------------------------------------------------------ keys
    @property
    def tensor_keys(self) -> CoordinatorKeys:
        """The keys read and written, by name (:meth:`set_keys` renames them)."""
        return self._keys

    def set_keys(self, **keys: NestedKey) -> SafetyCoordinator:
        """Renames keys by name (:class:`~cogrun.envs.transforms.keys.CoordinatorKeys`), as
        TorchRL's losses do: ``set_keys(state="observation", rational=("safety",
        "rational"))``. ``out_keys`` follows. Call it before the env is used (a transform's
        specs are read once); returns the coordinator.

        Examples:
            >>> from cogrun.envs import SafeCartPole
            >>> base = SafeCartPole(seed=0)
            >>> c = SafetyCoordinator(base.rational_agent(), base.safety_set)
            >>> c.set_keys(rational="teacher_acted").out_keys[:2]
            ['teacher_acted', 'rational_fraction']
            >>> c.set_keys(fault="reward")
            Traceback (most recent call last):
            ...
            ValueError: SafetyCoordinator's keys must differ, got ['reward'] more than once
        """
        self._keys = self._keys.renamed(**keys)
        self.out_keys = self._keys.written(self._records_stall)
        parent = self.parent
        if parent is not None and hasattr(parent, "empty_cache"):
            parent.empty_cache()
        return self

    # ------------------------------------------------------------------ set-up
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The coordinator acts inside env steps only; called on data, it leaves it as is."""
        return tensordict

    _call = forward

    def _base_env(self):
        return None if self.parent is None else self.parent.base_env

    def _setup(self) -> None:
        """Looks at the env once: does it sub-step, and what are the action bounds."""
        if self._supervised is not None:
            return
        base = self._base_env()
        self._supervised = sub_steps(base)  # the env keeps the fast-loop contract
        if self._supervised:
            base.set_supervisor(self.supervise)
            self._now.lock = getattr(base, "decision_lock", None)  # (a wall-clock env's)
        parent = self.parent
        if parent is not None:
            space = getattr(parent.full_action_spec[self._keys.action], "space", None)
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
        td = TensorDict({self._keys.state: state}, batch_size=state.shape[:-1])
        return self.rational_policy(td).get(self._keys.action)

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
        hands_over = self._policy_calls().activate is not None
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
        activate = self._policy_calls().activate
        if activate is None:
            return
        rising = rational if was_active is None else rational & ~was_active.reshape(
            rational.shape)
        if bool(rising.any()):
            activate(state, mask=rising if rising.ndim else None)

    def _single_path(self, safety_state: torch.Tensor | np.ndarray) -> bool:
        """One robot with a set trigger (or a stall rule over one): the numpy fast path
        applies."""
        return safety_state.ndim == 1 and self.trigger.one_robot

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
            applied, rational, fault, emergency = self._one.decide(y, s, a)
            tally = self._now.acc
            if tally is None:
                self._now.acc = tally = Tally.like(rational, applied)
            stalled = rational and self._records_stall and self.trigger.stalled and not fault
            tally.add(applied, rational, fault, emergency, stalled)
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
        tally = self._now.acc
        if tally is None:
            self._now.acc = tally = Tally.like(out["rational"], out["applied"])
        tally.add(out["applied"], out["rational"], out["fault"], out["emergency"],
                  out.get("stall", 0))
        return out["applied"]

    def decide_single(self, safety_state: np.ndarray, state: np.ndarray | torch.Tensor,
                      learning_action: np.ndarray) -> tuple[np.ndarray, bool, bool, bool]:
        """:meth:`decide` for one robot (a trigger with ``one_robot``; float64 numpy vectors,
        ``state`` a vector or a tensor): the same decision without tensor dispatch, for the
        fast loop (:class:`~cogrun.envs.transforms.one_robot.OneRobotPath`). Returns
        ``(applied, rational, fault, emergency)``."""
        return self._one.decide(safety_state, state, learning_action)

    # ------------------------------------------------------------------ TorchRL hooks
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._setup()
        action = tensordict.get(self._keys.action, None)
        if action is None:
            raise KeyError(f"SafetyCoordinator needs the learning action {self._keys.action!r}")
        now = self._now
        now.learning_action, self._one.held = action, None
        if now.lock is None:  # (a wall-clock env's decisions since the last step are this one's)
            now.acc = None
        if self._supervised:
            return tensordict  # the base env calls supervise() at each fast sub-step
        for key in (self._keys.safety_state, self._keys.state):
            if tensordict.get(key, None) is None:
                raise KeyError(f"SafetyCoordinator needs {key!r} in the tensordict")
        k = self._keys
        applied = self.supervise(tensordict.get(k.safety_state), tensordict.get(k.state), action)
        tensordict.set(self._keys.action, applied)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
              ) -> TensorDictBase:
        proposed = self._now.learning_action
        acc = self._now.take() or self._held_step(proposed)
        values, rational = step_values(self._keys, acc, proposed, self._records_stall)
        weight, reward_key = self.activation_weight, self._keys.reward
        if isinstance(acc.n, int):  # one robot: the term is −1 when it acted, else 0
            if weight and rational:
                values[reward_key] = next_tensordict.get(reward_key) - weight
        elif weight:
            reward = next_tensordict.get(reward_key)
            values[reward_key] = reward + weight * values[self._keys.reward_term].to(reward.dtype)
        for key, value in values.items():  # (one set each: cheaper than update's checks)
            next_tensordict.set(key, value)
        self._now.learning_action = None
        return next_tensordict

    def _held_step(self, proposed: torch.Tensor) -> Tally:
        """A step with no decision: held by the emergency action on a wall-clock env
        (:meth:`_StepState.take`); on any other env that sub-steps, a bug."""
        if self._now.lock is None:
            raise RuntimeError("SafetyCoordinator saw no safety decision for this step: the "
                               "base env declares sub-steps (set_supervisor) but did not call "
                               "the supervisor")
        stop = self._emergency_action(proposed).detach().cpu().numpy().astype(np.float64)
        return Tally(1, 1, 0, stop.reshape(-1), False, True)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
               ) -> TensorDictBase:
        self._setup()
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if reset is not None and bool(reset.all()):
            reset = None
        self.trigger.reset(None if reset is None else reset.bool())
        self._now.take()  # (nothing of the last trip counts in the next)
        deactivate = getattr(self.rational_policy, "deactivate", None)
        if deactivate is not None:
            deactivate(None if reset is None else reset.reshape(-1).bool())
        zero = None if self.parent is None else \
            self.parent.full_action_spec[self._keys.action].zero()
        write_reset_keys(tensordict_reset, self._keys, self._records_stall, zero)
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        action_spec = parent.full_action_spec[self._keys.action] if parent is not None else None
        return add_key_specs(observation_spec, self._keys, self._records_stall, action_spec)
