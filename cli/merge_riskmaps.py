"""``uavnav merge-riskmaps``: risk maps built separately -> one map, exactly, from their increments."""

from __future__ import annotations

import click

from .options import echo, handle_errors


@click.command("merge-riskmaps")
@click.argument("dirs", metavar="OUTDIR1 OUTDIR2 ...", nargs=-1, required=True,
                type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output directory (riskmap.tif + _prior, _ground, and the increment files).")
@handle_errors
def merge_riskmaps(dirs, outdir) -> None:
    """Merge risk maps made separately (by build-riskmap) into one.

    \b
    Law (4) is additive in log-odds: each map stores what its flights added
    (riskmap_increment.tif: log-odds sum; riskmap_observations.tif), so the merged map is
    l = l0 + the sum of the increments, clamped once to the maps' r_clamp. The maps must share a
    CRS and a cell size and lie on one lattice (origins a whole number of cells apart); the
    result covers the union of their grids. Exact where no clamp was active while a map was
    built. Frames: planning CRS metres, z m AMSL.
    """
    from uavnav.fleet.merge import merge_riskmaps as merge
    from uavnav.fleet.merge import write_merged

    m = merge(list(dirs))
    names = ("riskmap.tif", "riskmap_prior.tif", "riskmap_ground.tif", "riskmap_increment.tif",
             "riskmap_observations.tif")
    inputs = [f"{d}/{name}" for d in dirs for name in names]
    write_merged(m, outdir, inputs=inputs)
    s = m.spec
    echo(f"merge-riskmaps: {len(dirs)} maps -> a {s.nx}x{s.ny}x{s.nz} grid of {s.cell:g} m cells; "
         f"{int((m.obs > 0).sum())} cells observed, {int((m.risk > 0.8).sum())} with R > 0.8. "
         f"Wrote {outdir}/riskmap.tif")
