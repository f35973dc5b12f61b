"""``ForestNav``'s settings, as small frozen dataclasses: its rates (:class:`Rates`), what the
robot senses (:class:`Sensing`) and how each trip's world is drawn (:class:`WorldDraw`). Each
checks itself when it is built, and names what is wrong.

Examples:
    >>> Rates().substeps, Rates().physics_per_fast, Rates(perception_hz=40.0).fast_per_scan
    (10, 2, 5)
    >>> Rates(physics_hz=300.0, fast_hz=150.0)
    Traceback (most recent call last):
    ...
    ValueError: fast_hz / learning_hz must be an integer multiple, got 150.0 and 20.0
    >>> Sensing(rays=100)
    Traceback (most recent call last):
    ...
    ValueError: rays (100) must be a multiple of features (24)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cogrun.checks import check_integer

__all__ = ["Rates", "Sensing", "WorldDraw"]


def _ratio(high: float, low: float, names: str) -> int:
    r = high / low
    if r < 1 or abs(r - round(r)) > 1e-9:
        raise ValueError(f"{names} must be an integer multiple, got {high} and {low}")
    return round(r)


@dataclass(frozen=True)
class Rates:
    """The rates (Hz), integer multiples of each other (docs/DESIGN.md, "Multi-rate
    execution"): physics at ``physics_hz``, the fast step at ``fast_hz`` (the low-level
    controller, the coordinator's supervisor, ``d_min``), the learning step at
    ``learning_hz``, the rangefinder cast at ``perception_hz`` (``None``: the learning
    rate)."""

    physics_hz: float = 400.0
    fast_hz: float = 200.0
    learning_hz: float = 20.0
    perception_hz: float | None = None

    def __post_init__(self) -> None:
        self.physics_per_fast  # noqa: B018 - each ratio checks itself
        self.substeps  # noqa: B018
        self.fast_per_scan  # noqa: B018
        _ratio(self.scan_hz, self.learning_hz, "perception_hz / learning_hz")

    @property
    def scan_hz(self) -> float:
        """The rangefinder's rate."""
        return self.learning_hz if self.perception_hz is None else self.perception_hz

    @property
    def physics_per_fast(self) -> int:
        return _ratio(self.physics_hz, self.fast_hz, "physics_hz / fast_hz")

    @property
    def substeps(self) -> int:
        """Fast steps to a learning step."""
        return _ratio(self.fast_hz, self.learning_hz, "fast_hz / learning_hz")

    @property
    def fast_per_scan(self) -> int:
        return _ratio(self.fast_hz, self.scan_hz, "fast_hz / perception_hz")


@dataclass(frozen=True)
class Sensing:
    """What the robot senses and keeps: ``perception`` (``"rangefinder"``, or ``"depth"``: the
    learning feature z from the forward depth camera of ``depth_size`` pixels; the safety state
    and the navigator keep the rangefinder), the rangefinder fan (``rays`` over 360°, out to
    ``ray_range`` m, pooled to ``features``, the size of z), and ``memory``: keep a
    :class:`~cogrun.navigation.RuntimeMap` of what the robot senses and feels, for the trips
    of one forest (``map_options``: the map's keyword arguments); ``False``: a memoryless
    robot (no remembered hazards, no route)."""

    perception: str = "rangefinder"
    rays: int = 192
    ray_range: float = 8.0
    features: int = 24
    depth_size: tuple[int, int] = (32, 96)
    memory: bool = True
    map_options: dict[str, float] | None = field(default=None, hash=False)

    def __post_init__(self) -> None:
        if self.perception not in ("rangefinder", "depth"):
            raise ValueError(f"perception must be 'rangefinder' or 'depth', got "
                             f"{self.perception!r}")
        for name in ("rays", "features"):
            check_integer(getattr(self, name), name, 1)
        if self.rays % self.features:
            raise ValueError(f"rays ({self.rays}) must be a multiple of features "
                             f"({self.features})")
        if not self.ray_range > 0:
            raise ValueError(f"ray_range must be > 0, got {self.ray_range}")


@dataclass(frozen=True)
class WorldDraw:
    """How a trip's world is drawn: ``per_episode`` a new world (and tree density,
    ±``density_jitter``) each episode, ``False`` the first one kept; ``goal`` overrides the goal
    (xy, world frame; a goal inside or touching a tree is refused)."""

    per_episode: bool = True
    density_jitter: float = 0.25
    goal: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.density_jitter < 1:
            raise ValueError(f"density_jitter must be in [0, 1), got {self.density_jitter}")
