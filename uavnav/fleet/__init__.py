"""A fleet's logs on one map: per-flight log-odds increments on Dask, tree-summed, clamped once
(:mod:`uavnav.fleet.build`), and maps built separately merged exactly (:mod:`uavnav.fleet.merge`).

An application layer like :mod:`uavnav.loop`: it combines the vision stage and the risk map.
"""
