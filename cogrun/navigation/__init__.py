"""Navigation: the Rational-Agent's world on a ground robot, in numpy. Layer 4 of 8 (safety →
replay → modules → **navigation** → envs → runtime → experiments → cli): it builds on the
modules' :class:`~cogrun.modules.StatePolicy` and imports no env. :class:`RuntimeMap` is what
the robot has learnt of its surroundings (trees seen, hazards felt, dead zones met), the
:class:`RoutePlanner` plans and replans a route on it, :func:`cbf_constraints` and
:func:`cbf_qp_2d` are the exact 2-D CBF-QP, and :class:`CBFNavigator` is the forest's
Rational-Agent: it follows the route through the CBF filter (paper, "Rational-Agent"), its
settings in :class:`Tracking` and :class:`RouteRules`; :mod:`.tracking` holds the robot's
low-level tracking law, once, for the navigator, the forest's controller and its shield model.
"""

from cogrun.navigation.cbf import cbf_constraints, cbf_qp_2d
from cogrun.navigation.navigator import CBFNavigator
from cogrun.navigation.planner import RoutePlanner
from cogrun.navigation.runtime_map import HAZARD_KINDS, RuntimeMap
from cogrun.navigation.tracking import RouteRules, Tracking

__all__ = [
           "HAZARD_KINDS",
           "CBFNavigator",
           "RoutePlanner",
           "RouteRules",
           "RuntimeMap",
           "Tracking",
           "cbf_constraints",
           "cbf_qp_2d",
]
