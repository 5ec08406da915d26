"""``simulate``: one closed-loop run (the sampled-data loop of docs/conventions.md §3,
:mod:`omnirobot.sim.loop`), on the compiled engine when it can and on the readable
Python path otherwise; both give the same result, to the bit.

Randomness: one ``numpy.random.Generator(seed)``; the measurement noise of all rows is
drawn first (``standard_normal((N + 1, 2 n))``, scaled per channel), then the samples
of random disturbances.  Two controllers run with the same seed therefore see the
same noise.
"""

from __future__ import annotations

from omnirobot.sim import engine as _engine
from omnirobot.sim.result import MeasurementNoise, SimulationResult
from omnirobot.sim.sensors import Sensors

__all__ = ["simulate"]


def simulate(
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
    config: dict | None = None,
    engine: str = "auto",
    sensors: Sensors | None = None,
) -> SimulationResult:
    """Simulate the sampled-data closed loop of docs/conventions.md §3.

    Parameters
    ----------
    plant : plant
        The *true* plant (e.g. :class:`~omnirobot.plant.omni.OmniRobot`, or any object
        with the :class:`~omnirobot.plant.base.SecondOrderPlant` interface).
    controller : Controller
        The controller, with its own nominal model.
    reference : Reference
        The reference trajectory.
    duration : float
        Run length ``T`` (s), a whole number ``N = T / dt`` of periods (up to 1e-9
        relative; ``ValueError`` naming ``simulation.duration`` otherwise).
    dt : float
        Controller period ``Ts`` (s).
    substeps : int
        RK4 steps per control period.
    noise : MeasurementNoise, optional
        Measurement noise (default: none).
    seed : int, optional
        Seed of the run's ``numpy.random.Generator``.
    q0, qd0 : (n,) arrays, optional
        Initial pose and velocity (default: at rest at the origin).
    divergence_limit : float
        A state entry whose magnitude exceeds this stops the run.
    config : dict, optional
        Extra description recorded in ``result.config`` (e.g. the resolved
        configuration file).
    engine : {"auto", "compiled", "python"}
        ``"auto"`` runs the compiled engine (:mod:`omnirobot.sim.engine`) whenever it
        supports the plant and controller (registered ones) and the readable Python
        path otherwise (user-defined plants and controllers); both give the same
        result.  ``"compiled"`` insists (``ValueError`` if unsupported); ``"python"``
        forces the Python path.
    sensors : Sensors, optional
        How the controller measures (docs/sensors.md): wheel encoders and odometry, an
        external tracker, the measurement and computation delays.  Default: none of
        them, the paper's loop (the state plus ``noise`` at ``t_k``, used at once).

    Raises
    ------
    SimulationDiverged
        If the state becomes non-finite or exceeds ``divergence_limit``.
    """
    if engine not in _engine.ENGINES:
        raise ValueError(f"engine: must be 'auto', 'compiled' or 'python', got {engine!r}")
    if engine != "python" and _engine.unsupported_reason(plant, controller, sensors) is None:
        return _engine.simulate_compiled(
            plant, controller, reference, duration, dt, substeps, noise, seed, q0, qd0,
            divergence_limit, config, engine == "auto", sensors,
        )  # fmt: skip
    return _engine.run(plant, controller, reference, duration, dt, substeps, noise, seed, q0,
                       qd0, divergence_limit, config, engine, sensors=sensors)  # fmt: skip
