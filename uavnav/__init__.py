"""uavnav: vision-based navigation for an unmanned aerial vehicle.

Implements Sinopoli, Micheli, Donato, Koo, *Vision Based Navigation for an Unmanned
Aerial Vehicle*, ICRA 2001: a strategic planner on a wavelet multiresolution DEM
(eq. 1), a depth-with-variance vision pipeline feeding a Bayesian 3D risk map
(updating law (4), sensor model (5)), and a dynamic-programming tactical planner.
"""

__version__ = "0.1.0"
