"""Result files of a run, written atomically.

A run folder holds:

the time series, in one or more formats (``fmt``), one row per kept sample (every
``every``-th sample of the run, ``t_0`` first; 1: all), the columns of
:meth:`SimulationResult.columns` (``t, x, y, phi, x_ref, y_ref, phi_ref, u1, u2, u3``
first):

    ``timeseries.csv``
        text, values written with ``%.10g`` (10 significant digits);
    ``timeseries.parquet``
        Parquet (zstd), ``t`` as float64 (exact), every other column as float32: each
        value rounded to the nearest float32, a relative error of at most
        ``2**-24`` (about 6e-8: 7 significant digits; :data:`PARQUET_REL_ERROR`), and
        values beyond float32's range become inf (docs/simulation.md §6);
    ``timeseries.npz``
        NumPy's ``.npz``, float64: the values exactly;

``metrics.json``
    :meth:`SimulationResult.metrics`: per-axis tables ``"x"``, ``"y"``, ``"phi"``
    (``POT``, ``e_ss``, ``t_ss``, ``rmse``, ...), ``"control"`` and ``"physical"`` (peak
    and RMS voltage, current, speeds, time saturated, energy and the checks against the
    limit and the supply, SI units, docs/metrics.md §7);
``config.json``
    ``result.config``: the fully resolved configuration, the seed and the package
    version.

Every file is written to a temporary file in the same folder and then moved into
place with :func:`os.replace`, so a killed run never leaves a half-written file.
``config.json`` is written last.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "FORMATS",
    "RunFiles",
    "atomic_write",
    "json_default",
    "nan_to_none",
    "read_run",
    "write_json",
    "write_run",
]

#: time-series formats ``write_run`` can write
FORMATS = ("csv", "npz", "parquet")
CSV_FORMAT = "%.10g"
#: the largest relative error of a value of ``timeseries.parquet`` (float32, rounded to
#: nearest: half an ulp of the 24-bit significand) for values in float32's normal range
PARQUET_REL_ERROR = 2.0**-24
#: the file names of the formats, in the order :func:`read_run` prefers them
TIMESERIES_FILES = {"npz": "timeseries.npz", "parquet": "timeseries.parquet",
                    "csv": "timeseries.csv"}  # fmt: skip


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)``: arrays and NumPy scalars as lists and numbers, paths
    as text."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def nan_to_none(obj: Any) -> Any:
    """Replace non-finite floats by None (strict JSON has no NaN or Infinity)."""
    if isinstance(obj, dict):
        return {k: nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [nan_to_none(v) for v in obj]
    if isinstance(obj, (float, np.floating)) and not math.isfinite(float(obj)):
        return None
    return obj


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: Path, write: Callable[[IO[Any]], None], binary: bool = False) -> None:
    """Write ``path`` atomically: ``write(fh)`` fills a temporary file in the same
    folder, which is flushed, synced and then moved into place with ``os.replace``.

    A reader (or a killed process) never sees a half-written file: either the old
    file or the complete new one.  On any error the temporary file is removed and
    the error propagates.  Text files are UTF-8 with ``\\n`` line ends; ``binary=True``
    passes a binary handle.
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        if binary:
            fh = os.fdopen(fd, "wb")
        else:
            fh = os.fdopen(fd, "w", encoding="utf-8", newline="\n")
        with fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def check_out_folder(path: Path) -> None:
    """Refuse, before anything is written, an output path that cannot be a folder this
    process writes in: an existing file, a path under a file, or a nearest existing
    folder without write permission.  A ``ConfigError`` naming ``--out`` otherwise
    (``run``, ``demo``, ``reproduce``, ``study`` and ``tune`` all check this way)."""
    from omnirobot.errors import ConfigError, short_path

    try:
        if path.exists() and not path.is_dir():
            raise ConfigError(f"--out: {path} exists and is not a folder")
        probe = path
        while not probe.exists() and probe.parent != probe:
            probe = probe.parent
        if probe.exists() and not probe.is_dir():
            raise ConfigError(f"--out: {probe} is not a folder")
        if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(f"--out: cannot write in {probe} (permission denied)")
    except OSError as exc:  # e.g. ENAMETOOLONG: a name or path longer than allowed
        raise ConfigError(f"--out: {short_path(path)}: {exc.strerror or exc}") from None


def check_own_outputs(
    out_dir: Path,
    marker: str,
    own: tuple[str, ...],
    hidden: tuple[str, ...],
    fresh: bool,
    what: str,
) -> None:
    """Refuse an output path that is not a writable folder (:func:`check_out_folder`),
    or a folder that never held a ``what`` (no ``marker`` file in it) and holds files of
    the names such a command writes (``own``; with ``fresh``, any file but ``hidden``):
    ``--fresh`` removes only what the command wrote, and nothing of the user's is
    overwritten (docs/architecture.md §6).  Nothing is written or removed here."""
    from omnirobot.errors import ConfigError

    check_out_folder(out_dir)
    if not out_dir.is_dir() or (out_dir / marker).exists():
        return
    names = sorted(p.name for p in out_dir.iterdir() if p.name not in hidden)
    if not fresh:
        names = [n for n in names if n in own]
    if names:
        shown = ", ".join(names[:4]) + (f", ... ({len(names)} in all)" if len(names) > 4 else "")
        raise ConfigError(
            f"{'--fresh: ' if fresh else ''}{out_dir} holds {shown} but no {marker} (it "
            f"never held a {what}, so nothing of it is removed or overwritten); choose "
            "another --out, or move those files away"
        )


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as strict, indented JSON (non-finite floats as null), atomically."""
    text = json.dumps(nan_to_none(data), indent=2, allow_nan=False, default=json_default) + "\n"
    atomic_write(path, lambda fh: fh.write(text))


def write_run(
    result: Any,
    out_dir: str | os.PathLike[str],
    fmt: str | Iterable[str] = ("csv",),
    *,
    metrics: dict[str, Any] | None = None,
    band: float | None = None,
    ss_fraction: float | None = None,
    every: int = 1,
) -> dict[str, Path]:
    """Write the files of one run into ``out_dir`` (created if needed).

    Parameters
    ----------
    result : SimulationResult
        The run.
    out_dir : path
        Folder of the run.
    fmt : str or iterable of str
        Time-series formats (the module docstring), none or more of ``"csv"``
        (``timeseries.csv``, 10 significant digits), ``"parquet"``
        (``timeseries.parquet``, float32 values, about 7 significant digits) and
        ``"npz"`` (``timeseries.npz``, full precision); empty: no time series.
    metrics : dict, optional
        Metrics already computed (default: ``result.metrics(band, ss_fraction)``).
    band, ss_fraction : float, optional
        Options of the metrics; default: those of the run's configuration
        (``result.config["config"]["metrics"]``), else 0.02 and 0.1.
    every : int
        Keep every ``every``-th sample (``t_0, t_every, ...``) in the time series
        (default 1: all).  The metrics are those of the whole run.

    Returns
    -------
    dict
        ``{"timeseries.csv": path, ..., "metrics.json": path, "config.json": path}``.

    Raises
    ------
    ValueError
        Unknown format, or ``every`` not an integer >= 1.
    OSError
        The folder or a file cannot be written.
    """
    formats = (fmt,) if isinstance(fmt, str) else tuple(fmt)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"fmt: must be none or more of {', '.join(FORMATS)}, got {formats!r}")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every: must be an integer >= 1, got {every!r}")
    every = int(every)
    if metrics is None:
        metrics = result.metrics(band=band, ss_fraction=ss_fraction)
    cols = result.columns()
    names = list(cols)
    bad = [n for n in names if "," in n or not n]
    if bad:
        raise ValueError(f"column names must be non-empty and contain no comma: {bad!r}")

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    kept = {n: np.asarray(cols[n], dtype=float)[::every] for n in names}
    if "csv" in formats:
        table = np.column_stack([kept[n] for n in names])
        path = out / "timeseries.csv"
        atomic_write(
            path,
            lambda fh: np.savetxt(
                fh, table, fmt=CSV_FORMAT, delimiter=",", header=",".join(names), comments=""
            ),
        )
        written[path.name] = path
    if "npz" in formats:
        path = out / "timeseries.npz"
        atomic_write(path, lambda fh: np.savez(fh, **kept), binary=True)
        written[path.name] = path
    if "parquet" in formats:
        path = out / "timeseries.parquet"
        write_parquet_series(path, kept, every)
        written[path.name] = path
    path = out / "metrics.json"
    write_json(path, metrics)
    written[path.name] = path
    path = out / "config.json"
    write_json(path, getattr(result, "config", {}) or {})
    written[path.name] = path
    return written


def write_parquet_series(path: Path, columns: dict[str, np.ndarray], every: int = 1) -> None:
    """``timeseries.parquet`` (the module docstring), atomically: ``t`` as float64, the
    other columns as float32 (rounded to nearest), plain values in the byte-stream-split
    encoding, zstd-compressed, with the key-value metadata ``omnirobot.precision =
    "float32"`` and ``omnirobot.every``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    with np.errstate(over="ignore"):  # beyond float32's range: inf, as documented
        for name, values in columns.items():
            kind = np.float64 if name == "t" else np.float32
            arrays[name] = pa.array(np.asarray(values, dtype=float).astype(kind))
    meta = {"omnirobot.precision": "float32", "omnirobot.every": str(int(every))}
    table = pa.table(arrays).replace_schema_metadata(meta)
    # plain values split by byte (BYTE_STREAM_SPLIT) compress best: a third smaller
    # than dictionary encoding, which gains nothing on values that hardly repeat
    options = {"compression": "zstd", "use_dictionary": False, "use_byte_stream_split": True}
    atomic_write(path, lambda fh: pq.write_table(table, fh, **options), binary=True)


def _read_parquet(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    return {n: table.column(n).to_numpy().astype(float) for n in table.column_names}


@dataclass
class RunFiles:
    """The files of a run folder, loaded.

    Attributes
    ----------
    path : Path
        The folder.
    columns : dict of str to ndarray
        The time series, in file order.
    metrics : dict
        ``metrics.json``.
    config : dict
        ``config.json``.
    source : str
        The time-series file the columns come from (``"timeseries.parquet"``, ...).
    """

    path: Path
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open(encoding="utf-8") as fh:
        header = fh.readline().strip()
        names = header.lstrip("# ").split(",")
        data = np.loadtxt(fh, delimiter=",", ndmin=2)
    if data.size and data.shape[1] != len(names):
        raise ValueError(f"{path}: {len(names)} column names but {data.shape[1]} columns")
    if not data.size:
        data = np.empty((0, len(names)))
    return {n: data[:, j].copy() for j, n in enumerate(names)}


def read_run(out_dir: str | os.PathLike[str], source: str | None = None) -> RunFiles:
    """Load a run folder written by :func:`write_run`.

    Parameters
    ----------
    out_dir : path
        The run folder.
    source : {"csv", "npz", "parquet"}, optional
        Which time-series file to read; default: the most precise one present,
        ``timeseries.npz`` (full precision), else ``timeseries.parquet`` (float32), else
        ``timeseries.csv``.  The columns are float64 arrays in every case.

    Raises
    ------
    FileNotFoundError
        If the folder has no time series, ``metrics.json`` or ``config.json``.
    """
    folder = Path(out_dir)
    if source not in (None, *FORMATS):
        raise ValueError(f"source: must be one of {', '.join(FORMATS)} or None, got {source!r}")
    if source is None:
        source = next((f for f, name in TIMESERIES_FILES.items() if (folder / name).is_file()),
                      None)  # fmt: skip
        if source is None:
            names = ", ".join(TIMESERIES_FILES[f] for f in ("csv", "parquet", "npz"))
            raise FileNotFoundError(f"no time series ({names}) in {folder}")
    path = folder / TIMESERIES_FILES[source]
    if source == "npz":
        with np.load(path) as data:
            columns = {n: data[n].copy() for n in data.files}
    elif source == "parquet":
        columns = _read_parquet(path)
    else:
        columns = _read_csv(path)
    metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    config = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    return RunFiles(path=folder, columns=columns, metrics=metrics, config=config,
                    source=path.name)  # fmt: skip
