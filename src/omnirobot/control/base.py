"""What every controller is, and the helpers the control laws share.

A controller sees only what a real controller sees: the *measured* state, the
reference and the time.  It carries its own *nominal* model of the plant (any plant:
a registered one such as :class:`~omnirobot.plant.omni.OmniRobot`, or an object with
the :class:`~omnirobot.plant.base.SecondOrderPlant` interface), which may differ from
the true plant the simulator integrates.

Interface (what :func:`omnirobot.simulate` uses):

``initial_state() -> z0``
    the adaptive states (a flat array; empty for static laws);
``compute(t, q, dq, r, dr, ddr, z) -> (u, s, zdot)``
    control ``u`` (m,), sliding variables ``s`` (n,; zeros where there are none) and
    the time derivative of the adaptive states.  The simulator integrates
    ``z_{k+1} = z_k + Ts zdot_k`` (forward Euler, docs/conventions.md §3).

A *registered* controller (a :class:`Controller` subclass with a
:class:`~omnirobot.registry.ControllerSpec`) implements ``compute`` through its law
function (:mod:`omnirobot.registry`), which the compiled engine calls too: it
provides :meth:`Controller.law_params` and :meth:`Controller.law_work` (the law's
parameter and work arrays, as named tuples).  Any other object with ``compute`` runs
on the readable Python path.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

__all__ = ["Controller", "gains_of"]


class Controller:
    """Base class of the controllers (see the module docstring).

    Parameters
    ----------
    model : plant, optional
        The controller's nominal model (default: the paper's omni robot).
    """

    name = "controller"
    #: whether ``compute`` returns meaningful sliding variables
    has_surface = True
    #: the registry entry of a registered controller (set by its module)
    spec: ClassVar[Any] = None

    def __init__(self, model: Any = None) -> None:
        if model is None:
            from omnirobot.plant.omni import OmniRobot

            model = OmniRobot()
        self.model = model

    @property
    def n(self) -> int:
        """Coordinates of the nominal model."""
        return int(self.model.n)

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def state_labels(self) -> list[str]:
        """Names of the adaptive states (columns in results)."""
        return []

    def law_params(self) -> tuple:
        """The parameters of the registered law (a named tuple of arrays and numbers)."""
        raise NotImplementedError

    def law_constants(self) -> dict[str, bool | int]:
        """Compile-time constants of the registered law: module-level names (``_NAME``)
        that the law, or a function it calls, reads, with the values this controller
        needs (bools or ints).  The engines bind them into their copies of those
        functions, one kernel per set of values, so that a branch on a constant that is
        off is not compiled (docs/extending.md §1.9).  Default: none."""
        return {}

    def law_work(self) -> tuple:
        """Work arrays of the registered law (a named tuple; allocated once per run)."""
        return (np.zeros(1),)

    def compute(self, t, q, dq, r, dr, ddr, z):
        """``(u, s, zdot)`` from the measured state, the reference and the states.

        For a registered controller this runs the same control step as the simulation
        loop (nominal drift, the law, the nominal model's input solve)."""
        from omnirobot.sim.engine import python_control_step

        return python_control_step(self, t, q, dq, r, dr, ddr, z)

    def describe(self) -> dict:
        raise NotImplementedError

    def _nominal_describe(self) -> dict:
        from omnirobot.plant.base import Plant

        if isinstance(self.model, Plant):
            return {"type": self.model.spec.name, "params": self.model.params.to_dict()}
        return {"type": type(self.model).__name__}

    @classmethod
    def from_config(cls, table: Any, model: Any) -> Controller:
        """The controller from its configuration table (the fields of ``cls.spec.config``
        read off ``table``) and its nominal ``model``."""
        config = cls.spec.config
        own = {f: getattr(table, f) for f in config.model_fields if f != "type"}
        cfg = config.model_validate(own)
        return cls.from_table(cfg, model)

    @classmethod
    def from_table(cls, cfg: Any, model: Any) -> Controller:
        """The controller from a validated instance of its own table."""
        kwargs = {f: getattr(cfg, f) for f in type(cfg).model_fields if f != "type"}
        return cls(model, **kwargs)


def gains_of(names: Sequence[str], obj: Any) -> dict:
    """``{name: obj.name as a list}`` for the descriptions of controllers."""
    out = {}
    for name in names:
        value = getattr(obj, name)
        out[name] = value.tolist() if hasattr(value, "tolist") else value
    return out
