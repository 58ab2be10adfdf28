"""Benchmark of ``plan-global`` against scikit-image's ``MCP_Geometric`` (bench extra only).

Usage::

    .venv/bin/python benchmarks/bench_strategic.py [--size 4000] [--skip-lahonda] [--workdir DIR]
        [--repeat 3] [--mcp-repeat 1]

Every measured figure is printed. Each contender runs in its own fresh subprocess so peak
memory (``ru_maxrss``, whole process, interpreter and imports included) is its own:

* ``ours``: ``uavnav.strategic.plan_route`` end to end (open the GeoTIFF, multiresolution
  model, coarse search, refinement to full resolution, waypoints, route.geojson written),
  with climb weight 0 so that the cost is exactly representable by MCP.
* ``mcp``: ``MCP_Geometric`` (8-connected, ``sampling`` = cell size) on the full-resolution
  per-cell cost ``C = a1 + a2 e/e_ref + a3 q`` of the same objective (built beforehand, not
  timed: MCP needs the whole cost grid in memory, which is part of its peak).
* ``uavnav plan-global`` as a whole command: wall time of a fresh process (interpreter start,
  imports, DEM read, planning, clearance on the source DEM, files written), after one untimed
  run, with Python's bytecode cache on as for an installed package (:func:`_cli_env`): the
  best of ``--repeat`` runs (default 3; MCP: best of ``--mcp-repeat``, default 1), as the
  development machine is shared and single runs move by tens of percent.
* ``coarse``: on the coarse grid alone, our Dijkstra and A* against MCP_Geometric on the
  same cell costs: costs must agree exactly, times are compared.

Reports: (a) time ratio MCP / ours, (b) our path's cost evaluated on the full-resolution cost
grid divided by MCP's optimum, memory ratio, and the coarse-grid comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WEIGHTS = (1.0, 0.5, 0.5)


def make_dem_str(path: str, n: int) -> dict:
    make_dem(Path(path), n)
    return {}


def make_dem(path: Path, n: int, seed: int = 7, cell: float = 10.0) -> None:
    """Fractal (spectral synthesis, beta = 2.2) terrain of 0-1500 m, UTM 10N, tiled GeoTIFF."""
    import rasterio
    from rasterio.transform import from_origin

    rng = np.random.default_rng(seed)
    ky = np.fft.fftfreq(n)[:, None]
    kx = np.fft.rfftfreq(n)[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = 1.0
    amp = k ** (-2.2 / 2 - 1)
    amp[0, 0] = 0.0
    spec = amp * np.exp(2j * np.pi * rng.random(amp.shape))
    z = np.fft.irfft2(spec, s=(n, n)).astype(np.float32)
    del spec, amp, k
    z -= z.min()
    z *= 1500.0 / z.max()
    prof = dict(driver="GTiff", width=n, height=n, count=1, dtype="float32", crs="EPSG:32610",
                transform=from_origin(540000.0, 4150000.0, cell, cell), tiled=True, blockxsize=512,
                blockysize=512, nodata=-9999.0)
    with rasterio.open(path, "w", **prof) as ds:
        ds.write(z, 1)


def _cur_rss_mb() -> float:
    with open("/proc/self/status") as fh:
        return [int(ln.split()[1]) / 1024 for ln in fh if ln.startswith("VmRSS")][0]


def _rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --- contenders (each runs in a fresh subprocess) ---------------------------------------

def run_ours(dem: str, start: list, goal: list, out: str, level: int | None, crs: str) -> dict:
    """The ``uavnav plan-global`` command, in process (after imports), coordinates in the DEM CRS."""
    from uavnav.cli.plan_global import plan_global

    import uavnav.strategic.global_plan as st

    captured = {}
    orig = st.plan_route

    def spy(*a, **k):  # keep the Plan for the figures below; the command is otherwise untouched
        captured["plan"] = orig(*a, **k)
        return captured["plan"]

    st.plan_route = spy
    args = [dem, "--start", f"{start[0]},{start[1]}", "--goal", f"{goal[0]},{goal[1]}", "--coords-crs", crs,
            "--weights", ",".join(map(str, WEIGHTS)), "--climb-weight", "0", "-o", out]
    if level is not None:
        args += ["--level", str(level)]
    base = _rss_mb()
    t0 = time.perf_counter()
    plan_global.main(args, standalone_mode=False)
    t = time.perf_counter() - t0
    plan = captured["plan"]
    fin = plan.levels[-1]
    np.savez(out + ".npz", rows=fin.rows, cols=fin.cols)
    return {"time_s": t, "peak_rss_mb": _rss_mb(), "baseline_rss_mb": base, "level": plan.stats["level"],
            "refine_to": fin.level, "cost": fin.cost, "e_ref": plan.stats["e_ref_m"],
            "z_min": plan.stats["z_min_m"], "z_max": plan.stats["z_max_m"],
            "cells_searched": plan.stats["cells_searched"], "coarse_cost": plan.stats["coarse_cost"],
            "t_model": plan.stats["time_coarse_model_s"],
            "t_coarse_search": plan.stats["time_coarse_search_s"],
            "t_refine": plan.stats["time_refine_s"], "waypoints": plan.stats["waypoints"]}


def _cli_env(work: Path) -> dict:
    """The environment of a user's ``uavnav``: Python's bytecode cache on (an installed package's
    modules are compiled once, by pip; a ``PYTHONDONTWRITEBYTECODE`` of the calling shell would
    make every run recompile them), kept under ``work`` so the source tree stays clean."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(work / "pycache")
    return env


def run_cli_wall(dem: str, start: list, goal: list, out: str, level: int | None, crs: str,
                 env: dict | None = None) -> float:
    """Wall time of ``uavnav plan-global`` as a user runs it (interpreter start and imports included)."""
    exe = str(Path(sys.executable).with_name("uavnav"))
    args = [exe, "plan-global", dem, "--start", f"{start[0]},{start[1]}", "--goal", f"{goal[0]},{goal[1]}",
            "--coords-crs", crs, "--climb-weight", "0", "-o", out]
    if level is not None:
        args += ["--level", str(level)]
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, env=env)
    return time.perf_counter() - t0


def cli_wall(dem: str, start: list, goal: list, out: str, level: int | None, crs: str, work: Path,
             repeat: int = 1) -> float:
    """Best of ``repeat`` runs of :func:`run_cli_wall`, after one untimed run (bytecode and file caches)."""
    env = _cli_env(work)
    run_cli_wall(dem, start, goal, out, level, crs, env)
    return min(run_cli_wall(dem, start, goal, out, level, crs, env) for _ in range(repeat))


def full_cost_grid(dem: str, level: int, e_ref: float, z_min: float, z_max: float):
    """Per-cell cost C (H, W) float64 of the objective at full resolution, plus cell size."""
    from uavnav.io.dem import Dem
    from uavnav.strategic import wavelets as wv

    with Dem(dem) as d:
        z = d.read(0, d.height, 0, d.width)
        dx, dy = d.dx, d.dy
    zf, valid = wv.fill_nodata(z)
    r = max(level, 2)
    e = np.abs(zf - wv.approximation(zf, r))
    a1, a2, a3 = WEIGHTS
    c = a1 + a2 * e.astype(np.float64) / max(e_ref, 1e-3)
    del e
    c += a3 * np.maximum(zf.astype(np.float64) - z_min, 0.0) / max(z_max - z_min, 1.0)
    c[~valid] = np.inf
    return c, dx, dy


def path_cost_on_grid(c: np.ndarray, rows, cols, dx, dy) -> float:
    seg = np.hypot(np.diff(rows) * dy, np.diff(cols) * dx)
    cc = c[rows, cols]
    return float(np.sum(seg * 0.5 * (cc[:-1] + cc[1:])))


def run_mcp(dem: str, ours_json: str) -> dict:
    import gc

    from skimage.graph import MCP_Geometric

    o = json.loads(Path(ours_json).read_text())
    c, dx, dy = full_cost_grid(dem, o["level"], o["e_ref"], o["z_min"], o["z_max"])
    gc.collect()
    before = _cur_rss_mb()
    p = np.load(o["out"] + ".npz")
    s, g = (int(p["rows"][0]), int(p["cols"][0])), (int(p["rows"][-1]), int(p["cols"][-1]))
    t0 = time.perf_counter()
    m = MCP_Geometric(c, fully_connected=True, sampling=(dy, dx))
    cum, _ = m.find_costs([s], [g])
    tb = np.array(m.traceback(g))
    t = time.perf_counter() - t0
    peak = _rss_mb()
    opt = float(cum[g])
    del m, cum
    ours = path_cost_on_grid(c, p["rows"], p["cols"], dx, dy)
    mcp_check = path_cost_on_grid(c, tb[:, 0], tb[:, 1], dx, dy)
    return {"time_s": t, "peak_rss_mb": peak, "rss_before_mcp_mb": before, "optimum": opt,
            "mcp_path_cost_check": mcp_check, "ours_on_full_grid": ours, "cells": int(c.size)}


def run_coarse(dem: str, level: int) -> dict:
    from skimage.graph import MCP_Geometric

    from uavnav.io.dem import Dem
    from uavnav.strategic.graphsearch import dense_graph, shortest_path
    from uavnav.strategic.objectives import edge_costs, eq1_objective
    from uavnav.strategic.planner import TerrainModel, _fields

    with Dem(dem) as d:
        m = TerrainModel(d, level)
        co = m.coarse()
        b = 2**level
        dx, dy = d.dx * b, d.dy * b
    obj = eq1_objective(WEIGHTS, m.e_ref, m.z_min, m.z_max - m.z_min, climb_weight=0.0)
    h, w = co.z.shape
    s, g = (h // 20, w // 20), (h - 1 - h // 20, w - 1 - w // 20)
    # a first call on a tiny grid, so only the search itself is timed
    tg = dense_graph(np.ones((4, 4), bool))
    shortest_path(tg, np.ones((16, 8)), 0, 15)
    out = {"shape": [h, w]}
    t0 = time.perf_counter()
    graph = dense_graph(co.valid)
    gi = graph.index(graph.rows, graph.cols)
    f = _fields(co.z[graph.rows, graph.cols][gi], co.rough[graph.rows, graph.cols][gi], dx, dy)
    costs = edge_costs(obj, graph, f)
    wts = costs.weights
    t_build = time.perf_counter() - t0
    si, gi_ = int(graph.index([s[0]], [s[1]])[0]), int(graph.index([g[0]], [g[1]])[0])
    for alg in ("dijkstra", "astar"):
        t1 = time.perf_counter()
        r = shortest_path(graph, wts, si, gi_, alg, dx, dy, costs.rate_bound)
        out[alg] = {"cost": r.cost, "search_s": time.perf_counter() - t1, "expanded": r.expanded}
    out["graph_and_weights_s"] = t_build
    cell = np.full((h, w), np.inf)
    cell[graph.rows, graph.cols] = costs.cell_rate
    t2 = time.perf_counter()
    mcp = MCP_Geometric(cell, fully_connected=True, sampling=(dy, dx))
    cum, _ = mcp.find_costs([s], [g])
    out["mcp"] = {"cost": float(cum[g]), "time_s": time.perf_counter() - t2}
    return out


def _sub(func: str, *args) -> dict:
    here = str(Path(__file__).parent)
    code = (f"import json,sys; sys.path.insert(0, {here!r}); import bench_strategic as b; "
            f"print('@@' + json.dumps(b.{func}(*json.loads(sys.argv[1]))))")
    res = subprocess.run([sys.executable, "-c", code, json.dumps(list(args))], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-3000:])
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("@@")][-1]
    return json.loads(line[2:])


REPEAT = {"ours": 3, "mcp": 1}  # runs per timing (best of), set by --repeat / --mcp-repeat


def compare(dem: str, start_rc, goal_rc, work: Path, label: str, level=None, coarse_level=None) -> None:
    from uavnav.geo import crs_to_string
    from uavnav.io.dem import Dem

    with Dem(dem) as d:  # planning grid (a UTM warp for geographic rasters)
        tr, crs = d.transform, crs_to_string(d.crs)
    s = [tr.c + (start_rc[1] + 0.5) * tr.a, tr.f + (start_rc[0] + 0.5) * tr.e]
    g = [tr.c + (goal_rc[1] + 0.5) * tr.a, tr.f + (goal_rc[0] + 0.5) * tr.e]
    out = str(work / f"{label}.geojson")
    o = _sub("run_ours", dem, s, g, out, level, crs)
    o["out"] = out
    wall = cli_wall(dem, s, g, out + ".cli.geojson", level, crs, work, repeat=REPEAT["ours"])
    (work / f"{label}.ours.json").write_text(json.dumps(o))
    m = min((_sub("run_mcp", dem, str(work / f"{label}.ours.json")) for _ in range(REPEAT["mcp"])),
            key=lambda r: r["time_s"])
    print(f"\n== {label}: {dem}")
    print(f"ours: level {o['level']} -> {o['refine_to']}, {o['cells_searched']} cells searched, "
          f"{o['time_s']:.2f} s end to end (model {o['t_model']:.2f} s, coarse search "
          f"{o['t_coarse_search']:.2f} s, refine {o['t_refine']:.2f} s), peak RSS {o['peak_rss_mb']:.0f} MB "
          f"(after imports {o['baseline_rss_mb']:.0f} MB); `uavnav plan-global` wall time incl. "
          f"interpreter start and imports: {wall:.2f} s (best of {REPEAT['ours']})")
    print(f"MCP_Geometric full resolution ({m['cells']} cells): {m['time_s']:.2f} s (best of "
          f"{REPEAT['mcp']}), peak RSS "
          f"{m['peak_rss_mb']:.0f} MB (current RSS with the cost grid built, before MCP: "
          f"{m['rss_before_mcp_mb']:.0f} MB)")
    print(f"(a) time ratio MCP/ours = {m['time_s'] / o['time_s']:.2f}x in process; MCP / whole "
          f"`uavnav plan-global` command = {m['time_s'] / wall:.2f}x (goal >= 10x)   memory ratio ours/MCP = "
          f"{o['peak_rss_mb'] / m['peak_rss_mb']:.3f}")
    ROWS.append((f"plan-global {label}, whole command vs full-resolution MCP", wall, m["time_s"],
                 m["time_s"] / wall, ">= 10x"))
    ROWS.append((f"plan-global {label}, path cost / MCP optimum", m["ours_on_full_grid"], m["optimum"],
                 m["ours_on_full_grid"] / m["optimum"], "<= 1.01"))
    print(f"(b) our path on the full-res cost grid {m['ours_on_full_grid']:.1f} / MCP optimum "
          f"{m['optimum']:.1f} = {m['ours_on_full_grid'] / m['optimum']:.4f}  (MCP path re-evaluated: "
          f"{m['mcp_path_cost_check']:.1f}; our search's own cost {o['cost']:.1f})")
    if coarse_level is not None:
        c = _sub("run_coarse", dem, coarse_level)
        print(f"coarse grid level {coarse_level} {c['shape']}: MCP cost {c['mcp']['cost']:.6f} in "
              f"{c['mcp']['time_s']:.3f} s; Dijkstra {c['dijkstra']['cost']:.6f} in "
              f"{c['dijkstra']['search_s']:.3f} s; A* {c['astar']['cost']:.6f} in "
              f"{c['astar']['search_s']:.3f} s "
              f"(+ graph/weights {c['graph_and_weights_s']:.3f} s); rel. diff Dijkstra "
              f"{abs(c['dijkstra']['cost'] / c['mcp']['cost'] - 1):.1e}, A* "
              f"{abs(c['astar']['cost'] / c['mcp']['cost'] - 1):.1e}; A* expanded {c['astar']['expanded']} "
              f"vs Dijkstra {c['dijkstra']['expanded']}")


ROWS: list[tuple[str, float, float, float, str]] = []


def small_dems(work: Path) -> None:
    """Whole-command wall time on small DEMs (goal: under 1 s), best of 3."""
    from uavnav.io.dem import Dem

    root = Path(__file__).resolve().parents[1]
    cases = [root / "samples" / "dem.tif"]
    n = 1000
    dem = work / f"synthetic_{n}.tif"
    if not dem.exists():
        _sub("make_dem_str", str(dem), n)
    cases.append(dem)
    for p in cases:
        if not p.exists():
            continue
        with Dem(str(p)) as d:
            tr, h, w = d.transform, d.height, d.width
        s = [tr.c + (0.05 * w) * tr.a, tr.f + (0.05 * h) * tr.e]
        g = [tr.c + (0.95 * w) * tr.a, tr.f + (0.95 * h) * tr.e]
        from uavnav.geo import crs_to_string

        with Dem(str(p)) as d:
            crs = crs_to_string(d.crs)
        out = str(work / f"{p.stem}_small.geojson")
        wall = cli_wall(str(p), s, g, out, None, crs, work, repeat=REPEAT["ours"])
        print(f"small DEM {p.name} ({w}x{h}): `uavnav plan-global` {wall:.2f} s wall (best of "
              f"{REPEAT['ours']}; goal < 1 s)")
        ROWS.append((f"plan-global {p.name} ({w}x{h}), whole command", wall, np.nan, np.nan, "< 1 s"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=4000)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--skip-lahonda", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of the whole `uavnav plan-global` command per timing (best of; default 3)")
    ap.add_argument("--mcp-repeat", type=int, default=1,
                    help="runs of MCP_Geometric per timing (best of; default 1, ~10 s each)")
    a = ap.parse_args()
    REPEAT.update(ours=max(1, a.repeat), mcp=max(1, a.mcp_repeat))
    work = Path(a.workdir or tempfile.mkdtemp(prefix="bench_strategic_"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {os.cpu_count()} cores; workdir {work}")
    if not a.skip_synthetic:
        n = a.size
        dem = work / f"synthetic_{n}.tif"
        if not dem.exists():
            t = time.perf_counter()
            # In a subprocess: Linux keeps ru_maxrss across fork+exec, so a large parent
            # would inflate every contender's measured peak memory.
            _sub("make_dem_str", str(dem), n)
            print(f"made {dem} ({n}x{n}, 10 m) in {time.perf_counter() - t:.1f} s")
        m = n // 20
        compare(str(dem), (m, m), (n - 1 - m, n - 1 - m), work, f"synthetic{n}", coarse_level=None)
        from uavnav.strategic.planner import default_level

        compare(str(dem), (m, n - 1 - m), (n - 1 - m, m), work, f"synthetic{n}_anti",
                coarse_level=default_level(n, n))
    small_dems(work)
    if not a.skip_lahonda:
        root = Path(__file__).resolve().parents[2] / "shared" / "data" / "dem" / "lahonda"
        for name, lvl in (("lahonda_srtm3_utm10n_90m.tif", None), ("lahonda_srtm3_utm10n_90m.tif", 2),
                          ("N37W123.hgt", None)):
            p = root / name
            if not p.exists():
                print(f"skip {p} (absent)")
                continue
            from uavnav.io.dem import Dem

            with Dem(str(p)) as d:
                h, w = d.shape
            compare(str(p), (int(0.3 * h), int(0.25 * w)), (int(0.7 * h), int(0.8 * w)), work,
                    f"{p.stem}_L{lvl}", level=lvl, coarse_level=lvl if lvl else None)
    print("\n| figure | uavnav | MCP_Geometric | ratio | goal |\n|---|---|---|---|---|")
    for label, a_, b_, r, g in ROWS:
        unit = " s" if "cost" not in label else ""
        peer = f"{b_:.2f}{unit}" if b_ == b_ else "-"
        ratio = f"{r:.3f}" if r == r else "-"
        print(f"| {label} | {a_:.2f}{unit} | {peer} | {ratio} | {g} |")


if __name__ == "__main__":
    main()
