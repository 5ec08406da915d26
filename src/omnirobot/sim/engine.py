"""Running the loop of :mod:`omnirobot.sim.loop`: on the readable Python path, or
compiled by Numba and specialised per (plant, controller, nominal model).

A run is three steps, the same on both paths:

* :func:`prepare` -- validation, the random draws (noise first, then the samples of
  random disturbances, from one ``numpy.random.Generator(seed)``), the reference
  evaluated at every ``t_k``, the plant's parameter vectors, the encoded disturbance,
  the law's parameters and work arrays;
* :func:`execute` -- the loop itself, ``run_loop`` of :mod:`omnirobot.sim.loop`:
  either the plain Python function, with its names ``_accel``, ``_control``, ...
  bound to the registered functions (or to adapters of user-defined plants and
  controllers), or a compiled copy of it with those names bound to compiled copies
  of the same functions;
* :func:`assemble` -- the :class:`~omnirobot.sim.result.SimulationResult`.

What compiles: a plant whose class is exactly a registered plant's, with a built-in
disturbance; a controller whose class is exactly a registered controller's (no
instance overrides), whose nominal model is a registered plant.  Anything else runs
on the Python path (:func:`unsupported_reason` says why).  Every plain function
reachable from the registered functions (through module globals) is compiled too, so
a law can call helpers of its own module or of another one.

Compiled kernels are cached on disk (Numba ``cache=True``, in ``__pycache__`` beside
``loop.py`` or in Numba's user cache directory): the name of a kernel carries a hash
of the source files of every function it compiles, so editing a law or a plant
recompiles it.  The first use of a new (plant, controller, nominal) triple compiles
it (about 5 s on this project's two-core machine, docs/architecture.md); later runs,
in any process, load it in a fraction of a second.  ``python -m omnirobot.sim``
compiles (or loads) the kernels of every registered controller on the omni robot.

The kernel is compiled without Numba's reference counting (``_nrt=False``: the loop
allocates nothing), with NumPy's floating-point error model (a division by zero gives
inf/nan as in Python), and releases the GIL (``nogil=True``), so batches can run on
threads as well as on forked processes.  Its specialisation also binds the plant's
dimensions ``_N`` and ``_M`` as constants and ``_workspace`` to a work buffer on the
kernel's own stack (:func:`_stack_workspace`): with constant offsets and sizes, the
loops over coordinates unroll and LLVM keeps the state, the RK4 stages and the
control step's values in registers, as a hand-written loop over scalars would.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import threading
import types
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from omnirobot import registry
from omnirobot.plant import disturbances as _dist
from omnirobot.plant import motor as _motor
from omnirobot.plant.base import Plant
from omnirobot.plant.references import (
    CurveReference,
    ReferenceSample,
    SplineReference,
    StepReference,
)
from omnirobot.sim import loop as _loop
from omnirobot.sim import sensors as _sensors
from omnirobot.sim.result import (
    MeasurementNoise,
    SimulationDiverged,
    SimulationResult,
    check_memory,
    check_timing,
    check_vector,
    divergence_message,
    run_record,
)
from omnirobot.sim.wheels import wheel_speeds_of

__all__ = [
    "ENGINES",
    "Prepared",
    "assemble",
    "compile_engine",
    "ensure_compiled",
    "execute",
    "kernel_cached",
    "kernel_for",
    "kernel_key",
    "law_constants",
    "prepare",
    "python_control_step",
    "run",
    "simulate_compiled",
    "unsupported_reason",
]

#: accepted values of ``simulate(..., engine=...)``
ENGINES = ("auto", "compiled", "python")

# functions of the loop that stay calls in the compiled kernel (not inlined at the
# Numba level): the disturbance parts are off the common path, and inlining them
# four times per RK4 step costs compile time for nothing
_NOT_INLINED = {"_part_at"}

#: how the compiled engine inlines the loop's functions into its kernel
#: (docs/simulation.md §5): ``"always"`` at Numba's level (the default: the fastest
#: kernels), ``"never"`` (LLVM's calls: about a third of the compile time, kernels about
#: three times slower; the same arithmetic, so the same bits).  The environment variable
#: ``OMNIROBOT_JIT_INLINE`` chooses; the test suite sets ``"never"``.
JIT_INLINE_MODES = ("always", "never")


def jit_inline() -> str:
    """The inlining mode of kernels built now: ``OMNIROBOT_JIT_INLINE`` (default
    ``"always"``), one of :data:`JIT_INLINE_MODES`."""
    mode = os.environ.get("OMNIROBOT_JIT_INLINE", "always").strip() or "always"
    if mode not in JIT_INLINE_MODES:
        raise ValueError(
            f"OMNIROBOT_JIT_INLINE: must be one of {', '.join(JIT_INLINE_MODES)}, got {mode!r}"
        )
    return mode


# --------------------------------------------------------------------------------------
# what runs where
# --------------------------------------------------------------------------------------


def _registered_plant(plant) -> registry.PlantSpec | None:
    spec = registry.spec_of(plant)
    return spec if isinstance(spec, registry.PlantSpec) else None


def _registered_controller(controller) -> registry.ControllerSpec | None:
    spec = registry.spec_of(controller)
    return spec if isinstance(spec, registry.ControllerSpec) else None


def _instance_overrides(controller) -> list[str]:
    return sorted(k for k, v in vars(controller).items() if callable(v) and not k.startswith("_"))


def unsupported_reason(plant, controller, sensors=None) -> str | None:
    """Why the compiled engine cannot run this plant/controller pair (``None``: it can).

    It runs registered plants (class exactly a registered one: a subclass may override
    anything) with a built-in disturbance, and registered controllers with a
    registered nominal model, with every option of ``sensors``
    (:class:`~omnirobot.sim.sensors.Sensors`; only a kernel that failed to compile
    depends on it).
    """
    if importlib.util.find_spec("numba") is None:
        return "numba is not installed"
    pspec = _registered_plant(plant)
    if pspec is None:
        base = next((s for s in registry.plants().values() if isinstance(plant, s.cls)), None)
        if base is not None:
            return (
                f"plant {type(plant).__name__} is not the built-in {base.cls.__name__} (a subclass)"
            )
        return f"plant {type(plant).__name__} is not a registered plant"
    if not _dist.is_builtin(plant.disturbance):
        return f"disturbance {type(plant.disturbance).__name__} is not a built-in disturbance"
    cspec = _registered_controller(controller)
    if cspec is None:
        return f"controller {type(controller).__name__} is not a registered controller"
    overrides = _instance_overrides(controller)
    if overrides:
        if "describe" in overrides:
            try:
                extra = set(controller.describe()) - set(type(controller).describe(controller))
            except Exception as exc:  # noqa: BLE001 - then the Python path reports it
                return f"describe() failed: {exc}"
            if extra:
                return f"option(s) {sorted(extra)} not implemented in the compiled engine"
        return f"controller overrides {overrides} on the instance"
    nominal = getattr(controller, "model", None)
    nspec = _registered_plant(nominal)
    if nspec is None:
        return f"nominal model {type(nominal).__name__} is not a registered plant"
    if int(nominal.n) != int(plant.n):
        return f"nominal model has {nominal.n} coordinates, the plant {plant.n}"
    failed = _FAILED.get(_key(pspec, cspec, nspec, actuator_of(plant),
                              _sensors.sensing_kind(sensors), _inputs_of(plant),
                              law_constants(controller)))  # fmt: skip
    if failed is not None:
        return (
            f"the kernel of ({pspec.name}, {cspec.name}, {nspec.name}) failed to compile: {failed}"
        )
    return None


# --------------------------------------------------------------------------------------
# specialisation: the loop with its names bound, in Python or compiled
# --------------------------------------------------------------------------------------


def _global_names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _global_names(const)
    return names


def _plain_callees(fn) -> list:
    """Plain Python functions ``fn`` calls through its module globals."""
    out = []
    for name in sorted(_global_names(fn.__code__)):
        obj = fn.__globals__.get(name)
        if isinstance(obj, types.FunctionType):
            out.append(obj)
    return out


def _tree(roots) -> list:
    """Every plain function reachable from ``roots`` (roots included), in a stable order."""
    seen: dict[int, Any] = {}
    stack = list(roots)
    while stack:
        fn = stack.pop()
        if id(fn) in seen:
            continue
        seen[id(fn)] = fn
        stack.extend(_plain_callees(fn))
    return sorted(seen.values(), key=lambda f: (f.__module__, f.__qualname__))


def _source_hash(functions) -> str:
    h = hashlib.sha1()
    for path in sorted({inspect.getsourcefile(f) or f.__code__.co_filename for f in functions}):
        try:
            with open(path, "rb") as fh:
                h.update(fh.read())
        except OSError:  # pragma: no cover - no source on disk: hash the bytecode
            h.update(path.encode())
    for f in functions:
        h.update(f.__code__.co_code)
    return h.hexdigest()[:12]


def _copy(fn, namespace: dict, qualname: str | None = None):
    copy = types.FunctionType(fn.__code__, namespace, fn.__name__, fn.__defaults__,
                              fn.__closure__)  # fmt: skip
    copy.__qualname__ = qualname or fn.__qualname__
    copy.__module__ = fn.__module__
    copy.__doc__ = fn.__doc__
    return copy


def law_constants(controller) -> tuple[tuple[str, bool | int], ...]:
    """The compile-time constants of a registered controller's law,
    ``controller.law_constants()`` (docs/extending.md §1.9), as sorted ``(name, value)``
    pairs: a part of the kernel's key.  ``ValueError`` for anything but module-level
    names bound to bools or ints."""
    get = getattr(controller, "law_constants", None)
    raw = get() if callable(get) else {}
    if not isinstance(raw, dict):
        raise ValueError(
            f"{type(controller).__name__}.law_constants(): must return a dict, got {raw!r}"
        )
    out = []
    for name, value in sorted(raw.items()):
        if not (isinstance(name, str) and name.isidentifier()):
            raise ValueError(
                f"{type(controller).__name__}.law_constants(): names must be identifiers, "
                f"got {name!r}"
            )
        if isinstance(value, np.bool_):
            value = bool(value)
        elif isinstance(value, np.integer):
            value = int(value)
        if not isinstance(value, (bool, int)):
            raise ValueError(
                f"{type(controller).__name__}.law_constants(): {name} must be a bool or an "
                f"int, got {value!r}"
            )
        out.append((name, value))
    return tuple(out)


def _constants_read(fn, constants: tuple) -> tuple:
    """The pairs of ``constants`` whose names ``fn`` or a function it calls reads (the
    ones its copies must bind)."""
    if not constants:
        return ()
    names: set[str] = set()
    for f in _tree([fn]):
        names |= _global_names(f.__code__)
    return tuple(item for item in constants if item[0] in names)


def _constants_tag(constants: tuple) -> str:
    """The part of a kernel's name that says its constants (``_factored0``)."""
    return "".join(f"_{name.strip('_').lower()}{int(value)}" for name, value in constants)


_PY_CONSTANTS: dict[tuple, Any] = {}


def _python_constants(fn, constants: tuple):
    """The Python path's copy of ``fn`` with ``constants`` bound: ``fn`` itself if
    neither it nor a callee reads them, else a copy whose globals bind them and whose
    callees that read them are such copies (as :meth:`_Compiler.jit` does)."""
    own = _constants_read(fn, constants)
    if not own:
        return fn
    key = (id(fn), own)
    copy = _PY_CONSTANTS.get(key)
    if copy is not None:
        return copy[1]
    ns = dict(fn.__globals__)
    for name in sorted(_global_names(fn.__code__)):
        obj = ns.get(name)
        if isinstance(obj, types.FunctionType):
            ns[name] = _python_constants(obj, own)
    ns.update(own)
    copy = _copy(fn, ns)
    _PY_CONSTANTS[key] = (fn, copy)  # (fn kept alive: its id() is not reused)
    return copy


class _Compiler:
    """Compiled copies of plain functions, each calling the compiled copies of its
    callees (one copy per function, inlining mode and set of constants per process)."""

    def __init__(self) -> None:
        self.memo: dict[tuple[int, str], Any] = {}
        self.lock = threading.RLock()
        #: the inlining mode of the copies made now (:data:`JIT_INLINE_MODES`); set by
        #: :func:`kernel_for` for the kernel it builds
        self.mode = "always"

    def jit(self, fn, bindings: dict | None = None, qualname: str | None = None,
            inline: str = "always", cache: bool = False, constants: tuple = ()):  # fmt: skip
        """A compiled copy of ``fn`` with ``bindings``; only the top-level kernel is
        cached on disk (``cache=True``): its cached code holds its callees.  In the
        mode ``"never"`` nothing is inlined at Numba's level.  ``constants`` (sorted
        ``(name, value)`` pairs, :func:`law_constants`) are bound in ``fn`` and in
        every callee that reads one of them, down the call tree."""
        import numba

        with self.lock:
            mode = self.mode
            own = _constants_read(fn, constants)
            memo_key = (id(fn), mode, own)
            if bindings is None and memo_key in self.memo:
                return self.memo[memo_key]
            ns = dict(fn.__globals__)
            for callee in _plain_callees(fn):
                name = next(k for k in _global_names(fn.__code__) if ns.get(k) is callee)
                ns[name] = self.jit(callee, inline="never" if callee.__name__ in _NOT_INLINED
                                    else "always", constants=own)  # fmt: skip
            ns.update(own)
            for name, value in (bindings or {}).items():
                ns[name] = value
            if mode == "never":
                inline = "never"
            compiled = numba.njit(cache=cache, nogil=True, inline=inline, error_model="numpy",
                                  _nrt=False)(_copy(fn, ns, qualname))  # fmt: skip
            if bindings is None:
                self.memo[memo_key] = compiled
            return compiled


_COMPILER = _Compiler()
_WORKSPACES: dict[int, Any] = {}
# largest work buffer (floats) a compiled loop keeps on its stack; a plant with more
# coordinates uses the caller's buffer
_STACK_WORK_MAX = 4096


def _stack_workspace(size: int):
    """A Numba intrinsic ``workspace(work) -> buffer``: a C-contiguous float64 array of
    ``size`` zeros on the stack of the compiled loop (``work`` only gives the type).

    The loop's work values (state, measurement, reference, RK4 stages, ...) then live
    in memory the compiler can see entirely: with the sizes compile-time constants and
    the loops over coordinates unrolled, LLVM keeps them in registers, as a loop over
    scalars would.  Bound to ``_workspace`` of :mod:`omnirobot.sim.loop`.
    """
    with _COMPILER.lock:
        if size in _WORKSPACES:
            return _WORKSPACES[size]
        from llvmlite import ir
        from numba.core import cgutils, types
        from numba.extending import intrinsic
        from numba.np.arrayobj import make_array, populate_array

        arrty = types.Array(types.float64, 1, "C")

        def codegen(context, builder, signature, args):
            intp = context.get_value_type(types.intp)
            double = context.get_value_type(types.float64)
            # alloca in the entry block, zero-filled there (the loop calls this once)
            storage = cgutils.alloca_once(builder, ir.ArrayType(double, size))
            # zeros, as the Python path's buffer: a law that leaves an output entry
            # unwritten reads the same 0.0 on both paths
            cgutils.memset(builder, storage, ir.Constant(intp, 8 * size), 0)
            data = builder.gep(storage, [ir.Constant(intp, 0), ir.Constant(intp, 0)])
            ary = make_array(arrty)(context, builder)
            populate_array(ary, data=data, shape=[ir.Constant(intp, size)],
                           strides=[ir.Constant(intp, 8)], itemsize=ir.Constant(intp, 8),
                           meminfo=None)  # fmt: skip
            return ary._getvalue()

        def stack_workspace(typingctx, work):
            return arrty(work), codegen

        stack_workspace.__name__ = f"stack_workspace_{size}"
        fn = intrinsic(stack_workspace)
        _WORKSPACES[size] = fn
        return fn


_KERNELS: dict[tuple, Any] = {}
_KERNEL_LOCK = threading.Lock()
#: triples whose kernel failed to compile: key -> the compiler's message (one line)
_FAILED: dict[tuple, str] = {}


def _compile_error(exc: BaseException) -> str | None:
    """The one-line message of a Numba compile (or caching) error, else None."""
    try:
        from numba.core.errors import NumbaError
    except ImportError:  # pragma: no cover - numba missing: nothing compiles
        return None
    if isinstance(exc, NumbaError) or (
        isinstance(exc, RuntimeError) and "cannot cache function" in str(exc)
    ):
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        return " ".join(lines[:2])[:300] if lines else type(exc).__name__
    return None


#: the actuator of a true plant: its own (eq. (1)), a motor with algebraic currents
#: (``L = 0``), a motor with current states
ACTUATORS = ("own", "motor", "motor-L")


def actuator_of(plant) -> str:
    """Which of :data:`ACTUATORS` drives ``plant``."""
    motor = getattr(plant, "motor", None)
    if motor is None:
        return "own"
    return "motor-L" if motor.inductive else "motor"


def state_blocks(plant, sensing: str = "ideal") -> tuple[tuple[str, int, tuple[str, ...]], ...]:
    """The blocks of the true plant's extra first-order states, in their order in ``x``:
    ``(name, size, state names)``.  The actuator's first (a motor: its currents if
    ``L > 0``, then the energy drawn, docs/motors.md), then, with encoders
    (``sensing == "encoders"``), the wheel angles ``theta1..thetam`` (rad, zero at
    ``t_0``; docs/sensors.md §3).  Each block's rates come from its own function,
    composed by :func:`_rates_function`; the RK4 stages advance them all alike."""
    m = _inputs_of(plant)
    blocks = []
    motor = getattr(plant, "motor", None)
    if motor is not None:
        blocks.append(("motor", motor.n_states(m), tuple(motor.state_names(m))))
    if sensing == "encoders":
        blocks.append(("encoders", m, tuple(f"theta{j + 1}" for j in range(m))))
    return tuple(blocks)


def extra_states(plant, sensing: str = "ideal") -> int:
    """The true plant's extra first-order states: the sizes of its
    :func:`state_blocks` (currents, energy, wheel angles; 0 for eq. (1) alone)."""
    return sum(size for _, size, _ in state_blocks(plant, sensing))


def _key(pspec, cspec, nspec, actuator: str = "own", sensing: str = "ideal",
         m: int | None = None, constants: tuple = ()) -> tuple:  # fmt: skip
    return (pspec.name, cspec.name, nspec.name, cspec.uses_drift, actuator, sensing,
            int(pspec.m if m is None else m), tuple(constants), jit_inline())  # fmt: skip


def _rates_function(accel, wheel_speeds, actuator: str, bind, sensing: str = "ideal",
                    m: int = 3):  # fmt: skip
    """The plant's rates ``(q, dq, x, u, p, acc, xdot, tmp)`` for ``m`` inputs: the
    actuator's block, then, with encoders, the wheel angles' (:func:`state_blocks`).
    ``bind(fn, bindings=None)`` makes the callable that runs: a compiled copy
    (:func:`kernel_for`) or a plain copy with ``bindings`` (:func:`_python_bind`), so
    both paths compose the same functions the same way."""
    if actuator == "own":
        rates = bind(_loop.plain_rates, {"_accel": bind(accel)})
    else:
        bindings = {"_accel": bind(accel), "_wheel_speeds": bind(wheel_speeds), "_M": m,
                    "_INDUCTIVE": actuator == "motor-L"}  # fmt: skip
        rates = bind(_motor.motor_rates, bindings)
    if sensing != "encoders":
        return rates
    bindings = {"_base_rates": rates, "_wheel_speeds": bind(wheel_speeds), "_M": m,
                "_X0": _actuator_states(actuator, m),
                "_P0": 0 if actuator == "own" else _motor.MOTOR_P}  # fmt: skip
    return bind(_sensors.encoder_rates, bindings)


def _python_bind(fn, bindings=None):
    """The Python path's ``bind`` of :func:`_rates_function`: ``fn`` itself, or a copy
    of it whose module globals are overlaid with ``bindings``."""
    if bindings is None:
        return fn
    return _copy(fn, {**fn.__globals__, **bindings})


def _measure_function(sensing: str):
    """The sensors' sampling function of a kind of sensing (the ideal kernel never
    calls it; it is bound so that both branches of the loop's step 1 compile)."""
    return _sensors.measure_encoders if sensing == "encoders" else _sensors.measure_sampled


def _jit_disabled() -> bool:
    """Whether Numba runs everything as Python (``NUMBA_DISABLE_JIT=1``)."""
    import numba

    return bool(numba.config.DISABLE_JIT)


def kernel_for(pspec: registry.PlantSpec, cspec: registry.ControllerSpec,
               nspec: registry.PlantSpec, actuator: str = "own",
               sensing: str = "ideal", m: int | None = None,
               constants: tuple = ()):  # fmt: skip
    """The compiled loop of a (plant, controller, nominal model) triple, the plant's
    actuator (:data:`ACTUATORS`), the kind of sensing
    (:data:`~omnirobot.sim.sensors.SENSING`), the plant's number of inputs ``m``
    (default ``pspec.m``; a plant whose instances differ in their inputs, such as the
    wheel-table model, gets one kernel per ``m``) and the law's compile-time
    ``constants`` (:func:`law_constants` of the controller; ``()``: the module's own
    values), built on first use; compiled, or loaded from Numba's on-disk cache, on
    its first call."""
    key = _key(pspec, cspec, nspec, actuator, sensing, m, constants)
    m, constants, mode = key[-3], key[-2], key[-1]
    with _KERNEL_LOCK, _COMPILER.lock:
        kernel = _KERNELS.get(key)
        if kernel is not None:
            return kernel
        _COMPILER.mode = mode
        try:
            return _build_kernel(key, pspec, cspec, nspec, actuator, sensing, m, mode,
                                 constants)  # fmt: skip
        finally:
            _COMPILER.mode = "always"


def _build_kernel(key, pspec, cspec, nspec, actuator, sensing, m, mode, constants=()):
    """The body of :func:`kernel_for` (under its locks, with ``_COMPILER.mode`` set)."""
    roots = [_loop.run_loop, _loop.control_step, cspec.law, pspec.accel, nspec.drift,
             nspec.solve_input]  # fmt: skip
    if cspec.post is not None:
        roots.append(cspec.post)
    if actuator != "own":
        roots += [_motor.motor_rates, pspec.wheel_speeds]
    measure = _measure_function(sensing)
    roots.append(measure)
    if sensing == "encoders":
        roots += [_sensors.encoder_rates, pspec.wheel_speeds, nspec.from_wheel_speeds]
    functions = _tree(roots)
    tag = f"{pspec.name}_{cspec.name}_{nspec.name}_{int(cspec.uses_drift)}"
    if actuator != "own":
        tag = f"{tag}_{actuator}"
    if sensing != "ideal":
        tag = f"{tag}_{sensing}"
    if m != pspec.m:
        tag = f"{tag}_m{m}"
    # the law's constants pick the code: each set of values is its own kernel
    tag = f"{tag}{_constants_tag(constants)}"
    if mode != "always":
        tag = f"{tag}_inline_{mode}"
    tag = "".join(ch if ch.isalnum() else "_" for ch in tag)
    # this module's source too: the bindings and the stack workspace are made here
    tag = f"{tag}_{_source_hash(functions + [_stack_workspace])}"
    post = {} if cspec.post is None else {
        "_post": _COMPILER.jit(cspec.post, constants=constants), "_USES_POST": True}  # fmt: skip
    step = _COMPILER.jit(
        _loop.control_step,
        {"_law": _COMPILER.jit(cspec.law, constants=constants),
         "_drift": _COMPILER.jit(nspec.drift), "_solve": _COMPILER.jit(nspec.solve_input),
         "_USES_DRIFT": bool(cspec.uses_drift), **post},
        qualname=f"control_step_{tag}",
    )  # fmt: skip
    nx = _actuator_states(actuator, m)
    if sensing == "encoders":
        nx += m
    dims = {"_N": int(pspec.n), "_M": m, "_NX": nx}

    def jit(fn, bindings=None):
        if bindings is None:
            return _COMPILER.jit(fn)
        return _COMPILER.jit(fn, bindings, qualname=f"{fn.__name__}_{tag}")

    rates = _rates_function(pspec.accel, pspec.wheel_speeds, actuator, jit, sensing, m)
    sense = {**dims, "_X0": _actuator_states(actuator, m)}
    sense["track"] = jit(_sensors.track, sense)
    if sensing == "encoders":
        sense["_from_wheels"] = jit(nspec.from_wheel_speeds)
    measure = jit(measure, sense)
    accel = _COMPILER.jit(_loop.accel_with_disturbance, {"_rates": rates, **dims},
                          qualname=f"accel_with_disturbance_{tag}")  # fmt: skip
    rk4 = _COMPILER.jit(_loop.rk4_period, {"accel_with_disturbance": accel, **dims},
                        qualname=f"rk4_period_{tag}")  # fmt: skip
    saturate = _COMPILER.jit(_loop.saturate, dims, qualname=f"saturate_{tag}")
    size = _loop.work_size(int(pspec.n), m, nx)
    # with NUMBA_DISABLE_JIT (make mutate, docs/testing.md) the kernel runs as Python,
    # where an intrinsic cannot be called: the caller's buffer, as the Python path
    on_stack = size <= _STACK_WORK_MAX and not _jit_disabled()
    workspace = (_stack_workspace(size) if on_stack
                 else _COMPILER.jit(_loop.python_workspace))  # fmt: skip
    kernel = _COMPILER.jit(_loop.run_loop, {"_control": step, "rk4_period": rk4,
                                            "saturate": saturate, "_workspace": workspace,
                                            "_SENSING": sensing != "ideal",
                                            "_measure": measure, **dims},
                           qualname=f"run_loop_{tag}", inline="never", cache=True)  # fmt: skip
    _KERNELS[key] = kernel
    return kernel


def _compiled_code(plant, controller, sensing: str):
    """What a run of the compiled engine calls (:func:`prepare`): the kernel of
    :func:`kernel_for`, or for a plant that steps itself (``PlantSpec.stepper``) the
    compiled control step of :func:`_compiled_step`; ``sensing`` is the kind of sensing
    (:func:`~omnirobot.sim.sensors.sensing_kind`)."""
    pspec = _registered_plant(plant)
    cspec = _registered_controller(controller)
    nspec = _registered_plant(controller.model)
    constants = law_constants(controller)
    if pspec.stepper is not None:
        return _compiled_step(cspec, nspec, constants)
    return kernel_for(pspec, cspec, nspec, actuator_of(plant), sensing, _inputs_of(plant),
                      constants)  # fmt: skip


def _actuator_states(actuator: str, m: int) -> int:
    return {"own": 0, "motor": 1, "motor-L": m + 1}[actuator]


def _python_measure(sensing: str, n: int, m: int, x0: int, from_wheels=None):
    """The sensors' sampling function on the Python path (as in :func:`kernel_for`)."""
    ns = {**vars(_sensors), "_N": n, "_M": m, "_X0": x0, "_from_wheels": from_wheels}
    ns["track"] = _copy(_sensors.track, ns)
    return _copy(_measure_function(sensing), ns)


def _python_loop(rates, control, n: int, m: int, nx: int = 0, disturbance=None,
                 sensing: str = "ideal", measure=None):  # fmt: skip
    """``run_loop`` as plain Python with ``_rates``, ``_control``, the sensors
    (``sensing``, ``measure``) and the dimensions bound; a user-defined
    ``disturbance`` (not built in) is evaluated by calling it, ``d(t, k)``."""
    ns = {**vars(_loop), "_N": n, "_M": m, "_NX": nx}
    bound = {**ns, "_rates": rates}
    top = dict(ns)
    if disturbance is not None:

        def user_disturbance_at(tt, k, kind, par, rand, ridx, is_sum, out):
            out[:] = np.asarray(disturbance(tt, k), dtype=float)

        bound["disturbance_at"] = user_disturbance_at
        top["has_disturbance"] = lambda kind: True
    accel_d = _copy(_loop.accel_with_disturbance, bound)
    rk4 = _copy(_loop.rk4_period, {**ns, "accel_with_disturbance": accel_d})
    top["saturate"] = _copy(_loop.saturate, ns)
    return _copy(_loop.run_loop, {**top, "_control": control, "rk4_period": rk4,
                                  "_SENSING": sensing != "ideal", "_measure": measure})  # fmt: skip


def _physics_loop(period, control, n: int, m: int, nx: int, sensing: str, measure):
    """``run_loop`` as plain Python for a plant that steps itself: its step 5
    (``rk4_period``) bound to ``period`` (``PlantSpec.stepper``, docs/mujoco.md §3), the
    control step ``control`` (compiled or not), the sensors and the dimensions bound."""
    ns = {**vars(_loop), "_N": n, "_M": m, "_NX": nx}
    return _copy(_loop.run_loop, {**ns, "_control": control, "rk4_period": period,
                                  "saturate": _copy(_loop.saturate, ns),
                                  "_SENSING": sensing != "ideal", "_measure": measure})  # fmt: skip


_STEPS: dict[tuple, Any] = {}


def _compiled_step(cspec: registry.ControllerSpec, nspec: registry.PlantSpec,
                   constants: tuple = ()):  # fmt: skip
    """The compiled control step of a (controller, nominal model) pair and the law's
    ``constants``, called from a Python loop (a plant that steps itself): the same
    bindings as in :func:`kernel_for`, so the same arithmetic as the Python step, bit
    for bit."""
    key = (cspec.name, nspec.name, cspec.uses_drift, tuple(constants), jit_inline())
    with _KERNEL_LOCK, _COMPILER.lock:
        step = _STEPS.get(key)
        if step is not None:
            return step
        roots = [_loop.control_step, cspec.law, nspec.drift, nspec.solve_input]
        if cspec.post is not None:
            roots.append(cspec.post)
        tag = "".join(ch if ch.isalnum() else "_" for ch in f"{cspec.name}_{nspec.name}")
        tag = f"{tag}_{int(cspec.uses_drift)}{_constants_tag(constants)}"
        tag = f"{tag}_{_source_hash(_tree(roots))}"
        post = {} if cspec.post is None else {
            "_post": _COMPILER.jit(cspec.post, constants=constants),
            "_USES_POST": True}  # fmt: skip
        step = _COMPILER.jit(
            _loop.control_step,
            {"_law": _COMPILER.jit(cspec.law, constants=constants),
             "_drift": _COMPILER.jit(nspec.drift), "_solve": _COMPILER.jit(nspec.solve_input),
             "_USES_DRIFT": bool(cspec.uses_drift), **post},
            qualname=f"control_step_alone_{tag}", inline="never", cache=True,
        )  # fmt: skip
        _STEPS[key] = step
        return step


def _python_step(law, drift, solve, uses_drift: bool, post=None, constants: tuple = ()):
    law = _python_constants(law, constants)
    hook = {} if post is None else {"_post": _python_constants(post, constants),
                                    "_USES_POST": True}  # fmt: skip
    return _copy(_loop.control_step, {**vars(_loop), "_law": law, "_drift": drift,
                                      "_solve": solve, "_USES_DRIFT": uses_drift,
                                      **hook})  # fmt: skip


# adapters of user-defined objects (Python path only)


def _object_accel(plant):
    def accel(q, dq, u, p, out):
        out[:] = plant.dynamics(q, dq, u)

    return accel


def _object_drift(model):
    def drift(q, dq, p, out):
        out[:] = model.drift(q, dq)

    return drift


def _object_solve(model):
    def solve(q, a, p, u):
        u[:] = model.solve_input(q, a)

    return solve


def _object_control(controller):
    def control(t, q, dq, r, dr, ddr, z, nom, lp, lw, fn, a, s, zdot, uc):
        u_, s_, zdot_ = controller.compute(t, q.copy(), dq.copy(), r.copy(), dr.copy(),
                                           ddr.copy(), z.copy())  # fmt: skip
        uc[:] = u_
        s[:] = s_
        if zdot.shape[0]:
            zdot[:] = zdot_

    return control


def _nominal_functions(model):
    nspec = _registered_plant(model)
    if nspec is not None:
        return nspec.drift, nspec.solve_input, model.packed()
    return _object_drift(model), _object_solve(model), np.zeros(1)


def _python_controller_step(controller):
    """The control step of a controller on the Python path: ``(step, lp, lw, nom)``."""
    cspec = _registered_controller(controller)
    if cspec is None or _instance_overrides(controller):
        return _object_control(controller), (np.zeros(1),), (np.zeros(1),), np.zeros(1)
    drift, solve, nom = _nominal_functions(controller.model)
    step = _python_step(cspec.law, drift, solve, bool(cspec.uses_drift), cspec.post,
                        law_constants(controller))  # fmt: skip
    return step, controller.law_params(), controller.law_work(), nom


def python_control_step(controller, t, q, dq, r, dr, ddr, z):
    """``(u, s, zdot)`` of a registered controller: the loop's control step, in Python
    (what :meth:`omnirobot.control.base.Controller.compute` returns)."""
    cspec = _registered_controller(controller) or type(controller).spec
    model = controller.model
    drift, solve, nom = _nominal_functions(model)
    step = _python_step(cspec.law, drift, solve, bool(cspec.uses_drift), cspec.post,
                        law_constants(controller))  # fmt: skip
    n = int(model.n)
    m = _inputs_of(model)
    z = np.asarray(z, dtype=float)
    fn, a, s = np.zeros(n), np.zeros(n), np.zeros(n)
    zdot, uc = np.zeros(z.shape[0]), np.zeros(m)
    arrays = [np.array(v, dtype=float) for v in (q, dq, r, dr, ddr)]
    step(t, *arrays, z.copy(), nom, controller.law_params(), controller.law_work(), fn, a, s,
         zdot, uc)  # fmt: skip
    return uc, s, zdot


# --------------------------------------------------------------------------------------
# prepare, execute, assemble
# --------------------------------------------------------------------------------------


@dataclass
class Prepared:
    """Everything a run needs: what the loop reads and what the result records."""

    plant: Any
    controller: Any
    reference: Any
    n_periods: int
    t: np.ndarray  # the times of the result (read-only views in a batch)
    ref: ReferenceSample
    noise_samples: np.ndarray | None  # None: no noise and never drawn
    noise: MeasurementNoise
    q0: np.ndarray
    qd0: np.ndarray
    seed: Any
    duration: float
    dt: float
    substeps: int
    limit: float
    n: int
    m: int
    nz: int
    nx: int  # extra plant states (motor currents, energy, wheel angles)
    compiled: bool
    args: tuple  # arguments of run_loop before the outputs
    kernel: Any  # the loop to call
    sensors: _sensors.Sensors | None = None
    sensing: _sensors.SensingPlan | None = None
    physics: Any = None  # the session of a plant that steps itself (PlantSpec.stepper)


def _inputs_of(plant) -> int:
    """The plant's number of inputs (``n_inputs``; ``n`` for a square plant)."""
    n = int(plant.n)
    m = getattr(plant, "n_inputs", None)
    m = n if m is None else m
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < n:
        raise ValueError(
            f"plant.n_inputs: must be an integer >= n = {n} (inputs of "
            f"{type(plant).__name__}), got {m!r}"
        )
    return int(m)


def _plant_arrays(plant):
    """``(pset, change_t)``: the parameter vectors of the initial parameters and after
    each change, and the change times.  With a motor each vector is the motor's part,
    then the plant's vector of its torque-input parameters (docs/motors.md)."""
    if isinstance(plant, Plant):
        motor = getattr(plant, "motor", None)
        params = [plant.params] + [ch.params for ch in plant.changes]
        if motor is None:
            sets = [plant.pack(p) for p in params]
        else:
            sets = [np.concatenate([motor.vector(), plant.pack(motor.torque_params(p))])
                    for p in params]  # fmt: skip
        pset = np.ascontiguousarray(np.stack([np.asarray(s, float) for s in sets]))
    else:
        if getattr(plant, "changes", ()):
            raise ValueError(
                f"plant.changes: parameter changes need a registered plant, not "
                f"{type(plant).__name__}"
            )
        pset = np.zeros((1, 1))
    change_t = np.array([ch.t for ch in getattr(plant, "changes", ())], dtype=np.float64)
    return pset, change_t


def _needs_rng_after_noise(d) -> bool:
    if type(d) is _dist.RandomDisturbance:
        return True
    if type(d) is _dist.SumDisturbance:
        return any(_needs_rng_after_noise(p) for p in d.parts)
    return not _dist.is_builtin(d)  # a user disturbance may draw from the generator


def _realise(d, rng, n_periods: int, dt: float, n: int):
    """``d.realise(...)`` for ``n`` coordinates (a user disturbance may not take ``n``)."""
    try:
        return d.realise(rng, n_periods, dt, n)
    except TypeError:
        return d.realise(rng, n_periods, dt)


def _reference_arrays(ref, rows: int, n: int, copy: bool):
    out = []
    for name in ("q", "qd", "qdd"):
        arr = np.asarray(getattr(ref, name), dtype=np.float64)
        if arr.shape != (rows, n):
            raise ValueError(
                f"reference.evaluate(t).{name}: need shape ({rows}, {n}), got {arr.shape}"
            )
        out.append(np.array(arr, order="C") if copy else np.ascontiguousarray(arr))
    return out


def prepare(
    plant,
    controller,
    reference,
    duration: float = 10.0,
    dt: float = 1e-3,
    substeps: int = 1,
    noise: MeasurementNoise | None = None,
    seed: int | None = 0,
    q0=None,
    qd0=None,
    divergence_limit: float = 1e6,
    engine: str = "auto",
    ref_cache: dict | None = None,
    sensors: _sensors.Sensors | None = None,
) -> Prepared:
    """Validate a run and make its arrays (the module docstring); ``engine`` and
    ``sensors`` as in :func:`omnirobot.simulate`.  ``ref_cache`` (a dict kept by a
    batch) shares the reference arrays of runs with the same reference (the same
    parameters, :func:`_reference_key`), period count and period."""
    if engine not in ENGINES:
        raise ValueError(f"engine: must be 'auto', 'compiled' or 'python', got {engine!r}")
    compiled = False
    if engine != "python":
        reason = unsupported_reason(plant, controller, sensors)
        if reason is None:
            compiled = True
        elif engine == "compiled":
            raise ValueError(f"engine='compiled' cannot run this simulation: {reason}")
    n_periods = check_timing(duration, dt, substeps)
    noise = noise if noise is not None else MeasurementNoise()
    n = int(plant.n)
    m = _inputs_of(plant)
    model = getattr(controller, "model", None)
    if model is not None and _registered_controller(controller) is not None:
        m_nom = _inputs_of(model)
        if m_nom != m:
            raise ValueError(
                f"controller.model: the nominal model has {m_nom} inputs, the plant {m} (the "
                "controller's model must be of the same platform as the true plant)"
            )
    try:
        nz = int(np.size(controller.initial_state()))
    except Exception:  # noqa: BLE001 - a user's controller: its states are checked later
        nz = 0
    check_memory(n_periods, n, m, nz, extra_states(plant, _sensors.sensing_kind(sensors)))
    q0 = check_vector("simulation.q0", q0, n)
    qd0 = check_vector("simulation.qd0", qd0, n)
    scales = noise.scales(n)
    sensing = _sensors.plan(sensors, plant, getattr(controller, "model", None), float(dt), n, m)
    tscales = sensing.tracker_scales
    tracker_draws = tscales is not None and bool(np.any(tscales != 0.0))
    base_disturbance = getattr(plant, "disturbance", _dist.NoDisturbance())
    tnoise = np.zeros((1, n))
    if np.any(scales != 0.0) or _needs_rng_after_noise(base_disturbance) or tracker_draws:
        # the draws in a fixed order, each made whatever the levels of the later ones:
        # the state noise, the random disturbance, the tracker's noise (docs/sensors.md)
        rng = np.random.default_rng(seed)
        # scaled in place: the same products, without a second (rows, 2n) array
        noise_samples = rng.standard_normal((n_periods + 1, 2 * n))
        noise_samples *= scales
        disturbance = _realise(base_disturbance, rng, n_periods, dt, n)
        use_noise = 1
        if tracker_draws:
            tnoise = rng.standard_normal((n_periods + 1, n))
            tnoise *= tscales
    else:
        # zero noise and no random disturbance: the draws would be (signed) zeros and
        # nothing else uses the generator, so skip them (same values)
        noise_samples = None
        disturbance = base_disturbance
        use_noise = 0

    key = (_reference_key(reference), n_periods, float(dt), n)
    cached = ref_cache.get(key) if ref_cache is not None else None
    if cached is not None:
        # shared within a batch: the loop reads private copies, results get
        # read-only views of them
        _, t_k, (rq, rqd, rqdd), t_out, ref = cached
    else:
        t_k = np.arange(n_periods + 1) * dt
        ref = reference.evaluate(t_k)
        rq, rqd, rqdd = _reference_arrays(ref, n_periods + 1, n, copy=ref_cache is not None)
        t_out = t_k
        if t_k.dtype != np.float64:
            t_k = t_k.astype(np.float64)
        if ref_cache is not None:
            views = [a.view() for a in (t_out, rq, rqd, rqdd)]
            for a in views:
                a.flags.writeable = False
            t_out, ref = views[0], ReferenceSample(*views[1:])
            # the entry keeps the reference alive, so its id() is not reused
            ref_cache[key] = (reference, t_k, (rq, rqd, rqdd), t_out, ref)

    z = np.ascontiguousarray(np.asarray(controller.initial_state(), dtype=float).copy())
    pset, change_t = _plant_arrays(plant)
    u_max = getattr(plant, "u_max", None)
    has_umax = 0 if u_max is None else 1
    if _dist.is_builtin(disturbance):
        dkind, dpar, drand, dridx, dsum = _dist.encode(disturbance, n)
        accel_disturbance = None
    else:  # a user disturbance: evaluated by calling it (Python path only)
        dkind, dpar, drand, dridx, dsum = _dist.encode(_dist.NoDisturbance(), n)
        accel_disturbance = disturbance
    noise_arr = noise_samples if noise_samples is not None else np.zeros((1, 2 * n))
    x0 = np.concatenate([q0, qd0])
    actuator = actuator_of(plant)
    kind = sensing.kind
    nx = extra_states(plant, kind)
    own_spec = _registered_plant(plant)
    steps_itself = own_spec is not None and own_spec.stepper is not None
    if actuator != "own" and not steps_itself:  # (a stepper integrates its own currents)
        plant.motor.check_step(float(dt), int(substeps))
    xe0 = np.zeros(nx)

    physics = None
    if steps_itself:
        # a plant that steps itself (MuJoCo, docs/mujoco.md §3): the loop in Python with
        # its step 5 bound to the session's period; the control step compiled or not
        plant.check_step(float(dt), int(substeps))
        physics = own_spec.stepper(plant, q0, qd0, float(dt), n_periods + 1, kind,
                                   _actuator_states(actuator, m))  # fmt: skip
        if compiled:
            step = _compiled_code(plant, controller, kind)
            lp, lw, nom = controller.law_params(), controller.law_work(), controller.model.packed()
        else:
            step, lp, lw, nom = _python_controller_step(controller)
        from_wheels = None
        if kind == "encoders":
            from_wheels = controller.model.spec.from_wheel_speeds
            nom = controller.model.packed()
        measure = _python_measure(kind, n, m, _actuator_states(actuator, m), from_wheels)
        kernel = _physics_loop(physics.period, step, n, m, nx, kind, measure)
    elif compiled:
        kernel = _compiled_code(plant, controller, kind)
        lp, lw, nom = controller.law_params(), controller.law_work(), controller.model.packed()
    else:
        step, lp, lw, nom = _python_controller_step(controller)
        pspec = _registered_plant(plant)
        accel = pspec.accel if pspec is not None else _object_accel(plant)
        # (encoders need the spec's wheel_speeds: a subclass of a registered plant has it)
        own = pspec if pspec is not None else getattr(plant, "spec", None)
        wheels = own.wheel_speeds if isinstance(own, registry.PlantSpec) else None
        rates = _rates_function(accel, wheels, actuator, _python_bind, kind, m)
        from_wheels = None
        if kind == "encoders":
            # odometry uses the nominal model's kinematics, also for a controller that
            # is not registered (whose step does not read nom)
            from_wheels = controller.model.spec.from_wheel_speeds
            nom = controller.model.packed()
        measure = _python_measure(kind, n, m, _actuator_states(actuator, m), from_wheels)
        kernel = _python_loop(rates, step, n, m, nx, accel_disturbance, kind, measure)
    args = (
        t_k, rq, rqd, rqdd, noise_arr, use_noise, float(dt), int(substeps),
        float(divergence_limit), pset, change_t, 0.0 if u_max is None else float(u_max),
        has_umax, dkind, dpar, drand, dridx, dsum, nom, lp, lw, x0, xe0, z,
        sensing.si, sensing.sf, tnoise,
    )  # fmt: skip
    return Prepared(
        plant, controller, reference, n_periods, t_out, ref, noise_samples, noise, q0, qd0,
        seed, float(duration), float(dt), int(substeps), float(divergence_limit), n, m,
        z.size, nx, compiled, args, kernel, sensors, sensing, physics,
    )  # fmt: skip


def _reference_key(reference):
    """What identifies a reference's arrays in a batch's ``ref_cache``: for the built-in
    references (exactly those classes) their parameters, ``describe()``, which determine
    ``evaluate`` completely, so that the runs of a study, each with its own reference
    object built from its configuration, evaluate each reference once per batch;
    anything else by identity."""
    if type(reference) in (CurveReference, StepReference, SplineReference):
        return (type(reference).__name__, repr(reference.describe()))
    return ("id", id(reference))


def execute(prep: Prepared):
    """Run the loop; returns the output arrays ``(Q, QD, U, UC, S, Z, X, QM, QDM, SR)``.

    Raises :class:`~omnirobot.sim.result.SimulationDiverged` naming the time and the cause.
    """
    rows = prep.n_periods + 1
    n, m, nz = prep.n, prep.m, prep.nz
    Q = np.empty((rows, n))
    QD = np.empty((rows, n))
    U = np.empty((rows, m))
    UC = np.empty((rows, m))
    S = np.empty((rows, n))
    Z = np.empty((rows, nz))
    X = np.empty((rows, prep.nx))
    QM = np.empty((rows, n))
    QDM = np.empty((rows, n))
    kind = prep.sensing.kind if prep.sensing is not None else "ideal"
    # the sensors' samples and the encoders' record (not touched by the ideal loop)
    SM = np.zeros((rows if kind != "ideal" else 1, 2 * n))
    SR = np.zeros((rows, 2 * m) if kind == "encoders" else (1, 0))
    fail = np.empty(2 * n + m)
    work = np.zeros(_loop.work_size(n, m, prep.nx))  # (a compiled loop uses its stack)
    zdot = np.zeros(nz)
    sw = np.zeros(_sensors.work_size(n, m))
    args = list(prep.args)
    args[23] = args[23].copy()  # z: updated in place
    # a value that overflows or turns NaN inside the loop is a divergence, which the loop
    # detects and reports (docs/simulation.md §3): no NumPy warning on the Python path
    # either (a compiled loop gives none)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        status, k = prep.kernel(*args, Q, QD, U, UC, S, Z, X, QM, QDM, SM, SR, fail, work,
                                zdot, sw)  # fmt: skip
    if status != 0:
        labels = list(prep.plant.coordinate_names) + [
            f"{c}dot" for c in prep.plant.coordinate_names
        ]
        msg = divergence_message(float(prep.t[k + 1]), fail[: 2 * n], fail[2 * n :], prep.limit,
                                 labels)  # fmt: skip
        failure = getattr(prep.physics, "failure", None)
        if failure:  # a plant that steps itself says why (docs/mujoco.md §3)
            msg = f"{msg} ({failure})"
        raise SimulationDiverged(msg)
    return Q, QD, U, UC, S, Z, X, QM, QDM, SR


def assemble(prep: Prepared, outputs, config: dict | None = None) -> SimulationResult:
    """The :class:`~omnirobot.sim.result.SimulationResult` of a run."""
    Q, QD, U, UC, S, Z, X, QM, QDM, SR = outputs
    plant, controller = prep.plant, prep.controller
    record = run_record(
        plant, controller, prep.reference, prep.seed, prep.duration, prep.dt, prep.substeps,
        prep.n_periods, prep.q0, prep.qd0, prep.noise, config, prep.sensors,
    )  # fmt: skip
    kind = prep.sensing.kind if prep.sensing is not None else "ideal"
    counts = speeds = None
    if kind == "encoders":
        counts, speeds = SR[:, : prep.m].copy(), SR[:, prep.m :].copy()
    names = tuple(getattr(plant, "coordinate_names", ("x", "y", "phi")))
    if hasattr(plant, "input_labels"):
        inputs = tuple(plant.input_labels)
    else:
        inputs = tuple(f"u{j + 1}" for j in range(prep.m))
    ref = prep.ref
    # the wheel speeds of the true state (docs/metrics.md §7), also the speeds of the
    # resistive currents of a motor with L = 0
    if prep.physics is not None:  # a physics engine's own wheel joints (docs/mujoco.md §3)
        wheel_speed = prep.physics.wheel_speed
    else:
        wheel_speed = wheel_speeds_of(plant, prep.t, Q, QD, prep.dt)
    return SimulationResult(
        t=prep.t,
        q=Q,
        qd=QD,
        q_meas=QM,
        qd_meas=QDM,
        q_ref=ref.q,
        qd_ref=ref.qd,
        qdd_ref=ref.qdd,
        u=U,
        u_cmd=UC,
        s=S,
        z=Z,
        state_labels=controller.state_labels(),
        has_surface=getattr(controller, "has_surface", True),
        config=record,
        coordinate_names=names,
        input_names=inputs,
        x=X,
        x_names=_state_names(plant, kind),
        currents=_currents(plant, Q, QD, U, X, prep.m, wheel_speed),
        encoder_counts=counts,
        wheel_speed_meas=speeds,
        wheel_speed=wheel_speed,
        reference_amplitude=_reference_amplitude(prep.reference, Q.shape[1]),
    )


def _reference_amplitude(reference, n: int) -> np.ndarray | None:
    """The reference's own amplitude per coordinate (``Reference.amplitudes``), or
    ``None`` for a reference that does not give one for ``n`` coordinates."""
    get = getattr(reference, "amplitudes", None)
    amp = None if get is None else get()
    if amp is None:
        return None
    amp = np.asarray(amp, dtype=float).reshape(-1)
    return amp if amp.size == n else None


def _state_names(plant, sensing: str = "ideal") -> tuple[str, ...]:
    return tuple(name for _, _, names in state_blocks(plant, sensing) for name in names)


def _currents(plant, Q, QD, U, X, m: int, wheel_speed=None):
    """Armature currents at every ``t_k`` (the states if ``L > 0``, else the resistive
    currents of the applied voltages at the true wheel speeds, ``wheel_speed`` if
    given); ``None`` without a motor."""
    motor = getattr(plant, "motor", None)
    if motor is None:
        return None
    if motor.inductive:
        return X[:, :m].copy()
    return motor.currents(U, plant.wheel_speeds(Q, QD) if wheel_speed is None else wheel_speed)


def run(plant, controller, reference, duration=10.0, dt=1e-3, substeps=1, noise=None, seed=0,
        q0=None, qd0=None, divergence_limit=1e6, config=None, engine="auto",
        ref_cache=None, sensors=None) -> SimulationResult:  # fmt: skip
    """Prepare, execute and assemble one run (what :func:`omnirobot.simulate` does).

    A registered law or plant that Numba cannot compile (e.g. it calls a Python object)
    is reported once and recorded: with ``engine="auto"`` the run, and every later run
    of the same triple, takes the Python path (a ``RuntimeWarning`` says why); with
    ``engine="compiled"`` it is a ``ValueError`` naming the triple and the error.
    """
    args = (plant, controller, reference, duration, dt, substeps, noise, seed, q0, qd0,
            divergence_limit)  # fmt: skip
    try:
        prep = prepare(*args, engine, ref_cache, sensors)
        outputs = execute(prep)
    except Exception as exc:
        message = _compile_error(exc)
        if message is None:
            raise
        key = _key(_registered_plant(plant), _registered_controller(controller),
                   _registered_plant(controller.model), actuator_of(plant),
                   _sensors.sensing_kind(sensors), _inputs_of(plant),
                   law_constants(controller))  # fmt: skip
        _FAILED[key] = message
        names = f"({key[0]}, {key[1]}, {key[2]})"
        if engine == "compiled":
            raise ValueError(
                f"engine='compiled' cannot compile the kernel of {names}: {message}"
            ) from None
        warnings.warn(f"the kernel of {names} failed to compile ({message}); running it on "
                      "the Python path", RuntimeWarning, stacklevel=2)  # fmt: skip
        prep = prepare(*args, "python", ref_cache, sensors)
        outputs = execute(prep)
    return assemble(prep, outputs, config)


def compile_engine(warm: bool = False) -> list:
    """Build the kernels of every registered controller on the omni robot with an omni
    nominal model; with ``warm=True`` also call each once (compile now, or load from
    the on-disk cache), so that the first real run does not pay it.  Returns them."""
    from omnirobot.plant.omni import OmniRobot
    from omnirobot.plant.references import CurveReference

    kernels = []
    omni = registry.plant_spec("omni")
    for cspec in registry.controllers().values():
        try:
            ctrl = cspec.cls(OmniRobot())
        except Exception:  # noqa: BLE001 - a plug-in without defaults: build it when used
            ctrl = None
        # the default controller's constants: the kernel its runs use
        kernels.append(kernel_for(omni, cspec, omni, constants=law_constants(ctrl)
                                  if ctrl is not None else ()))  # fmt: skip
        if warm and ctrl is not None:
            run(OmniRobot(), ctrl, CurveReference(), duration=1e-3, dt=1e-3, engine="compiled")
    return kernels


def kernel_key(plant, controller, sensors=None) -> tuple | None:
    """What picks the compiled kernel of a run (:func:`kernel_for`): runs with equal
    keys share one kernel; ``None`` for a run the compiled engine does not run."""
    if unsupported_reason(plant, controller, sensors) is not None:
        return None
    return _key(_registered_plant(plant), _registered_controller(controller),
                _registered_plant(controller.model), actuator_of(plant),
                _sensors.sensing_kind(sensors), _inputs_of(plant),
                law_constants(controller))  # fmt: skip


def kernel_cached(plant, controller, sensors=None) -> bool:
    """Whether the compiled kernel of this run (:func:`kernel_key`) is in Numba's
    on-disk cache for its current source, so that its first call loads it instead of
    compiling it.  False for a run the compiled engine does not run, and when it cannot
    be told (Numba's cache index is read through its private API, which may change)."""
    if unsupported_reason(plant, controller, sensors) is not None:
        return False
    try:
        compiled = _compiled_code(plant, controller, _sensors.sensing_kind(sensors))
        # an empty index: no file, another Numba, or another source stamp
        return bool(compiled._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - unknown: as if not cached
        return False


def ensure_compiled(pairs) -> None:
    """Call the kernels of ``(plant, controller)`` pairs, or ``(plant, controller,
    sensors)`` triples, once (compile or load them from the cache) before threads or
    forked workers start."""
    seen = set()
    for plant, controller, *rest in pairs:
        sensors = rest[0] if rest else None
        key = kernel_key(plant, controller, sensors)
        if key is None or key in seen:
            continue
        kind = _sensors.sensing_kind(sensors)
        seen.add(key)
        from omnirobot.plant.references import StepReference

        zeros = np.zeros(int(plant.n))
        ref = StepReference(target=zeros, start=zeros)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # reported when the run runs
            # the kind of sensing picks the kernel: the probe's sensors are of the same
            # kind, and valid at any period
            encoder = _sensors.Encoder(counts=1)
            probe = {"ideal": None, "sampled": _sensors.Sensors(delay=1),
                     "encoders": _sensors.Sensors(encoder=encoder)}[kind]  # fmt: skip
            # the period does not pick the kernel: a probe whose own timing is refused
            # (a motor whose L/R needs more than 1 RK4 substep at 1 ms) runs one
            # 1 us period instead; a plant refused at both is reported by its run
            for dt in (1e-3, 1e-6):
                try:
                    run(plant, controller, ref, duration=dt, dt=dt, engine="auto",
                        sensors=probe)  # fmt: skip
                    break
                except ValueError:
                    continue


def simulate_compiled(
    plant,
    controller,
    reference,
    duration=10.0,
    dt=1e-3,
    substeps=1,
    noise=None,
    seed=0,
    q0=None,
    qd0=None,
    divergence_limit=1e6,
    config=None,
    fallback: bool = False,
    sensors=None,
) -> SimulationResult:
    """:func:`omnirobot.simulate` on the compiled engine (same arguments, same result);
    ``ValueError`` if the pair is not supported (:func:`unsupported_reason`) or its
    kernel does not compile, unless ``fallback`` (what ``engine="auto"`` does): then a
    kernel that does not compile runs on the Python path with a ``RuntimeWarning``."""
    return run(plant, controller, reference, duration, dt, substeps, noise, seed, q0, qd0,
               divergence_limit, config, "auto" if fallback else "compiled",
               sensors=sensors)  # fmt: skip
