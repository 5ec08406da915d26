"""Sliding mode control with the exponential reaching law (Gao & Hung, 1993)::

    Sdot = -eta sign(S) - lam S,      S = edot + k e,

i.e. eq. (14) of the omnirobot paper with the extra term ``lam S``:
``a = -(f_hat - beta_d'' + k edot + eta sw(S) + lam S)``, ``u = G_hat^-1 a``.  Far from
the surface the linear term dominates and reaching is faster; near it ``eta`` can be
smaller for the same robustness, which lowers the chattering.

The whole controller is this file: its table (the only home of its defaults; ``k``,
``eta``, ``switching`` and ``boundary`` are the classical SMC's fields, reused), its
law (Numba-compilable, over flat arrays), its class, and its spec.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np

from omnirobot.control.sliding import SlidingConfig, SlidingController, smc_command, surface
from omnirobot.registry import ControllerSpec
from omnirobot.schema import NonNegativeVec3, per_axis, setting


class ExponentialConfig(SlidingConfig):
    """``[controller]`` table of ``type = "smc-exponential"``."""

    type: Literal["smc-exponential"] = setting(
        "smc-exponential", doc="Controller type.", allowed="'smc-exponential'"
    )
    lam: NonNegativeVec3 = setting(
        factory=lambda: [10.0, 10.0, 10.0],
        doc="Rate of the exponential reaching term lam S (smc-exponential).",
        unit="1/s",
        allowed="three numbers >= 0 (or one, used for all axes)",
    )


class ExponentialParams(NamedTuple):
    k: np.ndarray
    eta: np.ndarray
    boundary: np.ndarray
    switching: int
    lam: np.ndarray


def law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot):
    """``a = -(f_hat - beta_d'' + k edot + eta sw(S) + lam S)``."""
    surface(q, dq, r, dr, p.k, s)
    smc_command(dq, dr, ddr, f_nom, s, p.k, p.eta, p.switching, p.boundary, a)
    for i in range(a.shape[0]):
        a[i] = a[i] - p.lam[i] * s[i]


class ExponentialSMC(SlidingController):
    """SMC with the exponential reaching law (module docstring)."""

    name = "smc-exponential"

    def __init__(
        self,
        model=None,
        k: float | Sequence[float] | None = None,
        eta: float | Sequence[float] | None = None,
        switching: str | None = None,
        boundary: float | Sequence[float] | None = None,
        lam: float | Sequence[float] | None = None,
    ) -> None:
        d = ExponentialConfig()
        super().__init__(
            model,
            d.k if k is None else k,
            d.eta if eta is None else eta,
            d.switching if switching is None else switching,
            d.boundary if boundary is None else boundary,
        )
        self.lam = per_axis("controller.lam", d.lam if lam is None else lam, self.n, strict=False)

    def law_params(self) -> ExponentialParams:
        return ExponentialParams(self.k, self.eta, self.boundary, self.switch_kind, self.lam)

    def describe(self) -> dict:
        return {
            "type": self.name,
            **self._gains(),
            "lam": self.lam.tolist(),
            "nominal": self._nominal_describe(),
        }


ExponentialSMC.spec = SPEC = ControllerSpec(
    name="smc-exponential",
    cls=ExponentialSMC,
    config=ExponentialConfig,
    law=law,
    label="SMC-exp",
    description="SMC with the exponential reaching law (example plug-in)",
)
