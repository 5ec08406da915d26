"""An example omnirobot plug-in: ``smc-exponential`` (controller), ``hovercraft`` and
``pendulum`` (plants), registered through entry points (see pyproject.toml)."""
