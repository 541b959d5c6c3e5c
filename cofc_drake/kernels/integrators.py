"""One step of the discrete map with u held, on the plant's ``field``: the two integrators
of `cofc_drake.dynamics.discrete.DiscreteDynamics`, as numba kernels (see `cofc_drake.kernels.loops`
for how a compiled module gets the plant's ``field``)."""

import numpy as np
from numba import njit

from cofc_drake.kernels.plant import field, states  # a compiled module defines them


@njit(cache=True, nogil=True)
def rk4_step(x, u, t, h, out):
    """Classical Runge-Kutta 4 from x over [t, t + h] into out."""
    n = states(x.shape[0])
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    point = np.empty(n)
    half = 0.5 * h
    field(x, u, t, k1)
    for i in range(n):
        point[i] = x[i] + half * k1[i]
    field(point, u, t + half, k2)
    for i in range(n):
        point[i] = x[i] + half * k2[i]
    field(point, u, t + half, k3)
    for i in range(n):
        point[i] = x[i] + h * k3[i]
    field(point, u, t + h, k4)
    sixth = h / 6.0
    for i in range(n):
        out[i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, nogil=True)
def semi_implicit_euler_step(x, u, t, h, out):
    """Semi-implicit Euler for x = [q, v] with qdot = v: v+ = v + h a, q+ = q + h v+."""
    n = states(x.shape[0])
    nq = n // 2
    xdot = np.empty(n)
    field(x, u, t, xdot)
    for i in range(nq, n):
        out[i] = x[i] + h * xdot[i]
    for i in range(nq):
        out[i] = x[i] + h * out[nq + i]
