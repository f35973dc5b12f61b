"""Procedural wild-forest worlds for ``ForestNav`` (issue 4): trees, terrain, holes, dead zones.

A world is a pure function of its :class:`WorldConfig` and a seed: trees are Poisson-disk placed
(Bridson's algorithm) with radii drawn per world, the home base and the goal keep clearings, the
terrain is a seeded heightfield (roughness plus swales), and leaf-covered holes and dead zones are
discs the perception does not see. :func:`world_mjcf` turns a world into MJCF.

Examples:
    >>> w = generate_world(PRESETS["stones"], seed=0)
    >>> w.trees.shape[1], bool(w.clearance(w.goal) > PRESETS["stones"].clearing)
    (3, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from cogrun.checks import check_integer

__all__ = ["PRESETS", "World", "WorldConfig", "draw_world", "generate_world", "world_mjcf"]


@dataclass(frozen=True)
class WorldConfig:
    """What a forest world is drawn from (lengths in metres)."""

    size: tuple[float, float] = (40.0, 16.0)  # x extent (home to goal) and y extent
    goal_distance: float = 30.0
    tree_density: float = 0.08  # trees per m² (at most what the spacing allows)
    tree_radius: tuple[float, float] = (0.10, 0.30)
    min_spacing: float = 1.6  # centre-to-centre, the Poisson-disk radius
    clearing: float = 2.0  # free radius around home and goal
    roughness: float = 0.03  # std of the terrain noise (m)
    swales: int = 2  # shallow troughs across the path
    holes: int = 2  # leaf-covered holes (unseen by perception)
    dead_zones: int = 1  # areas whose demands exceed the robot
    friction: float = 0.9
    hole_depth: float = 0.12  # depth of the leaf-covered pits carved into the terrain
    cell: float = 0.2  # heightfield resolution (m)
    bump: float = 0.6  # correlation length of the roughness (m)

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first inconsistent field."""
        if self.tree_density < 0:
            raise ValueError(f"tree_density must be >= 0, got {self.tree_density}")
        lo, hi = self.tree_radius
        if not 0 < lo <= hi:
            raise ValueError(f"tree_radius must be (low, high) with 0 < low <= high, got "
                             f"{self.tree_radius}")
        if self.min_spacing <= 2 * hi:
            raise ValueError(f"min_spacing {self.min_spacing} must exceed twice the largest "
                             f"tree radius {hi}: trees would overlap")
        if not 0 < self.goal_distance < self.size[0]:
            raise ValueError(f"goal_distance must be in (0, {self.size[0]}), got "
                             f"{self.goal_distance}")
        for name in ("cell", "bump"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("roughness", "clearing", "friction", "hole_depth"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("swales", "holes", "dead_zones"):
            value = getattr(self, name)
            check_integer(value, name, 0)


# The three non-stationary worlds of the paper's Fig. 4.
PRESETS: dict[str, WorldConfig] = {
    "stones": WorldConfig(),
    "leaves": WorldConfig(tree_density=0.10, roughness=0.05, holes=4, friction=0.7),
    "rocky_path": WorldConfig(size=(40.0, 8.0), tree_density=0.14, min_spacing=1.4,
                              roughness=0.06, swales=3, holes=3, dead_zones=2, friction=1.0),
}


@dataclass
class World:
    """A drawn world: ``trees`` rows ``(x, y, r)``; ``holes`` and ``dead_zones`` rows
    ``(x, y, r)``; ``heights`` the terrain heights (``[ny, nx]``, lowest point 0) on a grid of
    ``config.cell`` over ``[0, size_x] × [0, size_y]``; ``home`` and ``goal`` in xy."""

    config: WorldConfig
    seed: int
    home: np.ndarray
    goal: np.ndarray
    trees: np.ndarray
    holes: np.ndarray
    dead_zones: np.ndarray
    heights: np.ndarray = field(repr=False)

    def clearance(self, point) -> float:
        """Distance from ``point`` (xy) to the nearest obstacle: a tree surface or the fence
        around the world (negative outside it)."""
        x, y = float(point[0]), float(point[1])
        w, h = self.config.size
        fence = min(x, w - x, y, h - y)
        if len(self.trees) == 0:
            return fence
        d = np.hypot(self.trees[:, 0] - x, self.trees[:, 1] - y)
        return min(float((d - self.trees[:, 2]).min()), fence)

    def height_at(self, x: float, y: float) -> float:
        """Terrain height at ``(x, y)`` (bilinear, as MuJoCo's heightfield triangles are close
        to it; clamped to the world's edge)."""
        ny, nx = self.heights.shape
        w, h = self.config.size
        fx = min(max(x / w * (nx - 1), 0.0), nx - 1.000001)
        fy = min(max(y / h * (ny - 1), 0.0), ny - 1.000001)
        i, j = int(fy), int(fx)
        ty, tx = fy - i, fx - j
        z = self.heights
        return float((1 - ty) * ((1 - tx) * z[i, j] + tx * z[i, j + 1])
                     + ty * ((1 - tx) * z[i + 1, j] + tx * z[i + 1, j + 1]))

    def clearance_map(self, step: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(xs, ys, c)``: :meth:`clearance` on the grid ``xs × ys`` of spacing ``step``
        (``c[i, j]`` at ``(xs[j], ys[i])``)."""
        if not step > 0:
            raise ValueError(f"step must be > 0, got {step}")
        w, h = self.config.size
        xs, ys = np.arange(0.0, w + 1e-9, step), np.arange(0.0, h + 1e-9, step)
        x, y = np.meshgrid(xs, ys)
        c = np.minimum(np.minimum(x, w - x), np.minimum(y, h - y))
        for tx, ty, r in self.trees:
            c = np.minimum(c, np.hypot(x - tx, y - ty) - r)
        return xs, ys, c

    def widest_route(self, step: float = 0.1) -> float:
        """The bottleneck clearance of the widest route from home to the goal: the largest
        ``c`` such that some path keeps :meth:`clearance` ``≥ c`` all the way. A robot whose
        safety set asks ``d_min ≥ d₀`` can cross this forest only if ``d₀`` is below it. This is
        computed on a ``step`` grid (4-neighbour moves, a max-min search), so it is within
        ``step`` of the continuous value.

        Examples:
            >>> w = generate_world(PRESETS["stones"], seed=0)
            >>> 0.55 < w.widest_route() < min(w.clearance(w.home), w.clearance(w.goal))
            True
        """
        import heapq

        xs, ys, c = self.clearance_map(step)

        def cell(point) -> tuple[int, int]:
            return (int(np.clip(round(point[1] / step), 0, len(ys) - 1)),
                    int(np.clip(round(point[0] / step), 0, len(xs) - 1)))

        start, goal = cell(self.home), cell(self.goal)
        best = np.full(c.shape, -np.inf)
        best[start] = c[start]
        heap = [(-float(c[start]), start)]
        while heap:
            neg, (i, j) = heapq.heappop(heap)
            if (i, j) == goal:
                return -neg
            if -neg < best[i, j]:
                continue  # a wider way here was found already
            for u, v in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if 0 <= u < c.shape[0] and 0 <= v < c.shape[1]:
                    width = min(-neg, float(c[u, v]))
                    if width > best[u, v]:
                        best[u, v] = width
                        heapq.heappush(heap, (-width, (u, v)))
        return -math.inf  # (the grid is connected: not reached)

    def inside(self, discs: np.ndarray, point) -> int:
        """The index of the first of ``discs`` (rows ``(x, y, r)``) that holds ``point`` (xy),
        or -1."""
        if len(discs) == 0:
            return -1
        d = np.hypot(discs[:, 0] - point[0], discs[:, 1] - point[1])
        hit = np.flatnonzero(d < discs[:, 2])
        return int(hit[0]) if len(hit) else -1


def _poisson_disk(rng: np.random.Generator, size, radius: float, k: int = 20) -> np.ndarray:
    """Bridson's Poisson-disk sampling of the rectangle ``[0, w] × [0, h]``."""
    w, h = size
    cell = radius / math.sqrt(2)
    gw, gh = math.ceil(w / cell), math.ceil(h / cell)
    grid = -np.ones((gw, gh), dtype=int)
    points = [np.array([rng.uniform(0, w), rng.uniform(0, h)])]
    grid[int(points[0][0] / cell), int(points[0][1] / cell)] = 0
    active = [0]
    while active:
        i = active[rng.integers(len(active))]
        for _ in range(k):
            angle = rng.uniform(0, 2 * math.pi)
            dist = rng.uniform(radius, 2 * radius)
            p = points[i] + dist * np.array([math.cos(angle), math.sin(angle)])
            if not (0 <= p[0] < w and 0 <= p[1] < h):
                continue
            gx, gy = int(p[0] / cell), int(p[1] / cell)
            near = grid[max(gx - 2, 0):gx + 3, max(gy - 2, 0):gy + 3]
            if all(np.linalg.norm(points[j] - p) >= radius for j in near[near >= 0]):
                grid[gx, gy] = len(points)
                points.append(p)
                active.append(len(points) - 1)
                break
        else:
            active.remove(i)
    return np.array(points)


def _smooth_noise(rng: np.random.Generator, shape, std: float, width: float) -> np.ndarray:
    """Gaussian noise blurred over ``width`` cells (bumps, not spikes), rescaled to ``std``."""
    noise = rng.normal(0.0, 1.0, size=shape)
    if width > 1:
        k = np.arange(-int(2 * width), int(2 * width) + 1)
        kernel = np.exp(-0.5 * (k / width) ** 2)
        kernel /= kernel.sum()
        for axis in (0, 1):
            noise = np.apply_along_axis(np.convolve, axis, noise, kernel, mode="same")
    return noise * (std / max(float(noise.std()), 1e-12))


def generate_world(config: WorldConfig | str, seed: int, **overrides) -> World:
    """Draws the world of ``config`` (or a preset name) for ``seed``; ``overrides`` replace
    config fields. The same arguments always give the same world."""
    if isinstance(config, str):
        if config not in PRESETS:
            raise ValueError(f"unknown world preset {config!r}; presets: {sorted(PRESETS)}")
        config = PRESETS[config]
    config = replace(config, **overrides)
    config.validate()
    rng = np.random.default_rng(seed)
    w, h = config.size
    home = np.array([(w - config.goal_distance) / 2, h / 2])
    goal = home + np.array([config.goal_distance, 0.0])
    candidates = _poisson_disk(rng, config.size, config.min_spacing)
    # thin the maximal Poisson-disk set to the asked density (it caps what is reachable)
    keep_share = min(1.0, config.tree_density * w * h / max(len(candidates), 1))
    candidates = candidates[rng.random(len(candidates)) < keep_share]
    radii = rng.uniform(*config.tree_radius, size=len(candidates))
    free = np.ones(len(candidates), dtype=bool)
    for centre in (home, goal):
        free &= np.linalg.norm(candidates - centre, axis=1) - radii > config.clearing
    trees = np.column_stack([candidates[free], radii[free]]) if free.any() else np.zeros((0, 3))

    def discs(n: int, r_range: tuple[float, float]) -> np.ndarray:
        out = []
        while len(out) < n:
            centre = np.array([rng.uniform(home[0] + config.clearing, goal[0] - config.clearing),
                               rng.uniform(0.2 * h, 0.8 * h)])
            r = rng.uniform(*r_range)
            if len(trees) and (np.linalg.norm(trees[:, :2] - centre, axis=1) - trees[:, 2]
                               < r).any():
                continue  # keep holes and dead zones off the trees
            out.append([*centre, r])
        return np.array(out).reshape(-1, 3)

    holes = discs(config.holes, (0.25, 0.4))
    dead_zones = discs(config.dead_zones, (0.8, 1.5))
    nx, ny = round(w / config.cell) + 1, round(h / config.cell) + 1
    heights = _smooth_noise(rng, (ny, nx), config.roughness, config.bump / config.cell)
    xs, ys = np.linspace(0, w, nx), np.linspace(0, h, ny)
    for _ in range(config.swales):
        x0, width = rng.uniform(home[0] + 3, goal[0] - 3), rng.uniform(1.0, 2.5)
        heights -= 0.15 * np.exp(-((xs[None, :] - x0) / width) ** 2)
    for x, y, r in holes:  # a pit under the leaves: flat-bottomed, hole_depth below its rim
        pit = np.hypot(xs[None, :] - x, ys[:, None] - y) < r
        if pit.any():
            heights[pit] = heights[pit].max() - config.hole_depth
    heights -= heights.min()
    return World(config, seed, home, goal, trees, holes, dead_zones, heights)


def draw_world(config: WorldConfig, seed: int, trip: int = 0,
               density_jitter: float = 0.25) -> World:
    """The forest a ``ForestNav(seed=seed)`` life drives in trip ``trip`` (``0`` for every
    trip of a life with one forest): a pure function of the life's seed and the trip, the tree
    density drawn within ``±density_jitter`` of ``config``'s. A life that resumes, or a script
    that asks which forests a set of seeds gets, redraws exactly the same world.

    Examples:
        >>> a = draw_world(PRESETS["stones"], seed=1)
        >>> b = draw_world(PRESETS["stones"], seed=1)
        >>> a.seed == b.seed and bool((a.trees == b.trees).all())
        True
    """
    rng = np.random.default_rng([int(seed), int(trip)])
    world_seed = int(rng.integers(2**31))
    if density_jitter and config.tree_density > 0:
        factor = rng.uniform(1 - density_jitter, 1 + density_jitter)
        config = replace(config, tree_density=config.tree_density * factor)
    return generate_world(config, seed=world_seed)


def world_mjcf(world: World, robot_xml: str = "", timestep: float = 0.002) -> str:
    """MJCF of the world (terrain heightfield, tree cylinders, goal marker) around
    ``robot_xml`` (a ``<body>`` string).

    Trees and the fence around the world are the only geoms in group 1 (what a rangefinder
    restricted to that group sees) and collide through contype/conaffinity bit 2; the terrain
    uses bit 1. The leaf covers of the
    holes and the dead zones are drawn (group 2) but never collide and are never seen."""
    w, h = world.config.size
    ny, nx = world.heights.shape
    heights = world.heights
    top = max(float(heights.max()), 1e-3)
    # MuJoCo's elevation rows run from +y to -y: flip, so row i of ``heights`` sits at y_i
    data = " ".join(f"{v / top:.4f}" for v in heights[::-1].reshape(-1))
    trees = "\n".join(
        f'    <geom name="tree{i}" type="cylinder" pos="{x:.3f} {y:.3f} 1.5" '
        f'size="{r:.3f} 1.5" rgba="0.35 0.25 0.15 1" group="1" contype="2" conaffinity="2"/>'
        for i, (x, y, r) in enumerate(world.trees)
    )
    covers = "\n".join(
        f'    <geom name="{kind}{i}" type="cylinder" pos="{x:.3f} {y:.3f} '
        f'{world.height_at(x, y) + 0.01:.3f}" size="{r:.3f} 0.005" rgba="{rgba}" group="2" '
        f'contype="0" conaffinity="0"/>'
        for kind, discs, rgba in (("hole", world.holes, "0.45 0.35 0.1 0.6"),
                                  ("deadzone", world.dead_zones, "0.25 0.15 0.05 0.5"))
        for i, (x, y, r) in enumerate(discs)
    )
    # the fence around the world: seen by the rangefinder and solid, like the trees (the
    # heightfield ends at the edge: without it a robot could drive off the world)
    fence = "\n".join(
        f'    <geom name="wall{i}" type="box" pos="{x:.3f} {y:.3f} 1.5" size="{sx:.3f} '
        f'{sy:.3f} 1.5" rgba="0.4 0.4 0.45 0.3" group="1" contype="2" conaffinity="2"/>'
        for i, (x, y, sx, sy) in enumerate(((w / 2, -0.05, w / 2 + 0.1, 0.05),
                                            (w / 2, h + 0.05, w / 2 + 0.1, 0.05),
                                            (-0.05, h / 2, 0.05, h / 2),
                                            (w + 0.05, h / 2, 0.05, h / 2))))
    gx, gy = world.goal
    return f"""<mujoco model="forest_{world.seed}">
  <option timestep="{timestep}"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <asset>
    <hfield name="terrain" nrow="{ny}" ncol="{nx}" size="{w / 2} {h / 2} {top:.4f} 0.1"
            elevation="{data}"/>
  </asset>
  <worldbody>
    <light pos="{w / 2} {h / 2} 20" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="hfield" hfield="terrain" pos="{w / 2} {h / 2} 0"
          friction="{world.config.friction} 0.005 0.0001" rgba="0.3 0.4 0.2 1"
          contype="1" conaffinity="1"/>
{trees}
{fence}
{covers}
    <site name="goal" pos="{gx:.3f} {gy:.3f} {world.height_at(gx, gy) + 0.05:.3f}" size="0.3"
          rgba="0 1 0 0.5"/>
{robot_xml}
  </worldbody>
</mujoco>
"""
