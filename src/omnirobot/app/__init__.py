"""The web app of ``omnirobot serve`` (docs/app.md).

* :mod:`omnirobot.app.form` -- the page's fields as dotted keys of a run configuration,
  read from the registry and the configuration schema; their values into a validated
  :class:`~omnirobot.experiments.config.RunConfig` (no web framework involved);
* :mod:`omnirobot.app.runner` -- worker processes that run configurations, so that a
  long run can be cancelled (no web framework involved);
* :mod:`omnirobot.app.views` -- what the page draws, from a run: decimated curves, the
  robot's outlines, the metrics table (no web framework involved);
* :mod:`omnirobot.app.studies` -- the files of a study folder (no web framework);
* :mod:`omnirobot.app.page` -- the Panel page (needs the ``app`` extra);
* :mod:`omnirobot.app.server` -- :func:`~omnirobot.app.server.serve`, the server.

Only ``page`` and ``server`` import Panel and Bokeh (``pip install 'omnirobot[app]'``).
"""
