"""The closed loop (``uavnav fly``): the simulated vehicle flies the route, sees, maps and replans.

The one library layer allowed to combine the stages and the simulator: it runs the
simulator's renderer and vehicle (:mod:`uavnav.sim`), the per-frame depth of
``build-riskmap`` (:mod:`uavnav.vision.pipeline`), its risk-map sink (:mod:`uavnav.riskmap`)
and the warm-started tactical planner (:mod:`uavnav.tactical`), and scores the flight against
the truth.

* :mod:`uavnav.loop.config` — :class:`FlyConfig`;
* :mod:`uavnav.loop.planning` — the inflated map and the replanning;
* :mod:`uavnav.loop.run` — the per-frame loop;
* :mod:`uavnav.loop.score` — collisions, clearance, path quality, detection vs passing times;
* :mod:`uavnav.loop.fly` — :func:`fly`: the run and its files; :mod:`uavnav.loop.figure`.
"""
