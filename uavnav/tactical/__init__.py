"""The tactical planner (paper §4.3, docs/method.md §4): dynamic programming over the 26-connected
risk map between the route's waypoints, replanning, a trackable trajectory; :func:`local_plan.plan_local`."""
