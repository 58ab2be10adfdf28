"""Scenario-suite benchmark: the whole chain on every world of :mod:`uavnav.sim.suite`, one table.

Per world (``uavnav simulate --list-scenarios``):

1. ``uavnav simulate --scenario NAME --terrain-only`` -> the world's DEM;
2. ``uavnav plan-global`` on it from the scenario's start to its goal (``--agl`` the flight's);
3. ``uavnav simulate --scenario NAME --dem dem.tif --route route.geojson`` -> the log and truth;
4. the risk map as ``uavnav build-riskmap LOG --dem dem.tif --route route.geojson`` builds it
   (no ``--geoid-offset``: the EGM96 default, as a user who does not know N), depth and
   terrain navigation included, scored by :func:`bench_riskmap.run_flight` (the issue-5
   definitions: detection = obstacle cells seen unoccluded in >= 3 frames within 80 m ending
   with R > 0.8, false alarms = free cells seen in >= 3 frames ending with R > 0.8).

Columns: depth median relative error on the pixels with sigma/Z < 10 %, coverage (fraction
of the pixels that see a surface, i.e. have a finite true depth, with sigma/Z < 10 %; the
sky has no depth to estimate: up to 39 % of a frame on the low-pitch worlds), the same over
all pixels (cov_all, sky included), and 2-sigma calibration (fraction of pixels with an
estimate whose error is < 2 sigma), pooled over the frames after the first five (the depth
filter's warm-up), against the true depth rendered for the pipeline's undistorted pinhole; map
detection / false alarms; frames registered to the DEM by the terrain navigation; the
median position error of the corrected camera pose against the truth (m, 3-D, second half of
the flight) and of the uncorrected odometry pose; frames/s of the vision stage (depth +
terrain registration, one core). Then the median and the worst world per column, on the fit
half, the check half and all worlds.

The worlds are written once to ``--dir`` (default /work/scratch/suite or $UAVNAV_SUITE_DIR)
and reused (as are the rendered true depth maps); ``--fresh`` re-simulates. Worlds run in
``--jobs`` processes (default 2).

Run:  .venv/bin/python benchmarks/bench_suite.py [--jobs 2] [--only 01,04]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

ROOT = Path(__file__).resolve().parents[1]
UAVNAV = str(ROOT / ".venv" / "bin" / "uavnav")
WARMUP = 5  # frames of depth-filter warm-up left out of the depth figures

TARGETS = {"det": (">=", 0.90), "fa": ("<=", 0.01), "med": ("<=", 0.03), "cov": (">=", 0.50),
           "cal_lo": (">=", 0.90), "cal_hi": ("<=", 0.98)}


def _run(cmd: list[str]) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}\n{r.stderr.strip()}")


def make_world(sc, wdir: Path, fresh: bool) -> float:
    """Simulate the world, plan its route, fly it; returns the seconds spent (0 if cached)."""
    log = wdir / "flight.mcap"
    if log.exists() and not fresh:
        return 0.0
    t0 = time.perf_counter()
    if wdir.exists():
        shutil.rmtree(wdir)
    wdir.mkdir(parents=True)
    c = sc.config
    _run([UAVNAV, "simulate", "--scenario", sc.name, "--terrain-only", "-o", str(wdir)])
    _run([UAVNAV, "plan-global", str(wdir / "dem.tif"), "--start", f"{c.start[0]},{c.start[1]}",
          "--goal", f"{c.goal[0]},{c.goal[1]}", "--agl", f"{c.agl:g}", "-o", str(wdir / "route.geojson")])
    _run([UAVNAV, "simulate", "--scenario", sc.name, "--dem", str(wdir / "dem.tif"), "--route",
          str(wdir / "route.geojson"), "-o", str(wdir)])
    return time.perf_counter() - t0


class DepthScore:
    """Pooled depth figures over the frames after the warm-up (module docstring)."""

    def __init__(self, stride: int = 3):
        self.stride = stride
        self.rel_conf: list[np.ndarray] = []
        self.n_pix = self.n_surf = self.n_conf = self.n_fin = self.n_cal = 0

    def __call__(self, i, df, d_true) -> None:
        if i < WARMUP:
            return
        s = self.stride
        Z, var, Zt = df.depth[::s, ::s], df.var[::s, ::s], d_true[::s, ::s]
        fin = np.isfinite(Z) & np.isfinite(Zt) & (Zt > 0)
        sig = np.sqrt(var)
        err = np.abs(Z - Zt)
        conf = fin & (sig < 0.10 * Z)
        self.n_pix += Z.size
        self.n_surf += int((np.isfinite(Zt) & (Zt > 0)).sum())
        self.n_fin += int(fin.sum())
        self.n_conf += int(conf.sum())
        self.n_cal += int((err[fin] < 2 * sig[fin]).sum())
        self.rel_conf.append((err[conf] / Zt[conf]).astype(np.float32))

    def figures(self) -> dict:
        rel = np.concatenate(self.rel_conf) if self.rel_conf else np.zeros(0)
        return {"med": float(np.median(rel)) if rel.size else float("nan"),
                "cov": self.n_conf / max(self.n_surf, 1), "cov_all": self.n_conf / max(self.n_pix, 1),
                "cal": self.n_cal / max(self.n_fin, 1)}


def score_world(name: str, wdir: str, fresh: bool, params: dict, terrain_params: dict,
                frames: int | None) -> dict:
    """One world: simulate (cached), then the scoring run. Executed in a worker process."""
    import bench_riskmap
    import numba

    from uavnav.sim.suite import scenario

    numba.set_num_threads(1)
    sc = scenario(name)
    wdir = Path(wdir)
    t_sim = make_world(sc, wdir, fresh)
    bench_riskmap.GEOID_SOURCE = "egm96"  # no --geoid-offset: build-riskmap's default
    bench_riskmap.TERRAIN_PARAMS = dict(terrain_params)
    argv = [str(wdir / "flight.mcap"), "--route", str(wdir / "route.geojson"), "--no-octomap", "--no-mean",
            "--cache", str(wdir / "cache"), "--threads", "1"]
    for k, v in params.items():
        argv += ["--depth-param", f"{k}={v}"]
    if frames:
        argv += ["--frames", str(frames)]
    args = bench_riskmap.parser().parse_args(argv)
    args.depth_param = dict(args.depth_param or [])
    ds = DepthScore()
    t0 = time.perf_counter()
    r = bench_riskmap.run_flight(wdir / "flight.mcap", args, on_frame=ds)
    t_score = time.perf_counter() - t0
    fixes = r["terrain_fixes"]
    n = r["frames"]
    half = slice(n // 2, n)
    e_corr = np.linalg.norm(r["T_used"][half, :3, 3] - r["T_true"][half, :3, 3], axis=1)
    from uavnav.io.flightlog import open_log
    from uavnav.sim.truth import Truth
    from uavnav.vision.pipeline import camera_poses_map, prepare_vision

    truth = Truth.load(wdir / "flight.truth.npz")
    with open_log(wdir / "flight.mcap") as log:
        setup = prepare_vision(log, crs=truth.crs, geoid_offset=None)
        T_odom, _c, _ok = camera_poses_map(log, setup, truth.stamps[:n])
    e_odom = np.linalg.norm(T_odom[half, :3, 3] - r["T_true"][half, :3, 3], axis=1)
    return {"name": name, "half": sc.half, **ds.figures(),
            "det": r["uavnav_detection"], "fa": r["uavnav_false_alarm3"],
            "n_obst": r["n_obstacle_cells_seen3"], "frames": n,
            "registered": int(sum(f.updated for f in fixes)), "err_corr": float(np.nanmedian(e_corr)),
            "err_odom": float(np.nanmedian(e_odom)), "fps": n / max(r["depth_seconds"], 1e-9),
            "t_sim": t_sim, "t_score": t_score, "describe": sc.describe()}


def _fmt(r: dict) -> str:
    def pct(v):
        return f"{100 * v:6.1f}" if np.isfinite(v) else "   nan"

    return (f"{r['name']:18s} {r['half']:5s} {pct(r['med'])} {pct(r['cov'])} {pct(r['cov_all'])} "
            f"{pct(r['cal'])}   "
            f"{pct(r['det'])} {pct(r['fa'])} {r['n_obst']:6d}   {r['registered']:4d}/{r['frames']:<4d}"
            f" {r['err_corr']:6.2f} {r['err_odom']:6.2f} {r['fps']:6.1f}")


HEADER = ("world              half   med%   cov% c_all%   cal%     det%   fa%  cells    registered"
          "  err_m odom_m  fps")


def _misses(r: dict) -> list[str]:
    out = []
    if not r["det"] >= 0.90:
        out.append(f"detection {100 * r['det']:.1f} % < 90 %")
    if not r["fa"] <= 0.01:
        out.append(f"false alarms {100 * r['fa']:.2f} % > 1 %")
    if not r["med"] <= 0.03:
        out.append(f"depth error {100 * r['med']:.2f} % > 3 %")
    if not r["cov"] >= 0.50:
        out.append(f"coverage {100 * r['cov']:.1f} % < 50 % (of the pixels that see a surface)")
    if not 0.90 <= r["cal"] <= 0.98:
        out.append(f"calibration {100 * r['cal']:.1f} % outside 90-98 %")
    return out


def summary(rows: list[dict]) -> list[str]:
    """Median and worst per column, per half and over all worlds."""
    lines = []
    worse_low = ("cov", "cov_all", "det", "registered")  # smaller is worse
    for tag, sel in (("fit", [r for r in rows if r["half"] == "fit"]),
                     ("check", [r for r in rows if r["half"] == "check"]), ("all", rows)):
        if not sel:
            continue
        keys = [k for k in sel[0] if isinstance(sel[0][k], float | int)]
        med = {k: float(np.nanmedian([r[k] for r in sel])) for k in keys}
        worst = {}
        for k in med:
            vals = [r[k] for r in sel]
            if k == "cal":
                worst[k] = max(vals, key=lambda v: abs(v - 0.94))
            elif k in worse_low or k == "fps":
                worst[k] = min(vals)
            else:
                worst[k] = max(vals)
        for label, d in (("median", med), ("worst", worst)):
            lines.append(_fmt({**d, "name": f"{label} ({tag})", "half": "", "n_obst": int(d["n_obst"]),
                               "registered": int(d["registered"]), "frames": int(d["frames"])}))
    return lines


def main(argv=None) -> int:
    from uavnav.sim.suite import SUITE

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dir", type=Path,
                    default=Path(os.environ.get("UAVNAV_SUITE_DIR", "/work/scratch/suite")))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default=None,
                    help="comma-separated scenario numbers or names, or fit / check (a half)")
    ap.add_argument("--fresh", action="store_true", help="re-simulate the worlds")
    ap.add_argument("--depth-param", action="append", default=[], metavar="KEY=VALUE",
                    help="a uavnav.vision.depth_filter.DEFAULTS override (repeatable)")
    ap.add_argument("--terrain-param", action="append", default=[], metavar="KEY=VALUE",
                    help="a uavnav.vision.terrainnav.TerrainNavigator parameter (repeatable)")
    ap.add_argument("--frames", type=int, default=None, help="score only the first N frames of each world")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    import ast

    params = dict(kv.split("=", 1) for kv in args.depth_param)
    terrain_params = {k: ast.literal_eval(v)
                      for k, v in (kv.split("=", 1) for kv in args.terrain_param)}
    names = [s.name for s in SUITE]
    if args.only in ("fit", "check"):
        names = [s.name for s in SUITE if s.half == args.only]
    elif args.only:
        from uavnav.sim.suite import scenario

        names = [scenario(x).name for x in args.only.split(",")]
    t0 = time.perf_counter()
    print("worlds (fit half: constants fitted on these; check half: reported, not fitted):")
    for s in SUITE:
        if s.name in names:
            print("  " + s.describe())
    with ProcessPoolExecutor(max_workers=max(args.jobs, 1)) as pool:
        futs = [pool.submit(score_world, n, str(args.dir / n), args.fresh, params, terrain_params,
                            args.frames)
                for n in names]
        rows = [f.result() for f in futs]
    print()
    print(HEADER)
    for r in rows:
        print(_fmt(r))
    print("-" * len(HEADER))
    for line in summary(rows):
        print(line)
    print("\ntargets: det >= 90 %, fa <= 1 %, med <= 3 %, cov >= 50 %, cal 90-98 %")
    for r in rows:
        m = _misses(r)
        if m:
            print(f"  {r['name']} ({r['half']}): " + "; ".join(m))
    sim = sum(r["t_sim"] for r in rows)
    print(f"\nwall {time.perf_counter() - t0:.0f} s on {args.jobs} process(es) "
          f"(simulation {sim:.0f} s, scoring {sum(r['t_score'] for r in rows):.0f} s summed over worlds; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    if args.json:
        args.json.write_text(json.dumps([{k: v for k, v in r.items()} for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
