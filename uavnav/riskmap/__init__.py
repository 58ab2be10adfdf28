"""The risk map (paper §4, docs/method.md §3): a Bayesian 3D occupancy grid updated by law (4) with
the sensor model (5) (:mod:`uavnav.riskmap.model`), its prior, grid set-up and output sink."""
