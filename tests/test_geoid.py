"""The shipped EGM96 grid against NGA's published test values (spherical-harmonic synthesis)."""

import numpy as np
import pytest

from uavnav.geoid import geoid_undulation

# NGA, EGM96 "INTPT.DAT / OUTINTPT.DAT" check points: lat, lon (deg), N (m)
NGA = [
    (38.6281550, 269.7791550, -31.628),
    (-14.6212170, 305.0211140, -2.969),
    (46.8743190, 102.4487290, -43.575),
    (-23.6174460, 133.8747120, 15.871),
    (38.6254730, 359.9995000, 50.066),
    (-0.4667440, 0.0023000, 17.329),
]


@pytest.mark.parametrize(("lat", "lon", "n"), NGA)
def test_nga_check_points(lat, lon, n):
    assert geoid_undulation(lon, lat) == pytest.approx(n, abs=0.07)
    # the same point written with a longitude in [-180, 180)
    assert geoid_undulation(lon - 360, lat) == pytest.approx(geoid_undulation(lon, lat), abs=1e-9)


def test_range_poles_and_arrays():
    lon, lat = np.meshgrid(np.arange(-180, 180, 0.25), np.arange(-90, 90.1, 0.25))
    n = geoid_undulation(lon, lat)
    assert n.shape == lon.shape
    assert -107.5 < n.min() < -106 and 85 < n.max() < 86  # the Indian Ocean low, New Guinea high
    # one value at each pole whatever the longitude
    assert np.ptp(geoid_undulation(np.arange(-180, 180, 30), 90.0)) < 1e-6
    assert np.ptp(geoid_undulation(np.arange(-180, 180, 30), -90.0)) < 1e-6
    with pytest.raises(ValueError):
        geoid_undulation(0.0, 91.0)
