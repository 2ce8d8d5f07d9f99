"""A traffic core over arrays: the rule-based traffic of :mod:`rift_env.sim` as compiled kernels.

The data flows through four stages, one module each:

1. :mod:`~rift_env.sim.core.lanes`: the lanes of a road network compiled once into arrays
   (:class:`~rift_env.sim.core.lanes.CompiledLanes`): highway-env's own formulas for position, heading,
   local coordinates and width of every lane class (``StraightLane``, ``CircularLane``, ``SineLane``,
   ``PolyLaneFixedWidth``/``PolyLane``), a polyline with an arc-length table per lane, and the
   topology (successors, predecessors, side lanes) of the :class:`~rift_env.road.lane_graph.LaneGraph`.
   :mod:`~rift_env.sim.core.junction_tables` compiles the right-of-way structure of
   :class:`~rift_env.sim.junction.JunctionManager` (reserved lanes, conflicts, yield relations and
   conflict zones) into arrays too.
2. :mod:`~rift_env.sim.core.state`: every vehicle's state in struct-of-arrays form
   (:class:`~rift_env.sim.core.state.TrafficState`), rows documented with shapes and units.
3. :mod:`~rift_env.sim.core.kernels`: numba kernels over all vehicles at once: lane occupancy,
   leader and neighbour search along routes, IDM with highway-env's ``IDMVehicle`` constants, MOBIL,
   mandatory lane changes, junction reservations and yielding, highway-env's lane-keeping steering and
   speed controllers, the bicycle model of highway-env's ``Vehicle.step``, lane bookkeeping along
   routes and collisions.
4. :mod:`~rift_env.sim.core.stepper`: :class:`~rift_env.sim.core.stepper.TrafficCore`, one
   :meth:`~rift_env.sim.core.stepper.TrafficCore.advance` per ``dt`` (with the CBVs' and optionally the
   AV's controls) that calls the step kernel and does the rare, seeded bookkeeping of
   :class:`~rift_env.sim.world.World` (CBV re-routing, release and deferred removal, vehicles leaving,
   route extension, vehicles entering, CBV selection) with the same random generator, so that it
   reproduces a world's episode. ``make_config(traffic_backend="compiled")`` makes the world step on it.
"""
