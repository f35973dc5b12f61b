"""The cameras of ``ForestNav``: the chase view a person watches and the robot's depth camera.

:class:`ForestCameras` renders one MuJoCo model offscreen (``MUJOCO_GL=egl``), keeping one
renderer per image size and kind; :func:`depth_feature` is the fixed encoder that turns the
forward depth image into the learning feature ``z`` (``ForestNav(perception="depth")``).

Examples:
    >>> depth = np.full((32, 96), 8.0); depth[13:16, 40:56] = 2.0   # something ahead
    >>> z = depth_feature(depth, features=6, ray_range=8.0)
    >>> z.tolist()
    [1.0, 1.0, 0.25, 0.25, 1.0, 1.0]
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["ForestCameras", "depth_feature"]


def depth_feature(depth: np.ndarray, features: int, ray_range: float) -> np.ndarray:
    """The fixed encoder of a depth image ``[rows, columns]`` (m): its rows at and just above
    the horizon (obstacles, no ground), column minimum, pooled into ``features`` sectors,
    divided by the range (camera depth, not Euclidean range: off-axis obstacles read nearer
    than they are)."""
    h = depth.shape[0]
    band = depth[h // 2 - 3: h // 2]  # at and just above the horizon: obstacles, no ground
    cols = band.min(0)
    w = (len(cols) // features) * features
    sectors = cols[:w].reshape(features, -1).min(1)
    return np.clip(sectors, 0.0, ray_range) / ray_range


class ForestCameras:
    """The chase camera (RGB) and the forward depth camera (``eye``) of a ForestNav model.

    Args:
        model, data: the MuJoCo model (with cameras ``chase`` and ``eye``) and its data.
        depth_size: the depth image's ``(rows, columns)``.

    Examples:
        >>> from cogrun.envs import ForestNav
        >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
        >>> _ = env.reset()
        >>> cameras = ForestCameras(env.model, env.data, depth_size=(8, 16))
        >>> cameras.depth().shape, cameras.rgb(64, 48).shape
        ((8, 16), (48, 64, 3))
        >>> cameras.close()
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 depth_size: tuple[int, int]) -> None:
        self.model, self.data, self.depth_size = model, data, depth_size
        self._renderers: dict[tuple[int, int, bool], mujoco.Renderer] = {}

    def _renderer(self, width: int, height: int, depth: bool) -> mujoco.Renderer:
        key = (width, height, depth)
        renderer = self._renderers.get(key)
        if renderer is None:
            renderer = mujoco.Renderer(self.model, height=height, width=width)
            if depth:
                renderer.enable_depth_rendering()
            self._renderers[key] = renderer
        return renderer

    def depth(self) -> np.ndarray:
        """The forward depth camera (``eye``), metres, ``depth_size`` pixels."""
        h, w = self.depth_size
        renderer = self._renderer(w, h, True)
        renderer.update_scene(self.data, camera="eye")
        return renderer.render()

    def rgb(self, width: int = 480, height: int = 320) -> np.ndarray:
        """An RGB frame from the chase camera, ``[height, width, 3]`` ``uint8``."""
        renderer = self._renderer(width, height, False)
        renderer.update_scene(self.data, camera="chase")
        return renderer.render()

    def close(self) -> None:
        """Closes every renderer (a later frame makes new ones)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers = {}
