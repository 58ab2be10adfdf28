"""The strategic planner (paper §3, docs/method.md §1): pseudocoiflet (4,4) multiresolution terrain
model, cost (1), exact A*/Dijkstra refined coarse to fine, waypoints; :func:`global_plan.plan_global`."""
