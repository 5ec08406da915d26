"""Controllers that know their limits (docs/controllers.md §7): the controller's own
input limit ``u_limit`` and the two options that use it, shared by ``smc``,
``asmc-rbf`` and ``super-twisting``.

``u_limit`` is the controller's *belief* of its input limit (its supply voltage), set
in its own table; it is separate from the true plant's ``plant.u_max``, which the loop
applies after the control step whatever the controller believes.  Unset, the
controller knows no limit and the options below are refused.

Both options act in :func:`post`, the controllers' ``post`` hook
(:class:`omnirobot.registry.ControllerSpec`), which the loop's control step calls at
``t_k`` after the input solve ``uc = G_hat(q)^-1 a`` and before the true limit is
applied (docs/conventions.md §3, step 3).  The law writes the rows of ``w.a_aux`` and
the loop solves them into ``w.u_aux`` with the nominal model first:

* row 0 (:data:`SWITCHING_ROW`): the switching part ``a_sw`` of the command (smc and
  asmc-rbf: ``-eta sw(S)``; super-twisting: ``-k1 |S|^(1/2) sign(S)``), so
  ``u_sw = G_hat^-1 a_sw`` and the equivalent part ``u_eq = uc - u_sw``;
* row 1 (:data:`ADAPTATION_ROW`): ``da = (d a / d z) zdot``, the rate at which the
  state update moves the command, so ``du = G_hat^-1 da`` (V/s).

``fit_switching``: ``uc <- u_eq + lam u_sw`` with the largest ``lam`` in ``[0, 1]``
for which ``|u_eq_j + lam u_sw_j| <= max(u_limit, |u_eq_j|)`` on every input
(:func:`fit_scale`): the switching gain becomes ``lam eta`` (``lam k1``), so that the
switching part fits in the margin the equivalent part leaves, and never pushes an
input that the equivalent part alone saturates further out.  ``lam = 1`` (it fits)
leaves ``uc`` untouched, to the bit.

``antiwindup``: ``"freeze"`` sets ``zdot = 0`` in every period whose command (after
``fit_switching``) exceeds ``u_limit`` on some input, ``|uc_j| > u_limit``;
``"conditional"`` only when the update would push such an input further out,
``uc_j du_j > 0`` (:func:`pushes_further`).  With ``zdot_k = 0`` the forward-Euler
step keeps ``z_{k+1} = z_k`` exactly.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np

from omnirobot.schema import Table, setting

__all__ = [
    "ADAPTATION_ROW",
    "ANTIWINDUP",
    "AntiWindupConfig",
    "InputLimits",
    "LimitConfig",
    "LimitWork",
    "SWITCHING_ROW",
    "fit_scale",
    "post",
    "pushes_further",
    "saturates",
]

#: anti-windup rules: name -> the code the hook reads
ANTIWINDUP = {"off": 0, "freeze": 1, "conditional": 2}
#: rows of ``a_aux`` / ``u_aux``
SWITCHING_ROW = 0
ADAPTATION_ROW = 1


class LimitConfig(Table):
    """The controller's own input limit and the saturation-aware switching gain
    (smc, asmc-rbf, super-twisting; docs/controllers.md §7)."""

    u_limit: float | None = setting(
        None,
        doc="The controller's own belief of its input limit (e.g. its supply voltage), "
        "which fit_switching and antiwindup compare the commanded input with; separate "
        "from the true plant's plant.u_max (smc, asmc-rbf, super-twisting; unset or "
        "none: unknown).",
        unit="units of the inputs (V for the omni robot)",
        allowed="> 0, or none",
        gt=0,
    )
    fit_switching: bool = setting(
        False,
        doc="Scale the switching term (eta sw(S); super-twisting: k1 |S|^(1/2) sign(S)) "
        "by the largest factor in [0, 1] that fits it in the input margin the equivalent "
        "part leaves below u_limit (smc, asmc-rbf, super-twisting; needs u_limit).",
        allowed="true, false",
    )


class AntiWindupConfig(Table):
    """Anti-windup of the controller's states (asmc-rbf, super-twisting)."""

    antiwindup: Literal["off", "freeze", "conditional"] = setting(
        "off",
        doc="Anti-windup of the states (asmc-rbf: the RBF weights; super-twisting: v): "
        "'freeze' stops their update in every period whose command exceeds u_limit on "
        "some input, 'conditional' only when the update pushes such an input further out "
        "(needs u_limit).",
        allowed="'off', 'freeze', 'conditional'",
    )


class LimitWork(NamedTuple):
    """Work arrays of the hook: ``a_aux`` (K, n), written by the law; ``u_aux`` (K, m),
    solved by the loop (module docstring)."""

    a_aux: np.ndarray
    u_aux: np.ndarray


def fit_scale(uc, u_sw, u_limit):
    """The largest ``lam`` in ``[0, 1]`` with ``|u_eq_j + lam u_sw_j| <= max(u_limit,
    |u_eq_j|)`` for every input ``j``, where ``u_eq = uc - u_sw``."""
    lam = 1.0
    for j in range(uc.shape[0]):
        d = u_sw[j]
        if d == 0.0:
            continue
        e = uc[j] - d
        bound = max(u_limit, abs(e))
        if d > 0.0:
            lj = (bound - e) / d
        else:
            lj = (bound + e) / -d
        if lj < lam:
            lam = lj
    return max(lam, 0.0)


def saturates(uc, u_limit):
    """Whether some input exceeds the limit, ``|uc_j| > u_limit``."""
    for j in range(uc.shape[0]):
        if abs(uc[j]) > u_limit:
            return True
    return False


def pushes_further(uc, du, u_limit):
    """Whether some input beyond the limit moves further out, ``|uc_j| > u_limit`` and
    ``uc_j du_j > 0``."""
    for j in range(uc.shape[0]):
        if abs(uc[j]) > u_limit and uc[j] * du[j] > 0.0:
            return True
    return False


def post(q, a, s, z, p, w, zdot, uc):
    """The ``post`` hook of smc, asmc-rbf and super-twisting (module docstring): reads
    ``p.u_limit``, ``p.fit_switching``, ``p.antiwindup`` and ``w.a_aux``, ``w.u_aux``."""
    if p.fit_switching:
        lam = fit_scale(uc, w.u_aux[SWITCHING_ROW], p.u_limit)
        if lam < 1.0:
            for j in range(uc.shape[0]):
                d = w.u_aux[SWITCHING_ROW, j]
                e = uc[j] - d
                # the fit holds in exact arithmetic; the clip only removes round-off
                bound = max(p.u_limit, abs(e))
                v = e + lam * d
                if v > bound:
                    v = bound
                elif v < -bound:
                    v = -bound
                uc[j] = v
            for i in range(a.shape[0]):
                a[i] = a[i] - (1.0 - lam) * w.a_aux[SWITCHING_ROW, i]
    if p.antiwindup == 1:
        if saturates(uc, p.u_limit):
            for j in range(zdot.shape[0]):
                zdot[j] = 0.0
    elif p.antiwindup == 2:
        if pushes_further(uc, w.u_aux[ADAPTATION_ROW], p.u_limit):
            for j in range(zdot.shape[0]):
                zdot[j] = 0.0


def _n_inputs(model) -> int:
    m = getattr(model, "n_inputs", None)
    return int(model.n) if m is None else int(m)


class InputLimits:
    """Mixin of the controllers with an input limit: validation, the law's fields,
    the hook's work arrays and the description."""

    u_limit: float | None
    fit_switching: bool
    antiwindup: str

    def _init_limits(self, u_limit, fit_switching, antiwindup=None) -> None:
        """Check and store the options (``None``: the tables' defaults)."""
        d = LimitConfig()
        u_limit = d.u_limit if u_limit is None else u_limit
        fit_switching = d.fit_switching if fit_switching is None else fit_switching
        antiwindup = AntiWindupConfig().antiwindup if antiwindup is None else antiwindup
        if u_limit is not None:
            try:
                u_limit = float(u_limit)
            except (TypeError, ValueError):
                u_limit = float("nan")
            if not (np.isfinite(u_limit) and u_limit > 0):
                raise ValueError(f"controller.u_limit: must be > 0, or none, got {u_limit!r}")
        if not isinstance(fit_switching, (bool, np.bool_)):
            raise ValueError(
                f"controller.fit_switching: must be true or false, got {fit_switching!r}"
            )
        if antiwindup not in ANTIWINDUP:
            raise ValueError(
                f"controller.antiwindup: must be one of {tuple(ANTIWINDUP)}, got {antiwindup!r}"
            )
        if u_limit is None and (fit_switching or antiwindup != "off"):
            used = "fit_switching = true" if fit_switching else f"antiwindup = {antiwindup!r}"
            raise ValueError(
                f"controller.u_limit: must be > 0 (the controller's input limit, in the "
                f"units of the inputs) with controller.{used}; got none"
            )
        self.u_limit = u_limit
        self.fit_switching = bool(fit_switching)
        self.antiwindup = antiwindup

    def _limit_params(self) -> tuple[float, int, int]:
        """``(u_limit, fit_switching, antiwindup)`` as the law's parameters read them
        (an unknown limit is ``inf``: never exceeded)."""
        limit = np.inf if self.u_limit is None else float(self.u_limit)
        return limit, int(self.fit_switching), ANTIWINDUP[self.antiwindup]

    def _limit_work(self) -> LimitWork:
        """``a_aux`` and ``u_aux`` with the rows the options need (none when off)."""
        rows = 2 if self.antiwindup == "conditional" else (1 if self.fit_switching else 0)
        n = int(self.model.n)  # type: ignore[attr-defined]
        m = _n_inputs(self.model)  # type: ignore[attr-defined]
        return LimitWork(np.zeros((rows, n)), np.zeros((rows, m)))

    def _limits_describe(self, antiwindup: bool = True) -> dict:
        out = {"u_limit": self.u_limit, "fit_switching": self.fit_switching}
        if antiwindup:
            out["antiwindup"] = self.antiwindup
        return out
