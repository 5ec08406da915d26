"""The registry of plants and controllers: one entry per model or control law.

A **plant** entry (:class:`PlantSpec`) declares its configuration table (a pydantic
model: the only home of its parameters' defaults, units and ranges), its dimensions
(``n`` generalised coordinates, ``m >= n`` inputs), and its dynamics as three
Numba-compilable functions over flat float64 arrays::

    accel(q, dq, u, p, out)     # out <- f(q, dq) + G(q) u          (eq. (1) for the omni robot)
    drift(q, dq, p, out)        # out <- f(q, dq)                   (a controller's nominal model)
    solve_input(q, a, p, u)     # u <- a solution of G(q) u = a     (minimum norm for m > n)

where ``p`` is the plant's parameter vector (:meth:`Plant.packed`).

A **controller** entry (:class:`ControllerSpec`) declares its configuration table and
its law, one Numba-compilable function::

    law(t, q, dq, r, dr, ddr, f_nom, z, p, w, a, s, zdot)

over the measured state ``q, dq`` (n,), the reference ``r, dr, ddr`` (n,), the nominal
drift ``f_nom = f_hat(q, dq)`` (n,), the adaptive states ``z`` (nz,), the law's
parameters ``p`` and work arrays ``w`` (tuples of arrays made by the controller
object); it writes the commanded generalised acceleration ``a`` (n,), the sliding
variables ``s`` (n,) and the rates ``zdot`` (nz,).  The loop then applies
``u = solve_input(q, a)`` of the controller's *nominal* model
(docs/architecture.md, "the data flow of one run").

The readable Python loop and the compiled engine call these same functions
(:mod:`omnirobot.sim.loop`), so they agree to the bit by construction.

Entries come from three places: the built-in modules (``omnirobot.plant.omni``,
``omnirobot.control.*``), which register themselves on import; and plug-ins, found
through the entry-point groups ``omnirobot.plants`` and ``omnirobot.controllers`` of
installed packages (docs/extending.md).  An entry point names a spec object or a
module that registers its specs on import.  A plug-in that fails to load is recorded
(:func:`plugin_errors`) and named in error messages; the other entries keep working.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from types import ModuleType
from typing import Any

__all__ = [
    "ControllerSpec",
    "PlantSpec",
    "controller_names",
    "controller_spec",
    "controllers",
    "plant_names",
    "plant_spec",
    "plants",
    "plugin_errors",
    "register",
    "unregister",
    "spec_of",
]

#: entry-point groups searched for plug-ins
PLANT_GROUP = "omnirobot.plants"
CONTROLLER_GROUP = "omnirobot.controllers"


@dataclass(frozen=True)
class PlantSpec:
    """A registered plant model.

    Attributes
    ----------
    name : str
        The value of ``robot.type`` in a run configuration (e.g. ``"omni"``).
    cls : type
        The plant class; ``cls.from_config(params_config, **options)`` builds it and
        ``cls(...)`` objects are what :func:`omnirobot.simulate` takes.
    config : type
        The pydantic model of its ``[robot]`` table (parameters, with ``type``).
    n, m : int
        Generalised coordinates and inputs (``m >= n``).  A plant class whose instances
        differ in their number of inputs (the wheel-table model: one input per wheel)
        declares the fewest here and gives each instance's in its ``n_inputs``; a run,
        and the compiled engine's kernel, take the instance's.
    accel, drift, solve_input : callable
        The dynamics (module docstring), Numba-compilable.
    coordinate_names, coordinate_units : tuple of str
        Names and units of the coordinates (``("x", "y", "phi")``, ``("m", "m", "rad")``).
    input_names : tuple of str
        Names of the inputs (``("u1", "u2", "u3")``).
    input_unit : str
        Unit of the inputs (``"V"``).
    description : str
        One line for ``--help`` and listings.
    wheel_speeds : callable, optional
        ``wheel_speeds(q, dq, p, out)``: ``out`` (m,) <- the angular speed of each
        wheel (rad/s, positive in the direction of a positive input), Numba-compilable;
        for wheeled robots (physical figures, encoders, motors).  ``None``: the plant
        has no wheels.
    variant_of : str, optional
        The name of the plant whose ``cls.from_config`` builds this model for some of
        its robots (the wheel-table model ``"wheel-table"`` is what ``plant.type =
        "omni"`` runs for every platform but the paper's robot).  A variant is not a
        ``plant.type`` of its own: :func:`plants` and :func:`plant_spec` leave it out,
        :func:`spec_of` (which the engine asks) finds it.
    from_wheel_speeds : callable, optional
        ``from_wheel_speeds(q, w, p, out)``: ``out`` (n,) <- the generalised velocity
        whose wheel speeds are ``w`` (m,) at the pose ``q``: the inverse of
        ``wheel_speeds`` (its least-squares inverse when ``m > n``), Numba-compilable;
        what odometry integrates (docs/sensors.md §3).  ``None``: no odometry.
    options : type, optional
        The pydantic table of the plant's own options, ``[plant.<name>]`` of a run
        configuration (the MuJoCo plant's ``[plant.mujoco]``); ``from_config`` gets it
        as ``options=``.  ``None``: none.
    nominal : str, optional
        The plant type whose ``from_config`` builds the controller's nominal model from
        the same ``[robot]`` table (the MuJoCo plant's controllers use eq. (1):
        ``"omni"``).  ``None``: the plant itself.
    stepper : callable, optional
        A plant that advances itself (a physics engine, docs/mujoco.md §3):
        ``stepper(plant, q0, qd0, dt, rows, sensing, x_offset)`` returns a session whose
        ``period`` replaces step 5 of the loop (the RK4 of ``accel``; same arguments as
        ``sim.loop.rk4_period``; ``x_offset``: where the encoders' wheel angles start in
        the extra states) and whose ``wheel_speed`` (rows, m) records the true wheel
        speeds.  Such a plant runs on the loop in Python; the control
        step is compiled on the compiled engine.  ``accel``, ``drift``, ``solve_input``
        are then the analytic model of the same robot (what it is compared with).
    """

    name: str
    cls: type
    config: type
    n: int
    m: int
    accel: Callable
    drift: Callable
    solve_input: Callable
    coordinate_names: tuple[str, ...]
    coordinate_units: tuple[str, ...]
    input_names: tuple[str, ...]
    input_unit: str
    description: str = ""
    wheel_speeds: Callable | None = None
    variant_of: str | None = None
    from_wheel_speeds: Callable | None = None
    options: type | None = None
    nominal: str | None = None
    stepper: Callable | None = None
    source: str = field(default="built-in", compare=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.n, int) and isinstance(self.m, int) and 1 <= self.n <= self.m):
            raise ValueError(
                f"plant {self.name!r}: need integers 1 <= n <= m, got {self.n}, {self.m}"
            )
        if len(self.coordinate_names) != self.n or len(self.coordinate_units) != self.n:
            raise ValueError(f"plant {self.name!r}: need {self.n} coordinate names and units")
        if len(self.input_names) != self.m:
            raise ValueError(f"plant {self.name!r}: need {self.m} input names")


@dataclass(frozen=True)
class ControllerSpec:
    """A registered controller.

    Attributes
    ----------
    name : str
        The value of ``controller.type`` (e.g. ``"super-twisting"``).
    cls : type
        The controller class; ``cls.from_config(config, nominal_model)`` builds it.
    config : type
        The pydantic model of its ``[controller]`` table (with ``type``).
    law : callable
        The control law (module docstring), Numba-compilable.
    uses_drift : bool
        Whether the law reads ``f_nom`` (the loop skips computing it otherwise).
    post : callable, optional
        A hook of the control step after the input solve,
        ``post(q, a, s, z, p, w, zdot, uc)``, Numba-compilable: it may change the
        command ``uc`` (m,) (and ``a``) and the rates ``zdot``, e.g. to keep the
        command inside the controller's own input limit or to stop the adaptation
        while the command saturates (docs/controllers.md §7).  With a hook, the law's
        work tuple ``w`` has the arrays ``a_aux`` (K, n) and ``u_aux`` (K, m), K >= 0:
        before calling ``post`` the loop solves ``u_aux[j] = solve_input(q, a_aux[j])``
        with the nominal model for every row ``j`` (the law writes ``a_aux``).
        ``None`` (the default): no hook.
    label : str
        A short display name (``"SMC"``, ``"GD-ASMC-RBF"``).
    description : str
        One line for ``--help`` and listings.
    """

    name: str
    cls: type
    config: type
    law: Callable
    uses_drift: bool = True
    label: str = ""
    description: str = ""
    post: Callable | None = None
    source: str = field(default="built-in", compare=False)


_PLANTS: dict[str, PlantSpec] = {}
_CONTROLLERS: dict[str, ControllerSpec] = {}
_ERRORS: dict[str, str] = {}
_loaded = False
_lock = threading.RLock()

#: packages whose modules register the built-in entries (every module is imported)
_BUILTIN_PACKAGES = ("omnirobot.plant", "omnirobot.control")
#: listed first, in this order (the paper's two controllers); the others alphabetically
_FIRST = ("omni", "smc", "asmc-rbf")


def _ordered(table: dict) -> dict:
    """Built-in entries (``_FIRST``, then by name), then plug-ins in the order loaded."""
    names = list(table)

    def key(name: str) -> tuple:
        builtin = table[name].source == "built-in"
        first = _FIRST.index(name) if name in _FIRST else len(_FIRST)
        return (not builtin, first, name if builtin else "", names.index(name))

    return {n: table[n] for n in sorted(names, key=key)}


def _import_builtins() -> None:
    import pkgutil

    for package in _BUILTIN_PACKAGES:
        pkg = importlib.import_module(package)
        for info in pkgutil.iter_modules(pkg.__path__):
            importlib.import_module(f"{package}.{info.name}")


def register(spec: PlantSpec | ControllerSpec) -> PlantSpec | ControllerSpec:
    """Add ``spec`` to the registry (returns it, so a module can write
    ``SPEC = register(ControllerSpec(...))``).  A second entry with the same name
    replaces the first only if it is the same class (a module reloaded)."""
    table = _PLANTS if isinstance(spec, PlantSpec) else _CONTROLLERS
    if not isinstance(spec, (PlantSpec, ControllerSpec)):
        raise TypeError(f"register: expected a PlantSpec or ControllerSpec, got {spec!r}")
    if spec.source == "built-in" and not spec.cls.__module__.startswith("omnirobot."):
        from dataclasses import replace

        spec = replace(spec, source=f"registered by {spec.cls.__module__}")
    with _lock:
        old = table.get(spec.name)
        same = (old.cls.__module__, old.cls.__qualname__) == (
            spec.cls.__module__, spec.cls.__qualname__) if old is not None else True  # fmt: skip
        if not same:
            kind = "plant" if table is _PLANTS else "controller"
            raise ValueError(
                f"{kind} {spec.name!r} is already registered by {old.cls.__module__}."
                f"{old.cls.__qualname__}"
            )
        table[spec.name] = spec
    return spec


def unregister(name: str, kind: str = "controller") -> None:
    """Remove the entry ``name`` of ``kind`` (``"controller"`` or ``"plant"``), e.g. one a
    notebook or a test registered for a while."""
    table = _PLANTS if kind == "plant" else _CONTROLLERS
    with _lock:
        table.pop(name, None)


def _load_plugins(group: str) -> None:
    try:
        points = metadata.entry_points(group=group)
    except Exception as exc:  # noqa: BLE001 - a broken installation must not stop us
        _ERRORS[f"{group}:*"] = f"{type(exc).__name__}: {exc}"
        return
    for ep in points:
        try:
            obj = ep.load()
            if isinstance(obj, ModuleType):
                continue  # a module that registers its entries on import
            for item in obj if isinstance(obj, (list, tuple)) else [obj]:
                register(_with_source(item, ep))
        except Exception as exc:  # noqa: BLE001 - named in messages, the rest keeps working
            _ERRORS[ep.name] = f"{ep.value}: {type(exc).__name__}: {' '.join(str(exc).split())}"


def _with_source(spec: Any, ep: metadata.EntryPoint) -> Any:
    from dataclasses import replace

    if not isinstance(spec, (PlantSpec, ControllerSpec)):
        raise TypeError(f"expected a PlantSpec or ControllerSpec, got {type(spec).__name__}")
    return replace(spec, source=f"plug-in {ep.value}")


def load() -> None:
    """Import the built-in entries and the plug-ins (once per process)."""
    global _loaded
    if _loaded:
        return
    with _lock:
        if _loaded:
            return
        _import_builtins()
        _loaded = True  # before the plug-ins: one that imports omnirobot must not recurse
        _load_plugins(PLANT_GROUP)
        _load_plugins(CONTROLLER_GROUP)


def plants() -> dict[str, PlantSpec]:
    """Every registered plant, by name (built-in first, then plug-ins); the values of
    ``plant.type`` (variants, :attr:`PlantSpec.variant_of`, are left out)."""
    load()
    return _ordered({n: s for n, s in _PLANTS.items() if s.variant_of is None})


def controllers() -> dict[str, ControllerSpec]:
    """Every registered controller, by name (built-in first, then plug-ins)."""
    load()
    return _ordered(_CONTROLLERS)


def plant_names() -> list[str]:
    return list(plants())


def controller_names() -> list[str]:
    return list(controllers())


def plugin_errors() -> dict[str, str]:
    """Plug-ins that failed to load: entry-point name -> ``"module:object: error"``."""
    load()
    return dict(_ERRORS)


def _unknown(kind: str, name: Any, names: list[str]) -> ValueError:
    listed = ", ".join(repr(n) for n in names)
    text = f"{kind}.type: unknown {kind} {name!r}; registered: {listed}"
    broken = plugin_errors()
    if broken:
        text += "; plug-ins that failed to load: " + "; ".join(
            f"{n} ({e})" for n, e in broken.items()
        )
    return ValueError(text)


def plant_spec(name: str) -> PlantSpec:
    """The plant registered as ``name``; ``ValueError`` listing the registered names."""
    table = plants()
    if name not in table:
        raise _unknown("robot", name, list(table))
    return table[name]


def controller_spec(name: str) -> ControllerSpec:
    """The controller registered as ``name``; ``ValueError`` listing the registered names."""
    table = controllers()
    if name not in table:
        raise _unknown("controller", name, list(table))
    return table[name]


def spec_of(obj: Any) -> PlantSpec | ControllerSpec | None:
    """The registered spec whose class is *exactly* ``type(obj)`` (a subclass may
    override anything, so it is not the registered entry), else None."""
    load()
    for table in (_PLANTS, _CONTROLLERS):
        for spec in table.values():
            if type(obj) is spec.cls:
                return spec
    return None
