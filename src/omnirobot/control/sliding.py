"""Sliding-mode building blocks shared by the sliding-mode laws (SMC, RBF-adaptive
SMC, super-twisting): the surface of eq. (5), the switching functions, the equivalent
control of eq. (14), and the configuration fields they share.

Conventions (docs/controllers.md): tracking error ``e = q - beta_d``, surface
``S_i = edot_i + k_i e_i``; a law commands the generalised acceleration ``a`` and the
input is ``u = G_hat(q)^-1 a`` of the nominal model, so on the true plant
``Sdot = (f - f_hat + d) + (a - a_eq)`` with the equivalent command
``a_eq = beta_d'' - f_hat - k edot``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from omnirobot.control.base import Controller, gains_of
from omnirobot.schema import ACCEL_UNITS, NonNegativeVec3, PositiveVec3, Table, per_axis, setting

__all__ = [
    "SWITCHING",
    "SlidingConfig",
    "SurfaceConfig",
    "switch",
    "switching_part",
    "surface",
]

#: switching functions: name -> the code the laws read
SWITCHING = {"sign": 0, "sat": 1, "tanh": 2}


def switch(s, kind, boundary):
    """Switching function of one scalar ``s``: ``kind`` 0 ``sign(s)`` (eq. 10, the
    paper); 1 ``sat(s / boundary)`` (boundary layer of half-width ``boundary``); 2
    ``tanh(s / boundary)``.  ``tanh`` is ``math.tanh`` (the C library's), which is
    also what compiled code calls."""
    if kind == 0:
        return np.sign(s)
    if kind == 1:
        return np.minimum(1.0, np.maximum(-1.0, s / boundary))
    return math.tanh(s / boundary)


def surface(q, dq, r, dr, k, s):
    """``s <- edot + k e`` (eq. 5) with ``e = q - r``."""
    for i in range(s.shape[0]):
        s[i] = (dq[i] - dr[i]) + k[i] * (q[i] - r[i])


def smc_command(dq, dr, ddr, f_hat, s, k, eta, kind, boundary, a):
    """``a <- -(f_hat - beta_d'' + k edot + eta sw(S))`` (eq. 14/22 in acceleration form)."""
    for i in range(a.shape[0]):
        v = f_hat[i] - ddr[i] + k[i] * (dq[i] - dr[i]) + eta[i] * switch(s[i], kind, boundary[i])
        a[i] = -v


def switching_part(s, eta, kind, boundary, out):
    """``out <- -eta sw(S)``, the switching part of the command of :func:`smc_command`."""
    for i in range(out.shape[0]):
        out[i] = -(eta[i] * switch(s[i], kind, boundary[i]))


class SurfaceConfig(Table):
    """The sliding surface (fields shared by the sliding-mode controllers)."""

    k: PositiveVec3 = setting(
        factory=lambda: [25.0, 25.0, 58.0],
        doc="Sliding-surface slopes S = edot + k e (smc, asmc-rbf, super-twisting; "
        "paper: 25, 25, 58).",
        unit="1/s",
        allowed="three numbers > 0 (or one, used for all axes)",
    )


class SlidingConfig(SurfaceConfig):
    """Surface and reaching law of the classical sliding-mode controllers."""

    eta: NonNegativeVec3 = setting(
        factory=lambda: [20.0, 20.0, 20.0],
        doc="Switching gains (smc, asmc-rbf; paper: 20, 20, 20).",
        unit=ACCEL_UNITS,
        allowed="three numbers >= 0 (or one, used for all axes)",
    )
    switching: Literal["sign", "sat", "tanh"] = setting(
        "sign",
        doc="Switching function: 'sign' (the paper) or a boundary layer 'sat' / 'tanh'.",
        allowed="'sign', 'sat', 'tanh'",
    )
    boundary: float = setting(
        0.05,
        doc="Boundary-layer half-width for 'sat' and 'tanh'.",
        unit="units of S (m/s, m/s, rad/s)",
        allowed="> 0",
        gt=0,
    )


class SlidingController(Controller):
    """Base of the controllers with a surface ``S = edot + k e`` and a switching term."""

    def __init__(
        self,
        model,
        k: float | Sequence[float],
        eta: float | Sequence[float],
        switching: str,
        boundary: float | Sequence[float],
    ) -> None:
        super().__init__(model)
        n = self.n
        self.k = per_axis("controller.k", k, n)
        self.eta = per_axis("controller.eta", eta, n, strict=False)
        if switching not in SWITCHING:
            raise ValueError(
                f"controller.switching: must be one of {sorted(SWITCHING)}, got {switching!r}"
            )
        self.switching = switching
        self.switch_kind = SWITCHING[switching]
        self.boundary = per_axis("controller.boundary", boundary, n)

    def _gains(self) -> dict:
        return gains_of(("k", "eta", "switching", "boundary"), self)
