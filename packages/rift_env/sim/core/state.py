"""Every vehicle's state in struct-of-arrays form.

:class:`TrafficState` holds three arrays with room for ``capacity`` vehicles; the first ``n`` columns
(``n`` is kept by the stepper) are the vehicles on the road, in the order in which they entered it
(the order of :attr:`rift_env.sim.traffic.TrafficRoad.vehicles`, which the rule-based drivers are
evaluated in):

* ``f`` ``(F_ROWS, capacity)`` float64, one row per quantity (``F_*``);
* ``i`` ``(I_ROWS, capacity)`` int64, one row per quantity (``I_*``);
* ``route`` ``(capacity, route_capacity)`` int64: the lane ids of each vehicle's route, from the
  current lane (normally) to its end, ``i[I_ROUTE_LEN]`` of them.

Rows of ``f``:

=================  =====  ==============================================================================
``F_X, F_Y``       m      centre position
``F_HEADING``      rad    heading (not wrapped, as highway-env integrates it)
``F_SPEED``        m/s    speed
``F_S, F_R``       m      coordinates on the current lane (highway-env ``local_coordinates``)
``F_TARGET_SPEED`` m/s    the desired speed of the last decision (highway-env ``target_speed``)
``F_TIMER``        s      time since the last MOBIL decision (highway-env ``IDMVehicle.timer``)
``F_STOP``         m      distance along the route to a stop point (junction), NaN for none
``F_ACC``          m/s2   acceleration command of the last step
``F_STEER``        rad    steering command of the last step
``F_SPEED_FACTOR`` 1      desired speed as a factor of the lane speed limit
``F_TIME_HEADWAY`` s      IDM time gap
``F_POLITENESS``   1      MOBIL politeness
``F_DELTA``        1      IDM acceleration exponent
=================  =====  ==============================================================================

Rows of ``i``: ``I_ID`` (vehicle id, the AV is 0), ``I_ROLE`` (``ROLE_AV``, ``ROLE_BV``, ``ROLE_CBV``),
``I_LANE`` and ``I_TARGET`` (lane ids: current lane and the lane steered to), ``I_ROUTE_LEN``,
``I_GOAL`` (goal lane id, -1 for none), ``I_CRASHED`` (0/1), ``I_LANE_CHANGE`` (0/1: MOBIL and
mandatory lane changes on), ``I_HOLDER`` (the junction lane it holds, -1), ``I_REQUEST`` and
``I_REQUEST_STEP`` (the junction lane it requests and the step it first did, -1), ``I_EXTERNAL`` (0/1:
driven from outside this step, with the controls in ``F_ACC``/``F_STEER``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

F_X, F_Y, F_HEADING, F_SPEED, F_S, F_R, F_TARGET_SPEED, F_TIMER, F_STOP, F_ACC, F_STEER = range(11)
F_SPEED_FACTOR, F_TIME_HEADWAY, F_POLITENESS, F_DELTA = range(11, 15)
F_ROWS = 15
I_ID, I_ROLE, I_LANE, I_TARGET, I_ROUTE_LEN, I_GOAL, I_CRASHED, I_LANE_CHANGE = range(8)
I_HOLDER, I_REQUEST, I_REQUEST_STEP, I_EXTERNAL = range(8, 12)
I_ROWS = 12
ROLE_AV, ROLE_BV, ROLE_CBV = 0, 1, 2
ROLES = {"av": ROLE_AV, "bv": ROLE_BV, "cbv": ROLE_CBV}


@dataclass(frozen=True)
class TrafficState:
    """The arrays of all vehicles (see the module docstring for rows, shapes and units)."""

    f: np.ndarray
    i: np.ndarray
    route: np.ndarray

    @classmethod
    def empty(cls, capacity: int, route_capacity: int) -> TrafficState:
        """State arrays for ``capacity`` vehicles with ``route_capacity`` route lanes each, all unused
        (ids and lanes -1, stop distances NaN)."""
        f = np.zeros((F_ROWS, capacity))
        f[F_STOP] = np.nan
        i = np.full((I_ROWS, capacity), -1, dtype=np.int64)
        return cls(f, i, np.full((capacity, route_capacity), -1, dtype=np.int64))

    @property
    def capacity(self) -> int:
        """Vehicles the arrays have room for (columns)."""
        return self.f.shape[1]

    @property
    def route_capacity(self) -> int:
        """Route lanes per vehicle the arrays have room for."""
        return self.route.shape[1]

    def grown(self, capacity: int, route_capacity: int) -> TrafficState:
        """A copy with room for at least ``capacity`` vehicles and ``route_capacity`` route lanes."""
        out = TrafficState.empty(max(capacity, self.capacity), max(route_capacity, self.route_capacity))
        out.f[:, :self.capacity] = self.f
        out.i[:, :self.capacity] = self.i
        out.route[:self.capacity, :self.route_capacity] = self.route
        return out

    def compact(self, n: int, keep: np.ndarray) -> int:
        """Keep the vehicles ``keep`` (bool ``(n,)``) of the first ``n``, in order; returns the new count."""
        idx = np.flatnonzero(keep)
        m = idx.size
        self.f[:, :m] = self.f[:, idx]
        self.i[:, :m] = self.i[:, idx]
        self.route[:m] = self.route[idx]
        self.f[:, m:n] = 0.0
        self.f[F_STOP, m:n] = np.nan
        self.i[:, m:n] = -1
        self.route[m:n] = -1
        return m

    def lane_route(self, k: int | np.integer) -> np.ndarray:
        """The route lane ids of vehicle column ``k``."""
        return self.route[k, :self.i[I_ROUTE_LEN, k]]
