"""``uavnav fly``: the closed loop — the simulated vehicle flies the route, sees, maps and replans.

A thin click layer over :func:`uavnav.loop.fly.fly`.
"""

from __future__ import annotations

import math

import click

from uavnav.loop.config import FlyConfig
from uavnav.sim.obstacle_scenarios import SCENARIOS

from .options import echo, handle_errors, png_opt, route_opt

D = FlyConfig()

HELP = f"""Fly a strategic route in the simulator with the camera in the loop, and score it.

\b
The simulated vehicle starts at the route's start. At every camera frame the simulator
renders the image from its true pose; the per-frame depth and risk-map update of
build-riskmap runs on it with the vehicle's noisy odometry; the warm-started tactical
planner replans from the estimated position when a cell of the path ahead rises above
--risk-threshold (with a margin of --margin cells) or every --replan-every s; the vehicle
(a point mass with speed, acceleration and turn-rate limits) tracks the smoothed path.

\b
World: --world FLIGHT.truth.npz (from `uavnav simulate`: terrain, obstacles, camera,
noise) with --route route.geojson (from plan-global), or --scenario NAME --seed N, one of
{", ".join(SCENARIOS)} (a straight route built in).

\b
Outputs in OUTDIR (together or none):
  flight.mcap   the flight log as `uavnav simulate` writes it (camera, CameraInfo, /fix,
                /imu/data, /odom, /odom/origin, /tf_static) + /plan/path (nav_msgs/Path,
                frame odom = ENU): the planned path of every replan
  riskmap.tif   the final risk map (+ _prior, _ground, riskmap.mcap) as build-riskmap
  fly.json      the score: collisions (truly occupied cells entered, minimum clearance),
                path length vs the shortest safe path with full knowledge, replans and
                their latency, timing vs the camera period, detection vs passing times

\b
Frames: map x east, y north (m) in the world's CRS, z m AMSL; odom = ENU at the origin.
Units: metres, seconds; angles in degrees where an option says so.
"""


@click.command("fly", help=HELP, context_settings={"max_content_width": 100})
@click.option(
    "--world",
    "world_path",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="Truth file of a simulated world (FLIGHT.truth.npz from simulate).",
)
@route_opt("route.geojson (plan-global) to fly in --world.", exists=True)
@click.option(
    "--scenario",
    type=click.Choice(SCENARIOS),
    default=None,
    help="Fly an obstacle scenario instead of --world/--route.",
)
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of the scenario's world and of the sensor noise.",
)
@click.option("-o", "--outdir", type=click.Path(file_okay=False), required=True, help="Output directory.")
@png_opt
@click.option(
    "--cell", type=click.FloatRange(0.5, 20), default=D.cell, show_default=True, help="Risk-map cell size, m."
)
@click.option(
    "--corridor",
    type=click.FloatRange(0),
    default=D.corridor,
    show_default=True,
    help="The map covers the route widened by this much on each side, m.",
)
@click.option(
    "--risk-threshold",
    type=click.FloatRange(0, 1, min_open=True),
    default=D.risk_threshold,
    show_default=True,
    help="Cells with occupancy probability above it are never entered.",
)
@click.option(
    "--margin",
    "margin_cells",
    type=click.IntRange(0, 5),
    default=D.margin_cells,
    show_default=True,
    help="Safety margin, cells: the planner sees the risk maximised over (2 m + 1)^3 cells.",
)
@click.option(
    "--replan-every",
    type=click.FloatRange(0.05),
    default=D.replan_every,
    show_default=True,
    help="Replan at least this often, s (and whenever the path ahead is blocked).",
)
@click.option(
    "--cruise-speed",
    type=click.FloatRange(0.5, 30),
    default=D.cruise_speed,
    show_default=True,
    help="Vehicle cruise speed, m/s.",
)
@click.option(
    "--max-accel",
    type=click.FloatRange(0.1, 20),
    default=D.max_accel,
    show_default=True,
    help="Vehicle acceleration limit, m/s^2.",
)
@click.option(
    "--max-turn-rate",
    type=click.FloatRange(1, 360),
    default=round(math.degrees(D.max_turn_rate), 6),
    show_default=True,
    help="Vehicle heading rate limit, degrees/s.",
)
@click.option(
    "--rate",
    type=click.FloatRange(1, 60),
    default=None,
    help="Camera frame rate, Hz [default: the world's; 20 for scenarios].",
)
@click.option(
    "--realtime",
    is_flag=True,
    help="Enforce the camera period: skip frames that arrive while the on-board work "
    "(depth, map, replanning) is busy. Default: as fast as possible.",
)
@click.option(
    "--max-time",
    type=click.FloatRange(1),
    default=None,
    help="Give up after this many seconds of flight [default: 3 x the route at cruise + 30 s].",
)
@handle_errors(
    flags={
        "world_path": "--world",
        "route_path": "--route",
        "margin_cells": "--margin",
        "max_turn_rate": "--max-turn-rate",
    }
)
def fly(world_path, route_path, scenario, seed, outdir, png, max_turn_rate, **settings) -> None:
    from uavnav.loop.fly import fly as fly_loop
    from uavnav.loop.fly import world_from_truth
    from uavnav.sim.obstacle_scenarios import build

    if scenario is not None and (world_path or route_path):
        raise click.UsageError("give either --scenario or --world with --route, not both")
    if scenario is None and not (world_path and route_path):
        raise click.UsageError("give --world WORLD --route ROUTE, or --scenario NAME")
    fw = build(scenario, seed) if scenario else world_from_truth(world_path, route_path)
    config = FlyConfig(seed=seed, max_turn_rate=math.radians(max_turn_rate), **settings)
    result = fly_loop(fw, config, outdir, png=png, inputs=[p for p in (world_path, route_path) if p])
    for line in result.lines():
        echo(line)
