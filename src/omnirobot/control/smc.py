"""Classical sliding mode control, eq. (14) of the paper (registered as ``"smc"``)::

    u = -B_w^-1 (A_w qdot - beta_d'' + k edot + eta sw(S)),   S = edot + k e.

On the true plant this gives ``Sdot = (f - f_hat + d) - eta sw(S)``: with an exact
model and no disturbance, ``|S|`` falls at rate ``eta`` and reaches zero in
``|S(0)| / eta`` (docs/controllers.md).  The paper's disturbance estimate ``D_f`` is
taken as zero (the disturbance is unknown to a real controller).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np

from omnirobot.control.limits import InputLimits, LimitConfig, LimitWork, post
from omnirobot.control.sliding import (
    SlidingConfig,
    SlidingController,
    smc_command,
    surface,
    switching_part,
)
from omnirobot.registry import ControllerSpec, register
from omnirobot.schema import setting

__all__ = ["SMCConfig", "SlidingModeController"]


class SMCConfig(LimitConfig, SlidingConfig):
    """``[controller]`` table of ``type = "smc"``."""

    type: Literal["smc"] = setting("smc", doc="Controller type.", allowed="'smc'")


class SMCParams(NamedTuple):
    k: np.ndarray
    eta: np.ndarray
    boundary: np.ndarray
    switching: int
    u_limit: float  # the controller's input limit (inf: unknown), control/limits.py
    fit_switching: int
    antiwindup: int  # always 0: no states


def law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot):
    """Eq. (14): ``a = -(f_hat - beta_d'' + k edot + eta sw(S))``; with ``fit_switching``,
    the switching part ``-eta sw(S)`` in ``w.a_aux[0]`` for the hook (control/limits.py)."""
    surface(q, dq, r, dr, p.k, s)
    smc_command(dq, dr, ddr, f_nom, s, p.k, p.eta, p.switching, p.boundary, a)
    if w.a_aux.shape[0] > 0:
        switching_part(s, p.eta, p.switching, p.boundary, w.a_aux[0])


class SlidingModeController(InputLimits, SlidingController):
    """Classical SMC, eq. (14): ``u = -B_w^-1 (A_w qdot - beta_d'' + k edot + eta sw(S))``.

    Parameters
    ----------
    model : plant, optional
        Nominal model (default: the omni robot with the paper's parameters).
    k, eta : float or (n,) array
        Surface slopes (1/s) and switching gains (acceleration units); paper:
        ``k = (25, 25, 58)``, ``eta = (20, 20, 20)``.
    switching : {"sign", "sat", "tanh"}
        ``sign`` as in the paper, or a boundary layer of half-width ``boundary``.
    boundary : float or (n,) array
        Boundary-layer width for ``sat``/``tanh`` (units of ``S``).
    u_limit : float, optional
        The controller's own input limit (V); ``None``: unknown (control/limits.py).
    fit_switching : bool
        Scale ``eta`` so that the switching part fits below ``u_limit``
        (docs/controllers.md §7).

    Defaults are those of :class:`SMCConfig` (the paper's gains, no limit).
    """

    name = "smc"

    def __init__(
        self,
        model=None,
        k: float | Sequence[float] | None = None,
        eta: float | Sequence[float] | None = None,
        switching: str | None = None,
        boundary: float | Sequence[float] | None = None,
        u_limit: float | None = None,
        fit_switching: bool | None = None,
    ) -> None:
        d = SMCConfig()
        super().__init__(
            model,
            d.k if k is None else k,
            d.eta if eta is None else eta,
            d.switching if switching is None else switching,
            d.boundary if boundary is None else boundary,
        )
        self._init_limits(u_limit, fit_switching)

    def law_params(self) -> SMCParams:
        return SMCParams(self.k, self.eta, self.boundary, self.switch_kind,
                         *self._limit_params())  # fmt: skip

    def law_work(self) -> LimitWork:
        return self._limit_work()

    def describe(self) -> dict:
        return {"type": self.name, **self._gains(), **self._limits_describe(antiwindup=False),
                "nominal": self._nominal_describe()}  # fmt: skip


SlidingModeController.spec = SPEC = register(
    ControllerSpec(
        name="smc",
        cls=SlidingModeController,
        config=SMCConfig,
        law=law,
        post=post,
        label="SMC",
        description="classical sliding mode control, eq. (14)",
    )
)
