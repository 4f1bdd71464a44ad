"""The BioTac's electrode layout in its sensor frame (docs/sources.md, BioTac 1):
what a lab's code needs to place the 19 electrodes (the ICRA 2019 network's voxel grid), shared
with the simulated sensor (stages/tactile/sim/biotac.py).

The sensor frame: +x along the finger toward the tip, y lateral, z < 0 on the pad.
"""

from __future__ import annotations

import numpy as np

#: Electrode positions (mm) and outward unit normals, standard BioTac.
ELECTRODE_POS_MM = np.array([
    [0.993, -4.855, -1.116], [-2.700, -3.513, -3.670], [-6.200, -3.513, -3.670],
    [-8.000, -4.956, -1.116], [-10.500, -3.513, -3.670], [-13.400, -4.956, -1.116],
    [4.763, 0.000, -2.330], [3.031, -1.950, -3.330], [3.031, 1.950, -3.330],
    [1.299, 0.000, -4.330], [0.993, 4.855, -1.116], [-2.700, 3.513, -3.670],
    [-6.200, 3.513, -3.670], [-8.000, 4.956, -1.116], [-10.500, 3.513, -3.670],
    [-13.400, 4.956, -1.116], [-2.800, 0.000, -5.080], [-9.800, 0.000, -5.080],
    [-13.600, 0.000, -5.080],
])
ELECTRODE_NORMALS = np.array([
    [0.196, -0.956, -0.220], [0.0, -0.692, -0.722], [0.0, -0.692, -0.722],
    [0.0, -0.976, -0.220], [0.0, -0.692, -0.722], [0.0, -0.976, -0.220],
    [0.5, 0.0, -0.866], [0.5, 0.0, -0.866], [0.5, 0.0, -0.866], [0.5, 0.0, -0.866],
    [0.196, 0.956, -0.220], [0.0, 0.692, -0.722], [0.0, 0.692, -0.722],
    [0.0, 0.976, -0.220], [0.0, 0.692, -0.722], [0.0, 0.976, -0.220],
    [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0],
])
