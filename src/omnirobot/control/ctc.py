"""Computed-torque PD baseline (registered as ``"ctc"``)::

    u = -G_hat^-1 (f_hat - beta_d'' + kd edot + kp e).

With an exact model the error obeys ``eddot + kd edot + kp e = 0``; the defaults
``kp = 400`` (1/s^2), ``kd = 40`` (1/s) give a critically damped 20 rad/s loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np

from omnirobot.control.base import Controller, gains_of
from omnirobot.registry import ControllerSpec, register
from omnirobot.schema import PositiveVec3, Table, per_axis, setting

__all__ = ["CTCConfig", "ComputedTorqueController"]


class CTCConfig(Table):
    """``[controller]`` table of ``type = "ctc"``."""

    type: Literal["ctc"] = setting("ctc", doc="Controller type.", allowed="'ctc'")
    kp: PositiveVec3 = setting(
        factory=lambda: [400.0, 400.0, 400.0],
        doc="Proportional gains (ctc only).",
        unit="1/s^2",
        allowed="three numbers > 0 (or one, used for all axes)",
    )
    kd: PositiveVec3 = setting(
        factory=lambda: [40.0, 40.0, 40.0],
        doc="Derivative gains (ctc only).",
        unit="1/s",
        allowed="three numbers > 0 (or one, used for all axes)",
    )


class CTCParams(NamedTuple):
    kp: np.ndarray
    kd: np.ndarray


def law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot):
    """``a = -(f_hat - beta_d'' + kd edot + kp e)``; no surface (``s = 0``)."""
    for i in range(a.shape[0]):
        v = f_nom[i] - ddr[i] + p.kd[i] * (dq[i] - dr[i]) + p.kp[i] * (q[i] - r[i])
        a[i] = -v
        s[i] = 0.0


class ComputedTorqueController(Controller):
    """Computed-torque PD baseline: ``u = -G^-1 (f_hat - beta_d'' + kd edot + kp e)``.

    Defaults (:class:`CTCConfig`): ``kp = 400`` (1/s^2), ``kd = 40`` (1/s), a
    critically damped 20 rad/s loop with an exact model.
    """

    name = "ctc"
    has_surface = False

    def __init__(
        self,
        model=None,
        kp: float | Sequence[float] | None = None,
        kd: float | Sequence[float] | None = None,
    ) -> None:
        super().__init__(model)
        d = CTCConfig()
        self.kp = per_axis("controller.kp", d.kp if kp is None else kp, self.n)
        self.kd = per_axis("controller.kd", d.kd if kd is None else kd, self.n)

    def law_params(self) -> CTCParams:
        return CTCParams(self.kp, self.kd)

    def describe(self) -> dict:
        return {"type": self.name, **gains_of(("kp", "kd"), self),
                "nominal": self._nominal_describe()}  # fmt: skip


ComputedTorqueController.spec = SPEC = register(
    ControllerSpec(
        name="ctc",
        cls=ComputedTorqueController,
        config=CTCConfig,
        law=law,
        label="CTC",
        description="computed-torque PD baseline",
    )
)
