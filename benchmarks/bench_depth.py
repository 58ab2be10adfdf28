"""Benchmark of build-riskmap part 1: depth with variance against simulator ground truth.

Prints, for the sample flight and a longer simulated flight (``uavnav simulate``):

* accuracy: median |Z - Z_true| / Z_true over pixels with a finite estimate and over
  pixels with sigma_Z / Z < 10 %, and coverage (fraction of pixels with
  sigma_Z / Z < 10 %), per frame index;
* calibration: fraction of pixels with |Z - Z_true| < 2 sigma_Z (and < 1 sigma_Z);
* the baseline in the same process: OpenCV DIS optical flow (PRESET_MEDIUM) between
  consecutive frames + triangulation with the same poses (no variance);
* speed: frames/s of the depth stage at 320x240 and 640x480 (per stage) on one OpenCV
  thread, the whole ``uavnav build-riskmap`` process, and Farneback / DIS for reference.

Usage: ``.venv/bin/python benchmarks/bench_depth.py [--quick]``. Simulated flights are
written to /work/scratch/depth/bench (or $UAVNAV_BENCH_DIR) once and reused.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BENCH = Path(os.environ.get("UAVNAV_BENCH_DIR", "/work/scratch/depth/bench"))
UAVNAV = str(ROOT / ".venv" / "bin" / "uavnav")


def simulate(name: str, *extra: str) -> Path:
    out = BENCH / name
    if not (out / "flight.mcap").exists():
        subprocess.run([UAVNAV, "simulate", "-o", str(out), *extra], check=True,
                       stdout=subprocess.DEVNULL)
    return out


DEPTH_PARAMS: dict = {}  # --depth-param overrides of uavnav.vision.depth_filter.DEFAULTS


def open_pipeline(log_path, smoothing: float = 2.0):
    """Open a log through the CLI's own code path (:mod:`uavnav.vision`).

    Odometry fused with its twist, estimated motion noise, the CLI's DepthEstimator
    parameters. Returns (log, DepthPipeline, motion sigma (m, rad)).
    """
    from uavnav.io.flightlog import open_log
    from uavnav.vision.pipeline import DepthPipeline, prepare_vision

    log = open_log(log_path)
    setup = prepare_vision(log, geoid_offset=0.0, odom_smoothing=smoothing)
    return log, DepthPipeline(log, setup, **DEPTH_PARAMS), setup.motion_sigma


def truth_index(truth, stamp):
    i = int(np.argmin(np.abs(truth.stamps - stamp)))
    return i if abs(truth.stamps[i] - stamp) < 1e-4 else None


def metrics(Z, var, Zt):
    fin = np.isfinite(Z) & np.isfinite(Zt) & (Zt > 0)
    sig = np.sqrt(var)
    rel = np.abs(Z - Zt) / Zt
    conf = fin & (sig / Z < 0.10)
    out = {"finite": fin.mean(), "coverage": conf.mean(),
           "med_all": np.median(rel[fin]) if fin.any() else np.nan,
           "med_conf": np.median(rel[conf]) if conf.any() else np.nan,
           "cal2": np.mean(np.abs(Z - Zt)[fin] < 2 * sig[fin]) if fin.any() else np.nan,
           "cal1": np.mean(np.abs(Z - Zt)[fin] < sig[fin]) if fin.any() else np.nan,
           "cal2_conf": np.mean(np.abs(Z - Zt)[conf] < 2 * sig[conf]) if conf.any() else np.nan,
           "n_fin": int(fin.sum()), "n_conf": int(conf.sum())}
    return out, conf


def triangulate_flow(flow, K, T_w0, T_w1):
    """Depth in camera 1 from flow (cam1 pixel -> cam0 pixel) by the midpoint of two rays."""
    H, W = flow.shape[:2]
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    Ki = np.linalg.inv(K)
    d1 = np.stack([u, v, np.ones_like(u)], -1) @ Ki.T
    d0 = np.stack([u + flow[..., 0], v + flow[..., 1], np.ones_like(u)], -1) @ Ki.T
    T_10 = np.linalg.inv(T_w1) @ T_w0
    R, t = T_10[:3, :3], T_10[:3, 3]
    a = d1
    b = d0 @ R.T              # ray 0 direction in camera 1
    c = t                     # camera-0 centre in camera 1
    # minimise |s a - (c + r b)|: normal equations per pixel
    aa = np.sum(a * a, -1)
    bb = np.sum(b * b, -1)
    ab = np.sum(a * b, -1)
    ac = a @ c
    bc = b @ c
    den = aa * bb - ab * ab
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (ac * bb - ab * bc) / den
    Z = s * a[..., 2]
    Z[~(Z > 0) | ~np.isfinite(Z)] = np.nan
    return Z.astype(np.float32)


def bench_accuracy(name, flight_dir, max_frames=None, every=5):
    from uavnav.sim.truth import Truth

    truth = Truth.load(flight_dir / "flight.truth.npz")
    log, pipe, ms = open_pipeline(flight_dir / "flight.mcap")
    cam = log.camera
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    prev = None
    rows = []
    agg = {"abs_err": [], "sig": [], "rel_conf": [], "dis_rel_all": [], "dis_rel_conf": [], "rel_all": []}
    print(f"\n== accuracy: {name} ({flight_dir / 'flight.mcap'}), {cam.width}x{cam.height}, "
          f"motion sigma {ms[0]:.4f} m / {ms[1]:.5f} rad")
    print(f"{'frame':>5} {'finite':>7} {'cover10':>8} {'med_all':>8} {'med_conf':>9} {'cal2':>6} "
          f"{'cal1':>6} {'cal2_c':>7} | {'DIS_med_all':>11} {'DIS_med_conf':>12}")
    for fr in pipe.frames(max_frames=max_frames):
        res = fr.result
        i = truth_index(truth, fr.stamp)
        if i is None:
            continue
        Zt = truth.depth(i)
        m, conf = metrics(res.depth, res.var, Zt)
        dm_all = dm_conf = np.nan
        if prev is not None:
            flow = dis.calc(fr.image, prev[0], None)  # current -> previous
            Zd = triangulate_flow(flow, cam.K, prev[1], fr.T_motion_cam)
            ok = np.isfinite(Zd) & np.isfinite(Zt)
            rel_d = np.abs(Zd - Zt) / Zt
            dm_all = np.median(rel_d[ok]) if ok.any() else np.nan
            c2 = ok & conf
            dm_conf = np.median(rel_d[c2]) if c2.any() else np.nan
            if fr.index >= 10:
                agg["dis_rel_all"].append(rel_d[ok])
                agg["dis_rel_conf"].append(rel_d[c2])
        prev = (fr.image, fr.T_motion_cam)
        m.update(frame=fr.index, dis_all=dm_all, dis_conf=dm_conf)
        rows.append(m)
        if fr.index >= 10:
            fin = np.isfinite(res.depth) & np.isfinite(Zt)
            agg["abs_err"].append(np.abs(res.depth - Zt)[fin])
            agg["sig"].append(np.sqrt(res.var)[fin])
            agg["rel_conf"].append((np.abs(res.depth - Zt) / Zt)[conf])
            agg["rel_all"].append((np.abs(res.depth - Zt) / Zt)[fin])
        if fr.index % every == 0 or fr.index < 3:
            print(f"{fr.index:5d} {m['finite']:7.3f} {m['coverage']:8.3f} {m['med_all']:8.4f} "
                  f"{m['med_conf']:9.4f} {m['cal2']:6.3f} {m['cal1']:6.3f} {m['cal2_conf']:7.3f} | "
                  f"{dm_all:11.4f} {dm_conf:12.4f}")
    cat = {k: np.concatenate(v) if v else np.array([]) for k, v in agg.items()}
    cov = [r["coverage"] for r in rows if r["frame"] >= 10]
    print(f"-- {name}, frames >= 10 pooled ({len(cov)} frames):")
    print(f"   ours: median rel err all finite {np.median(cat['rel_all']):.4f}, "
          f"sigma_Z/Z<10% {np.median(cat['rel_conf']):.4f}; "
          f"coverage (sigma_Z/Z<10%) mean {np.mean(cov):.3f}, "
          f"min {np.min(cov):.3f}; 2-sigma calibration {np.mean(cat['abs_err'] < 2 * cat['sig']):.3f}, "
          f"1-sigma {np.mean(cat['abs_err'] < cat['sig']):.3f}")
    print(f"   DIS MEDIUM + triangulation: median rel err all pixels {np.median(cat['dis_rel_all']):.4f}, "
          f"on our sigma_Z/Z<10% pixels {np.median(cat['dis_rel_conf']):.4f}")
    return rows


def bench_speed(name, flight_dir, max_frames=40):
    log, pipe, _ms = open_pipeline(flight_dir / "flight.mcap")
    cam = log.camera
    # decoded beforehand so that only the depth stage is timed; same estimator as the CLI's
    frames = [(f.image, f.T_motion_cam) for f in pipe.setup.odometry.frames(log, max_frames=max_frames)]
    est = pipe.estimator
    t0, c0 = time.perf_counter(), time.process_time()
    for img, T in frames:
        est.update(img, T)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    n = len(frames)
    stages = ", ".join(f"{k} {1e3 * v / n:.2f} ms" for k, v in est.timings.items())
    print(f"   depth stage {cam.width}x{cam.height}: {n / dt:.1f} frames/s wall, {n / dc:.1f} frames/s of "
          f"CPU time ({1e3 * dt / n:.1f} ms/frame wall: {stages})")
    g = [cv2.GaussianBlur(f[0], (0, 0), 0.5) for f in frames]
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    t0 = time.process_time()
    for a, b in zip(frames[1:], frames[:-1], strict=True):
        dis.calc(a[0], b[0], None)
    t_dis = (time.process_time() - t0) / (n - 1)
    t0 = time.process_time()
    for a, b in zip(g[1:], g[:-1], strict=True):
        cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)
    t_fb = (time.process_time() - t0) / (n - 1)
    print(f"   peers {cam.width}x{cam.height} (CPU time): DIS MEDIUM {1 / t_dis:.1f} frames/s, "
          f"Farneback {1 / t_fb:.1f} frames/s (flow only, no depth, no variance); "
          f"ours/DIS = {t_dis / (dc / n):.2f}, ours/Farneback = {t_fb / (dc / n):.2f}")


def bench_process(flight_dir, max_frames=None):
    out = BENCH / "cli_out"
    cmd = [UAVNAV, "build-riskmap", str(flight_dir / "flight.mcap"), "-o", str(out), "--geoid-offset", "-32"]
    if max_frames:
        cmd += ["--max-frames", str(max_frames)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, OPENCV_FOR_THREADS_NUM="1"))
    dt = time.perf_counter() - t0
    line = [ln for ln in p.stderr.splitlines() if "frames in" in ln]
    print(f"   whole process ({' '.join(cmd[1:])}): {dt:.1f} s wall; {line[0] if line else p.stderr[-300:]}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter flights")
    ap.add_argument("--depth-param", action="append", default=[], metavar="KEY=VALUE",
                    help="a uavnav.vision.depth_filter.DEFAULTS override, e.g. "
                         "warp_interpolation=cubic (repeatable)")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_riskmap import depth_param

    DEPTH_PARAMS.update(depth_param(t) for t in args.depth_param)
    cv2.setNumThreads(1)
    sys.path.insert(0, str(ROOT))
    flights = []
    if (ROOT / "samples" / "flight.mcap").exists() and (ROOT / "samples" / "flight.truth.npz").exists():
        flights.append(("samples/flight.mcap", ROOT / "samples"))
    n_long = 120 if args.quick else 400
    # a longer mission than the sample's (about 450 m: 50 s at 9 m/s), other seed
    flights.append((f"simulated {n_long} frames seed 11", simulate(
        f"long{n_long}", "--seed", "11", "--start", "-122.2808,37.3215", "--goal", "-122.2770,37.3180",
        "--max-frames", str(n_long))))
    for name, d in flights:
        bench_accuracy(name, d, every=10 if n_long > 200 else 5)
    print("\n== speed (one OpenCV thread; machine shared with other jobs)")
    bench_speed("320x240", flights[-1][1])
    big = simulate("vga", "--seed", "11", "--max-frames", "40", "--width", "640", "--height", "480")
    bench_speed("640x480", big)
    bench_process(flights[-1][1], max_frames=100)


if __name__ == "__main__":
    main()
