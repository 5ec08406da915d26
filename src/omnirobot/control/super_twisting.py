"""Super-twisting sliding mode control (second-order sliding mode), registered as
``"super-twisting"``.

On the surface of eq. (5), ``S = edot + k e``, with the equivalent command of eq. (14)
from the nominal model, ``a_eq = beta_d'' - f_hat - k edot``::

    a  = a_eq - k1 |S|^(1/2) sign(S) + v,      u = G_hat(q)^-1 a,
    v' = -k2 sign(S),                           v(0) = 0.

On the true plant ``Sdot = delta - k1 |S|^(1/2) sign(S) + v`` per axis, with the
perturbation ``delta = f - f_hat + d``.  If ``|d delta / dt| <= C``, Levant's
sufficient condition for ``S = Sdot = 0`` in finite time is

    k2 > C,      k1^2 >= 4 C (k2 + C) / (k2 - C),

and a common practical choice is ``k1 = 1.5 sqrt(C)``, ``k2 = 1.1 C`` (Levant 2003).
The control is continuous in ``S`` (the discontinuity is integrated in ``v``), so it
chatters far less than ``eta sign(S)``.  The defaults take ``C = 20`` per axis
(``k1 = 6.7``, ``k2 = 22``); docs/controllers.md gives the derivation and what we
measured.  ``v`` (the integral term) is the adaptive state, recorded as ``v_x``,
``v_y``, ``v_phi`` in results.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np

from omnirobot.control.base import Controller, gains_of
from omnirobot.control.limits import AntiWindupConfig, InputLimits, LimitConfig, LimitWork, post
from omnirobot.control.sliding import SurfaceConfig, surface
from omnirobot.registry import ControllerSpec, register
from omnirobot.schema import ACCEL_UNITS, NonNegativeVec3, per_axis, setting

__all__ = ["SuperTwistingConfig", "SuperTwistingController"]


class SuperTwistingConfig(AntiWindupConfig, LimitConfig, SurfaceConfig):
    """``[controller]`` table of ``type = "super-twisting"``."""

    type: Literal["super-twisting"] = setting(
        "super-twisting", doc="Controller type.", allowed="'super-twisting'"
    )
    k1: NonNegativeVec3 = setting(
        factory=lambda: [6.7, 6.7, 6.7],
        doc="Gain of the |S|^(1/2) sign(S) term (super-twisting; 1.5 sqrt(C) for a "
        "perturbation rate bound C = 20).",
        unit=("m^0.5/s^1.5", "m^0.5/s^1.5", "rad^0.5/s^1.5"),
        allowed="three numbers >= 0 (or one, used for all axes)",
    )
    k2: NonNegativeVec3 = setting(
        factory=lambda: [22.0, 22.0, 22.0],
        doc="Gain of the integral v' = -k2 sign(S) (super-twisting; 1.1 C for C = 20).",
        unit=tuple(u.replace("^2", "^3") for u in ACCEL_UNITS),
        allowed="three numbers >= 0 (or one, used for all axes)",
    )


class SuperTwistingParams(NamedTuple):
    k: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    u_limit: float  # the controller's input limit (inf: unknown), control/limits.py
    fit_switching: int
    antiwindup: int


def law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot):
    """``a = beta_d'' - f_hat - k edot - k1 |S|^(1/2) sign(S) + v``, ``v' = -k2 sign(S)``;
    for the hook (control/limits.py) the switching part ``-k1 |S|^(1/2) sign(S)`` in
    ``w.a_aux[0]`` and the rate of ``a`` through ``v``, ``v'``, in ``w.a_aux[1]``."""
    surface(q, dq, r, dr, p.k, s)
    for i in range(a.shape[0]):
        sg = np.sign(s[i])
        a_eq = ddr[i] - f_nom[i] - p.k[i] * (dq[i] - dr[i])
        a[i] = a_eq - p.k1[i] * math.sqrt(abs(s[i])) * sg + z[i]
        zdot[i] = -p.k2[i] * sg
    rows = w.a_aux.shape[0]
    if rows > 0:
        for i in range(a.shape[0]):
            w.a_aux[0, i] = -(p.k1[i] * math.sqrt(abs(s[i])) * np.sign(s[i]))
    if rows > 1:
        for i in range(a.shape[0]):
            w.a_aux[1, i] = zdot[i]


class SuperTwistingController(InputLimits, Controller):
    """Super-twisting SMC (module docstring).

    Parameters
    ----------
    model : plant, optional
        Nominal model (default: the paper's robot).
    k : float or (n,) array
        Surface slopes (1/s); default the paper's ``(25, 25, 58)``.
    k1, k2 : float or (n,) array
        Super-twisting gains (defaults of :class:`SuperTwistingConfig`).
    u_limit : float, optional
        The controller's own input limit (V); ``None``: unknown (control/limits.py).
    fit_switching : bool
        Scale ``k1`` so that ``k1 |S|^(1/2) sign(S)`` fits below ``u_limit``.
    antiwindup : {"off", "freeze", "conditional"}
        Anti-windup of ``v`` (docs/controllers.md §7).
    """

    name = "super-twisting"

    def __init__(
        self,
        model=None,
        k: float | Sequence[float] | None = None,
        k1: float | Sequence[float] | None = None,
        k2: float | Sequence[float] | None = None,
        u_limit: float | None = None,
        fit_switching: bool | None = None,
        antiwindup: str | None = None,
    ) -> None:
        d = SuperTwistingConfig()
        super().__init__(model)
        self.k = per_axis("controller.k", d.k if k is None else k, self.n)
        self.k1 = per_axis("controller.k1", d.k1 if k1 is None else k1, self.n, strict=False)
        self.k2 = per_axis("controller.k2", d.k2 if k2 is None else k2, self.n, strict=False)
        self._init_limits(u_limit, fit_switching, antiwindup)

    def initial_state(self) -> np.ndarray:
        return np.zeros(self.n)

    def state_labels(self) -> list[str]:
        return [f"v_{name}" for name in self.model.coordinate_names]

    def law_params(self) -> SuperTwistingParams:
        return SuperTwistingParams(self.k, self.k1, self.k2, *self._limit_params())

    def law_work(self) -> LimitWork:
        return self._limit_work()

    def describe(self) -> dict:
        return {"type": self.name, **gains_of(("k", "k1", "k2"), self),
                **self._limits_describe(), "nominal": self._nominal_describe()}  # fmt: skip


SuperTwistingController.spec = SPEC = register(
    ControllerSpec(
        name="super-twisting",
        cls=SuperTwistingController,
        config=SuperTwistingConfig,
        law=law,
        post=post,
        label="STA-SMC",
        description="super-twisting (second-order) sliding mode control",
    )
)
