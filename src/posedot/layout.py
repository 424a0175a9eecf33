"""The layouts shared by the regression kernels: a window's feature vector and a solved row.

A window is summarised by ``N_FEATURES`` sums over its samples, in a local frame: times
``u = (t - anchor) / h`` and values ``y = x - x_anchor`` on the 7 pose channels
(px, py, pz, qw, qx, qy, qz):

- ``[0:5]``   Σ u^k, k = 0..4
- ``[5:26]``  Σ y_c u^m, channel-major (c = 0..6, m = 0..2)
- ``[26:32]`` Σ y_i y_j over position pairs (residual covariance)
- ``[32:42]`` Σ y_i y_j over quaternion pairs

A solved row (``OUT_*``): v, omega, a, alpha (body frame), v_world, a_world, then sigma of v,
omega, a, alpha, then valid (1.0 / 0.0).
"""

from __future__ import annotations

import numpy as np

N_CHANNELS = 7
_PAIRS = [(i, j) for i in range(3) for j in range(i, 3)] + [(i, j) for i in range(3, 7) for j in range(i, 7)]
PAIR_I = np.array([i for i, _ in _PAIRS], dtype=np.int64)
PAIR_J = np.array([j for _, j in _PAIRS], dtype=np.int64)
Y0 = 5
YY0 = Y0 + 3 * N_CHANNELS
N_PAIRS = len(_PAIRS)
N_FEATURES = YY0 + N_PAIRS

OUTPUTS = ("v", "omega", "a", "alpha", "v_world", "a_world", "sigma_v", "sigma_omega", "sigma_a", "sigma_alpha")
OUT_VALID = 3 * len(OUTPUTS)
N_OUT = OUT_VALID + 1
