"""``RuntimeMap``: what a robot has sensed in one life, for its Rational-Agent (no prior map).

The map lives in the odometry frame (the home base is the origin) and holds two things:

* **obstacles**: an occupancy grid of the rangefinder's points, placed by odometry at every scan
  (:meth:`RuntimeMap.add_points`). Trees do not move, so a cell once hit stays occupied;
* **hazards**: discs ``(x, y, ρ)`` felt through proprioception only (:meth:`RuntimeMap.feel`),
  never seen:

  - *soft ground* (a dead zone): the body accelerates less than its low-level controller asks,
    along its motion, for longer than a blink: the resistance
    ``⟨a_demanded − a_achieved, v̂⟩`` (:func:`resistance`) low-passed over ``resistance_tau``
    exceeds ``resistance_threshold``. A disc of radius ``zone_radius`` is marked, centred
    ``zone_ahead`` in front of the robot along its motion: soft ground is felt at its edge, and
    a dead zone is an area, so the disc stands for the part ahead, not yet driven over;
  - *a tilt* beyond ``tilt_threshold`` (a foot or wheel in a leaf-covered hole): a point
    ``tilt_offset`` under the body's low side (:func:`tilt_point`), radius ``hole_radius``.

A hazard's *rim* is its circle: :meth:`RuntimeMap.hazard_clearance` is the distance to the
nearest rim, negative inside a disc, so a safety state can count a remembered hazard as an
obstacle. :meth:`RuntimeMap.clearance_field` is the distance from every cell to the nearest
obstacle point or hazard disc (scipy's Euclidean distance transform), the planner's input
(:mod:`cogrun.navigation.planner`).

The map persists across the trips of a life (:meth:`state_dict`, :meth:`load_state_dict` for
the checkpoint) until :meth:`clear` (``forget``). Its counters ``version`` (obstacle cells
added) and ``hazard_version`` (hazards added) tell a planner when to replan.

Examples:
    >>> m = RuntimeMap((-2.0, 10.0, -3.0, 3.0), cell=0.2)
    >>> m.add_points(np.array([[4.0, 0.0], [4.1, 0.05]]))
    1
    >>> m.add_hazard((6.0, 1.0), radius=0.5)
    >>> round(m.hazard_clearance((6.0, 2.0)), 3)    # 1 m from the centre, 0.5 from the rim
    0.5
    >>> round(float(m.clearance_field()[m.cell_of((4.0, 1.0))]), 2)   # 1 m from the tree
    1.0
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

__all__ = ["HAZARD_KINDS", "RuntimeMap", "resistance", "tilt_point"]

HAZARD_KINDS = ("soft", "tilt")  # felt as: a shortfall of acceleration, a tilted body


def resistance(shortfall, velocity, min_speed: float = 0.05) -> float:
    """The part of the acceleration shortfall ``a_demanded − a_achieved`` (m/s², world frame)
    that opposes the motion: ``⟨shortfall, v / ‖v‖⟩``, 0 below ``min_speed`` (a robot standing
    still feels no ground). Soft ground drags at it; a slope the low-level controller cancels
    and firm ground do not.

    Examples:
        >>> resistance([-1.2, 0.0], [0.3, 0.0])    # achieved 1.2 m/s² more braking than asked
        -1.2
        >>> round(resistance([1.8, 0.5], [0.3, 0.0]), 6)   # the ground held it back 1.8 m/s²
        1.8
        >>> resistance([1.8, 0.0], [0.01, 0.0])
        0.0
    """
    vx, vy = float(velocity[0]), float(velocity[1])
    speed = math.hypot(vx, vy)
    if speed < min_speed:
        return 0.0
    return (float(shortfall[0]) * vx + float(shortfall[1]) * vy) / speed


def tilt_point(state, offset: float) -> tuple[float, float] | None:
    """The point ``offset`` under the low side of a body at ``state`` (``[x, y, z, roll, pitch,
    yaw, ...]``): where the foot or wheel that sank is. ``None`` for a level body.

    Examples:
        >>> tilt_point([0.0, 0.0, 0.3, 0.0, 0.4, 0.0], 0.3)   # nose down: the hole is ahead
        (0.3, 0.0)
    """
    roll, pitch, yaw = float(state[3]), float(state[4]), float(state[5])
    bx, by = math.cos(roll) * math.sin(pitch), -math.sin(roll)  # body z, horizontal part
    c, s = math.cos(yaw), math.sin(yaw)
    wx, wy = c * bx - s * by, s * bx + c * by  # towards the low side
    norm = math.hypot(wx, wy)
    if norm < 1e-9:
        return None
    return (round(float(state[0]) + offset * wx / norm, 12),
            round(float(state[1]) + offset * wy / norm, 12))


class RuntimeMap:
    """The robot's map of one life: sensed obstacle cells and felt hazard discs (see the module
    docstring).

    Args:
        extent: ``(x_min, x_max, y_min, y_max)`` of the grid, odometry frame (m). Points outside
            are dropped; the planner treats outside as closed.
        cell: the grid's cell size (m).
        zone_radius: ρ of a soft-ground hazard (m).
        zone_ahead: how far ahead of the robot, along its motion, the soft-ground disc is
            centred (m).
        hole_radius: ρ of a tilt hazard (m).
        resistance_threshold: low-passed resistance (m/s²) above which the ground is soft.
        resistance_tau: the low-pass time constant (s).
        tilt_threshold: tilt (rad, from level) beyond which a tilt is felt.
        tilt_offset: how far under the low side the tilt hazard is placed (m).
        spacing: a hazard of a kind is not added within this distance of one of the same kind.
        dt: the period of :meth:`feel` (the fast step, s).
    """

    def __init__(self, extent: tuple[float, float, float, float], cell: float = 0.2, *,
                 zone_radius: float = 1.0, zone_ahead: float = 0.5, hole_radius: float = 0.0,
                 resistance_threshold: float = 0.6, resistance_tau: float = 0.25,
                 tilt_threshold: float = 0.25, tilt_offset: float = 0.3,
                 spacing: float = 0.25, dt: float = 1.0 / 200.0) -> None:
        for name, value in (("cell", cell), ("resistance_threshold", resistance_threshold),
                            ("resistance_tau", resistance_tau), ("tilt_threshold",
                                                                 tilt_threshold),
                            ("spacing", spacing), ("dt", dt)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        for name, value in (("zone_radius", zone_radius), ("zone_ahead", zone_ahead),
                            ("hole_radius", hole_radius),
                            ("tilt_offset", tilt_offset)):
            if not value >= 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        self.cell = float(cell)
        self.zone_radius, self.hole_radius = float(zone_radius), float(hole_radius)
        self.zone_ahead = float(zone_ahead)
        self.resistance_threshold = float(resistance_threshold)
        self._alpha = 1.0 - math.exp(-float(dt) / float(resistance_tau))
        self.cos_tilt = math.cos(float(tilt_threshold))
        self.tilt_offset, self.spacing = float(tilt_offset), float(spacing)
        self.recenter(extent)

    def recenter(self, extent: tuple[float, float, float, float], label: str | None = None
                 ) -> None:
        """Covers ``extent`` from now on, empty, for the place ``label`` names (the same
        object: a planner and a navigator holding it see the new map)."""
        x0, x1, y0, y1 = (float(v) for v in extent)
        if not (x1 > x0 and y1 > y0) or not all(map(math.isfinite, (x0, x1, y0, y1))):
            raise ValueError(f"extent must be finite (x_min, x_max, y_min, y_max) with min < "
                             f"max, got {extent}")
        self.extent = (x0, x1, y0, y1)
        self.shape = (math.ceil((y1 - y0) / self.cell), math.ceil((x1 - x0) / self.cell))
        self.label = label  # what forest this is a map of (the env's own name for it)
        self.clear()

    # ------------------------------------------------------------------ memory
    def clear(self) -> None:
        """Forgets everything sensed and felt (a new forest, or ``forget()``)."""
        self.occupied = np.zeros(self.shape, dtype=bool)
        self.seen = np.zeros(self.shape, dtype=bool)  # within the sensor's reach once
        self._hazards = np.zeros((0, 3))
        self._kinds = np.zeros(0, dtype=np.int8)
        self.version = 0
        self.hazard_version = 0
        self.ticks = 0  # fast steps felt: the map's clock (a planner's replan period)
        self._felt = 0.0  # the low-passed resistance
        self._field: tuple[tuple[int, int, float], np.ndarray] | None = None  # (versions, slack)

    def state_dict(self) -> dict[str, Any]:
        """Everything the map holds (for a checkpoint)."""
        return {"extent": self.extent, "cell": self.cell, "label": self.label,
                "occupied": np.packbits(self.occupied).copy(),
                "seen": np.packbits(self.seen).copy(), "hazards": self._hazards.copy(),
                "kinds": self._kinds.copy(), "version": self.version,
                "hazard_version": self.hazard_version, "ticks": self.ticks, "felt": self._felt}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict` (of a map with the same cell size; its extent and
        label are taken)."""
        if float(state["cell"]) != self.cell:
            raise ValueError(f"the saved map has {state['cell']} m cells, this one {self.cell} m")
        self.recenter(tuple(state["extent"]), state.get("label"))
        n = self.shape[0] * self.shape[1]
        self.occupied = np.unpackbits(np.asarray(state["occupied"]))[:n].reshape(
            self.shape).astype(bool)
        self.seen = np.unpackbits(np.asarray(state["seen"]))[:n].reshape(self.shape).astype(bool)
        self._hazards = np.asarray(state["hazards"], dtype=np.float64).reshape(-1, 3).copy()
        self._kinds = np.asarray(state["kinds"], dtype=np.int8).copy()
        self.version, self.hazard_version = int(state["version"]), int(state["hazard_version"])
        self.ticks, self._felt = int(state["ticks"]), float(state["felt"])
        self._field = None

    # ------------------------------------------------------------------ the grid
    def cell_of(self, point) -> tuple[int, int]:
        """The ``(row, column)`` of the cell holding ``point`` (clamped into the grid)."""
        x0, _, y0, _ = self.extent
        i = math.floor((float(point[1]) - y0) / self.cell)  # (as add_points: not //)
        j = math.floor((float(point[0]) - x0) / self.cell)
        return min(max(i, 0), self.shape[0] - 1), min(max(j, 0), self.shape[1] - 1)

    def center_of(self, cells) -> np.ndarray:
        """The xy centres of ``cells`` (``[K, 2]`` rows and columns)."""
        cells = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
        x0, _, y0, _ = self.extent
        return np.column_stack([x0 + (cells[:, 1] + 0.5) * self.cell,
                                y0 + (cells[:, 0] + 0.5) * self.cell])

    def add_scan(self, origin, ends, hit) -> int:
        """One rangefinder scan from ``origin``: each ray's cells up to its end (``ends``,
        ``[R, 2]``: the hit point, or the range's end for a ray that hit nothing) are seen, and
        the ends of the rays that hit (``hit``, ``[R]`` bool) are obstacles (:meth:`add_points`);
        returns the new obstacle cells.

        Examples:
            >>> m = RuntimeMap((-5.0, 5.0, -5.0, 5.0), cell=0.5)
            >>> m.add_scan((0.0, 0.0), np.array([[3.0, 0.0], [0.0, 4.0]]), np.array([True, False]))
            1
            >>> bool(m.seen[m.cell_of((2.0, 0.0))]), bool(m.seen[m.cell_of((-2.0, 0.0))])
            (True, False)
        """
        o = np.asarray(origin, dtype=np.float64)[:2]
        ends = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
        if len(ends):
            seg = ends - o
            length = np.hypot(seg[:, 0], seg[:, 1])
            steps = max(1, math.ceil(float(length.max()) / (0.5 * self.cell)))
            t = np.linspace(0.0, 1.0, steps + 1)
            samples = o + t[None, :, None] * seg[:, None, :]  # [R, steps + 1, 2]
            self._mark(self.seen, samples.reshape(-1, 2))
        return self.add_points(ends[np.asarray(hit, dtype=bool).reshape(-1)])

    def _cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The row and column of each point, for the points inside the grid."""
        x0, _, y0, _ = self.extent
        j = np.floor((points[:, 0] - x0) / self.cell).astype(np.int64)
        i = np.floor((points[:, 1] - y0) / self.cell).astype(np.int64)
        inside = (i >= 0) & (i < self.shape[0]) & (j >= 0) & (j < self.shape[1])
        return i[inside], j[inside]

    def _mark(self, grid: np.ndarray, points: np.ndarray) -> None:
        i, j = self._cells(points)
        grid[i, j] = True

    def add_points(self, points) -> int:
        """Marks the cells of obstacle ``points`` (``[N, 2]``, odometry frame) occupied (and
        seen); returns how many cells are new (and bumps ``version`` when any is)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not len(pts):
            return 0
        i, j = self._cells(pts)
        new = ~self.occupied[i, j]
        if not new.any():
            return 0
        i, j = i[new], j[new]
        fresh = int(np.unique(i * self.shape[1] + j).size)
        self.occupied[i, j] = True
        self.seen[i, j] = True
        self.version += 1
        return fresh

    # ------------------------------------------------------------------ hazards
    @property
    def hazards(self) -> np.ndarray:
        """The felt hazards, rows ``(x, y, ρ)``."""
        return self._hazards

    @property
    def hazard_kinds(self) -> list[str]:
        """The kind of each hazard (``HAZARD_KINDS``)."""
        return [HAZARD_KINDS[k] for k in self._kinds]

    def add_hazard(self, point, radius: float, kind: str = "soft") -> None:
        """Remembers a hazard disc at ``point`` (what :meth:`feel` does when it feels one)."""
        if kind not in HAZARD_KINDS:
            raise ValueError(f"kind must be one of {HAZARD_KINDS}, got {kind!r}")
        if not radius >= 0:
            raise ValueError(f"radius must be >= 0, got {radius}")
        row = np.array([[float(point[0]), float(point[1]), float(radius)]])
        if not np.isfinite(row).all():
            raise ValueError(f"a hazard must be finite, got {row[0].tolist()}")
        self._hazards = np.concatenate([self._hazards, row])
        self._kinds = np.append(self._kinds, np.int8(HAZARD_KINDS.index(kind)))
        self.hazard_version += 1

    def _near(self, point: tuple[float, float], kind: int) -> bool:
        h = self._hazards[self._kinds == kind]
        if not len(h):
            return False
        d2 = (h[:, 0] - point[0]) ** 2 + (h[:, 1] - point[1]) ** 2
        return bool(d2.min() < self.spacing * self.spacing)

    def feel(self, state, shortfall) -> bool:
        """One fast step of proprioception: ``state`` (``[x, y, z, roll, pitch, yaw, v_x, v_y,
        ...]``) and the acceleration ``shortfall`` (``a_demanded − a_achieved``, world xy).
        Returns True when a new hazard was remembered."""
        self.ticks += 1
        felt = False
        r = resistance(shortfall, (state[6], state[7]))
        self._felt += self._alpha * (r - self._felt)
        if self._felt > self.resistance_threshold:
            vx, vy = float(state[6]), float(state[7])
            ahead = self.zone_ahead / max(math.hypot(vx, vy), 1e-9)
            here = (float(state[0]) + ahead * vx, float(state[1]) + ahead * vy)
            if not self._near(here, 0):
                self.add_hazard(here, self.zone_radius, "soft")
                felt = True
        if math.cos(float(state[3])) * math.cos(float(state[4])) < self.cos_tilt:
            point = tilt_point(state, self.tilt_offset)
            if point is not None and not self._near(point, 1):
                self.add_hazard(point, self.hole_radius, "tilt")
                felt = True
        return felt

    def hazard_clearance(self, point) -> float:
        """The distance from ``point`` to the nearest hazard rim (negative inside a disc;
        ``inf`` with no hazard)."""
        h = self._hazards
        if not len(h):
            return math.inf
        d = np.hypot(h[:, 0] - float(point[0]), h[:, 1] - float(point[1])) - h[:, 2]
        return float(d.min())

    # ------------------------------------------------------------------ for the planner
    def snapshot(self) -> RuntimeMap:
        """A copy of the map as it is now, which later senses and feels leave as it is (to
        plan on in another thread while this one goes on growing)."""
        out = copy.copy(self)
        out.occupied, out.seen = self.occupied.copy(), self.seen.copy()
        out._hazards, out._kinds = self._hazards.copy(), self._kinds.copy()
        return out

    def clearance_field(self, slack: float = 0.0) -> np.ndarray:
        """``[rows, columns]``: the distance (m) from each cell centre to the nearest occupied
        cell centre (scipy's exact Euclidean distance transform; 0 on one) plus ``slack``, or
        to the nearest hazard rim (negative inside the disc; a disc is exact, so no slack),
        cached until the map changes. ``slack`` allows for the grid: a point sensed anywhere
        in its cell, a robot anywhere in its own (up to ``cell·√2`` for both)."""
        key = (self.version, self.hazard_version, float(slack))
        if self._field is not None and self._field[0] == key:
            return self._field[1]
        from scipy.ndimage import distance_transform_edt

        if self.occupied.any():
            field = distance_transform_edt(~self.occupied) * self.cell + float(slack)
        else:
            field = np.full(self.shape, np.inf)
        if len(self._hazards):
            field = np.minimum(field, self._hazard_field())
        self._field = (key, field)
        return field

    def _hazard_field(self) -> np.ndarray:
        """The signed distance from each cell centre to the nearest hazard rim."""
        x0, _, y0, _ = self.extent
        xs = x0 + (np.arange(self.shape[1]) + 0.5) * self.cell
        ys = y0 + (np.arange(self.shape[0]) + 0.5) * self.cell
        out = np.full(self.shape, np.inf)
        for x, y, rho in self._hazards:
            d = np.hypot(xs[None, :] - x, ys[:, None] - y) - rho
            np.minimum(out, d, out=out)
        return out
