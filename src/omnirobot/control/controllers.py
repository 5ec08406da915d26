"""Trajectory-tracking controllers: classical SMC (eq. 14), RBF-adaptive SMC
(section III.B with the update law of NOTES §4) and a computed-torque PD baseline.

A controller sees only what a real controller sees: the *measured* state, the
reference and the time.  It holds its own *nominal* model of the plant (any
:class:`~omnirobot.plant.omni.SecondOrderPlant`), which may differ from the true plant
the simulator integrates.  Its interface:

``initial_state() -> z0``
    the adaptive states (a flat array; empty for non-adaptive controllers);
``compute(t, q, qd, qr, qrd, qrdd, z) -> (u, s, zdot)``
    control ``u``, sliding variables ``s`` (zeros where there are none) and the
    time derivative of the adaptive states.  The simulator integrates
    ``z_{k+1} = z_k + Ts zdot_k`` (forward Euler, NOTES §3).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from omnirobot import maths
from omnirobot.plant.omni import OmniRobot, RobotParams, SecondOrderPlant

SWITCHING = {"sign": 0, "sat": 1, "tanh": 2}


def _positive_vec(name: str, value: float | Sequence[float], n: int = 3, *, strict=True):
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    bad = ~np.isfinite(arr) | ((arr <= 0) if strict else (arr < 0))
    if np.any(bad):
        rel = "> 0" if strict else ">= 0"
        raise ValueError(f"{name}: every entry must be finite and {rel}, got {value!r}")
    return arr


class Controller:
    """Base class of the controllers (see the module docstring)."""

    name = "controller"
    #: whether ``compute`` returns meaningful sliding variables
    has_surface = True

    def __init__(self, model: SecondOrderPlant | None = None) -> None:
        self.model = model if model is not None else OmniRobot(RobotParams())

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def compute(self, t, q, qd, qr, qrd, qrdd, z):  # pragma: no cover - interface
        raise NotImplementedError

    def state_labels(self) -> list[str]:
        """Names of the adaptive states (columns in results)."""
        return []

    def describe(self) -> dict:
        raise NotImplementedError

    def _nominal_describe(self) -> dict:
        if isinstance(self.model, OmniRobot):
            return {"type": "omni", "params": self.model.params.to_dict()}
        return {"type": type(self.model).__name__}


class _SlidingBase(Controller):
    def __init__(self, model, k, eta, switching, boundary) -> None:
        super().__init__(model)
        self.k = _positive_vec("controller.k", k)
        self.eta = _positive_vec("controller.eta", eta, strict=False)
        if switching not in SWITCHING:
            raise ValueError(
                f"controller.switching: must be one of {sorted(SWITCHING)}, got {switching!r}"
            )
        self.switching = switching
        self.switch_kind = SWITCHING[switching]
        self.boundary = _positive_vec("controller.boundary", boundary)

    def _gains(self) -> dict:
        return {
            "k": self.k.tolist(),
            "eta": self.eta.tolist(),
            "switching": self.switching,
            "boundary": self.boundary.tolist(),
        }


class SlidingModeController(_SlidingBase):
    """Classical SMC, eq. (14): ``u = -B_w^-1 (A_w qdot - beta_d'' + k edot + eta sw(S))``.

    Parameters
    ----------
    model : SecondOrderPlant, optional
        Nominal model (default: the omni robot with the paper's parameters).
    k, eta : float or (3,) array
        Surface slopes (1/s) and switching gains (acceleration units); paper:
        ``k = (25, 25, 58)``, ``eta = (20, 20, 20)``.
    switching : {"sign", "sat", "tanh"}
        ``sign`` as in the paper, or a boundary layer of half-width ``boundary``.
    boundary : float or (3,) array
        Boundary-layer width for ``sat``/``tanh`` (units of ``S``).
    """

    name = "smc"

    def __init__(
        self,
        model: SecondOrderPlant | None = None,
        k: float | Sequence[float] = (25.0, 25.0, 58.0),
        eta: float | Sequence[float] = (20.0, 20.0, 20.0),
        switching: str = "sign",
        boundary: float | Sequence[float] = 0.05,
    ) -> None:
        super().__init__(model, k, eta, switching, boundary)

    def compute(self, t, q, qd, qr, qrd, qrdd, z):
        e = q - qr
        ed = qd - qrd
        s = maths.sliding_surface(e, ed, self.k, np.empty(3))
        f_hat = self.model.drift(q, qd)
        v = maths.smc_virtual_input(
            s, ed, qrdd, f_hat, self.k, self.eta, self.switch_kind, self.boundary, np.empty(3)
        )
        u = -self.model.solve_input(q, v)
        return u, s, np.zeros(0)

    def describe(self) -> dict:
        return {"type": self.name, **self._gains(), "nominal": self._nominal_describe()}


def default_centres(n_units: int = 5, n_inputs: int = 5, span: float = 1.0) -> np.ndarray:
    """Default RBF centres: unit ``j`` at ``c_j (1, ..., 1)`` with ``c_j`` evenly spaced
    in ``[-span, span]`` (``-1, -0.5, 0, 0.5, 1`` for 5 units)."""
    values = np.linspace(-span, span, n_units) if n_units > 1 else np.zeros(1)
    return np.repeat(values[:, None], n_inputs, axis=1)


class AdaptiveRBFSlidingModeController(_SlidingBase):
    """RBF-neural-network adaptive SMC (GD-ASMC-RBF), section III.B and NOTES §4.

    Three Gaussian RBF nets (eq. 16), net ``i`` fed with
    ``X_i = [e_i, edot_i, beta_d_i, beta_d_i', beta_d_i'']`` (eq. 17).

    ``form="structured"`` (the paper): the nets estimate ``a1, a2, a3`` of ``A_w``,
    ``a_i_hat = prior_i + w_i^T h_i``, and ``A_hat qdot`` replaces ``A_w qdot`` in
    eq. (22); the nominal model must be an :class:`OmniRobot`, whose ``B_w^-1`` is
    used.  ``form="unstructured"`` (textbook): net ``i`` estimates the whole drift,
    ``f_i_hat = prior_i(q, qdot) + w_i^T h_i``; works with any plant.

    Parameters
    ----------
    model : SecondOrderPlant, optional
        Nominal model (default: the paper's robot).
    k, eta, switching, boundary
        As for :class:`SlidingModeController`.
    form : {"structured", "unstructured"}
    n_units : int
        Hidden units per net (paper: 5).
    centres : (n_units, 5) or (3, n_units, 5) array, optional
        Centres ``c_ij`` (default :func:`default_centres`).
    widths : float or array, optional
        Widths ``b_ij`` (default 10.0: wide units, so each net is a smooth, nearly
        constant function of its input over the references' range; see docs/controllers.md).
    gamma : float or (3,) array
        Learning rates ``gamma_i``.
    leakage : float
        Sigma-modification ``sigma >= 0`` (0: the pure gradient law of NOTES §4).
    prior : {"zero", "nominal"}
        ``zero`` (the paper): the nets alone estimate ``a_i`` (or ``f_i``);
        ``nominal``: they estimate the correction to the nominal model's value.
    w0 : float or array
        Initial weights.
    dead_zone : float
        Adaptation is switched off on axes with ``|S_i| <= dead_zone`` (0: the pure law).
        A dead zone of a few ``eta Ts`` keeps the chattering of a sampled ``sign`` law
        from driving the weights (parameter drift).
    """

    name = "asmc-rbf"
    FORMS = ("structured", "unstructured")
    PRIORS = ("zero", "nominal")

    def __init__(
        self,
        model: SecondOrderPlant | None = None,
        k: float | Sequence[float] = (25.0, 25.0, 58.0),
        eta: float | Sequence[float] = (20.0, 20.0, 20.0),
        switching: str = "sign",
        boundary: float | Sequence[float] = 0.05,
        form: str = "structured",
        n_units: int = 5,
        centres: np.ndarray | None = None,
        widths: float | np.ndarray = 10.0,
        gamma: float | Sequence[float] = (10.0, 10.0, 10.0),
        leakage: float = 0.0,
        prior: str = "zero",
        w0: float | np.ndarray = 0.0,
        dead_zone: float = 0.0,
    ) -> None:
        super().__init__(model, k, eta, switching, boundary)
        if form not in self.FORMS:
            raise ValueError(f"controller.rbf.form: must be one of {self.FORMS}, got {form!r}")
        if form == "structured" and not isinstance(self.model, OmniRobot):
            raise ValueError(
                "controller.rbf.form: 'structured' needs an OmniRobot nominal model; "
                "use 'unstructured' for other plants"
            )
        if prior not in self.PRIORS:
            raise ValueError(f"controller.rbf.prior: must be one of {self.PRIORS}, got {prior!r}")
        if int(n_units) != n_units or n_units < 1:
            raise ValueError(f"controller.rbf.n_units: must be an integer >= 1, got {n_units!r}")
        self.form = form
        self.prior = prior
        self.n_units = int(n_units)
        n_in = 5
        c = default_centres(self.n_units, n_in) if centres is None else np.asarray(centres, float)
        if c.shape == (self.n_units, n_in):
            c = np.broadcast_to(c, (3, self.n_units, n_in))
        if c.shape != (3, self.n_units, n_in) or not np.all(np.isfinite(c)):
            raise ValueError(
                f"controller.rbf.centres: need shape ({self.n_units}, 5) or "
                f"(3, {self.n_units}, 5) of finite numbers, got {np.shape(centres)}"
            )
        self.centres = np.ascontiguousarray(c, dtype=float)
        b = np.broadcast_to(np.asarray(widths, dtype=float), (3, self.n_units)).copy()
        if np.any(~np.isfinite(b) | (b <= 0)):
            raise ValueError(f"controller.rbf.widths: must be > 0, got {widths!r}")
        self.widths = b
        self.gamma = _positive_vec("controller.rbf.gamma", gamma, strict=False)
        if not (np.isfinite(leakage) and leakage >= 0):
            raise ValueError(f"controller.rbf.leakage: must be >= 0, got {leakage!r}")
        self.leakage = float(leakage)
        if not (np.isfinite(dead_zone) and dead_zone >= 0):
            raise ValueError(f"controller.rbf.dead_zone: must be >= 0, got {dead_zone!r}")
        self.dead_zone = float(dead_zone)
        w = np.broadcast_to(np.asarray(w0, dtype=float), (3, self.n_units)).copy()
        if not np.all(np.isfinite(w)):
            raise ValueError(f"controller.rbf.w0: must be finite, got {w0!r}")
        self.w0 = w
        if form == "structured":
            a1, a2, a3, _, _ = self.model.coefficients
            nominal = np.array([a1, a2, a3])
        else:
            nominal = np.ones(3)  # marks "use the nominal drift" in compute()
        self.prior_values = nominal if prior == "nominal" else np.zeros(3)

    def initial_state(self) -> np.ndarray:
        return self.w0.ravel().copy()

    def state_labels(self) -> list[str]:
        return [f"w{i + 1}{j + 1}" for i in range(3) for j in range(self.n_units)]

    def activations(self, e, ed, qr, qrd, qrdd) -> np.ndarray:
        """Hidden-layer outputs ``h`` of the three nets, shape ``(3, n_units)``."""
        h = np.empty((3, self.n_units))
        x = np.empty(5)
        for i in range(3):
            maths.rbf_input(e, ed, qr, qrd, qrdd, i, x)
            maths.gaussian_rbf(x, self.centres[i], self.widths[i], h[i])
        return h

    def compute(self, t, q, qd, qr, qrd, qrdd, z):
        w = z.reshape(3, self.n_units)
        e = q - qr
        ed = qd - qrd
        s = maths.sliding_surface(e, ed, self.k, np.empty(3))
        h = self.activations(e, ed, qr, qrd, qrdd)
        net = np.sum(w * h, axis=1)
        wdot = np.empty((3, self.n_units))
        s_learn = maths.dead_zone(s, self.dead_zone, np.empty(3))
        if self.form == "structured":
            a_hat = self.prior_values + net
            f_hat = maths.structured_drift(a_hat, qd, np.empty(3))
            maths.structured_weight_rates(h, s_learn, qd, self.gamma, self.leakage, w, wdot)
        else:
            f_hat = net + (self.model.drift(q, qd) if self.prior == "nominal" else 0.0)
            maths.unstructured_weight_rates(h, s_learn, self.gamma, self.leakage, w, wdot)
        v = maths.smc_virtual_input(
            s, ed, qrdd, f_hat, self.k, self.eta, self.switch_kind, self.boundary, np.empty(3)
        )
        u = -self.model.solve_input(q, v)
        return u, s, wdot.ravel()

    def estimates(self, weights: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Net outputs ``w_i^T h_i`` (+ prior) for stored weights and activations."""
        return self.prior_values * (self.form == "structured") + np.sum(
            weights.reshape(3, self.n_units) * h, axis=1
        )

    def describe(self) -> dict:
        return {
            "type": self.name,
            **self._gains(),
            "rbf": {
                "form": self.form,
                "n_units": self.n_units,
                "centres": self.centres.tolist(),
                "widths": self.widths.tolist(),
                "gamma": self.gamma.tolist(),
                "leakage": self.leakage,
                "prior": self.prior,
                "w0": self.w0.tolist(),
                "dead_zone": self.dead_zone,
            },
            "nominal": self._nominal_describe(),
        }


class ComputedTorqueController(Controller):
    """Computed-torque PD baseline: ``u = -G^-1 (f_hat - beta_d'' + kd edot + kp e)``.

    With an exact model the error obeys ``eddot + kd edot + kp e = 0``; defaults
    ``kp = 400`` (1/s^2), ``kd = 40`` (1/s) give a critically damped 20 rad/s loop.
    """

    name = "ctc"
    has_surface = False

    def __init__(
        self,
        model: SecondOrderPlant | None = None,
        kp: float | Sequence[float] = 400.0,
        kd: float | Sequence[float] = 40.0,
    ) -> None:
        super().__init__(model)
        self.kp = _positive_vec("controller.kp", kp)
        self.kd = _positive_vec("controller.kd", kd)

    def compute(self, t, q, qd, qr, qrd, qrdd, z):
        e = q - qr
        ed = qd - qrd
        f_hat = self.model.drift(q, qd)
        v = maths.pd_virtual_input(e, ed, qrdd, f_hat, self.kp, self.kd, np.empty(3))
        u = -self.model.solve_input(q, v)
        return u, np.zeros(3), np.zeros(0)

    def describe(self) -> dict:
        return {
            "type": self.name,
            "kp": self.kp.tolist(),
            "kd": self.kd.tolist(),
            "nominal": self._nominal_describe(),
        }


CONTROLLER_NAMES = ("smc", "asmc-rbf", "ctc")
