"""``sim``, ``read_run`` and ``sweep``: the lab's commands, their results as data frames."""

from __future__ import annotations

import os
import tempfile
from typing import Any, Callable, Mapping, Optional, Union

import pandas as pd

from . import _core
from ._core import Scenario
from ._result import Result

PathLike = Union[str, "os.PathLike[str]"]
Progress = Union[None, bool, Callable[[int, int], Any]]


def _scenario_of(scenario: Union[None, Scenario, PathLike, Mapping[str, Any]]) -> Scenario:
    """A copy of ``scenario``: the default, a Scenario, a file's path or a dict."""
    if scenario is None:
        return Scenario.default()
    if isinstance(scenario, Scenario):
        return scenario.copy()
    if isinstance(scenario, Mapping):
        return Scenario.from_dict(dict(scenario))
    return Scenario.load(os.fspath(scenario))


def _progress_bar(progress: Progress, total: Optional[int], unit: str):
    """``(callback, close)``: tqdm's bar if ``progress`` is True, or None and tqdm is
    installed; ``progress`` itself if it is a callable; nothing if False. A bar of no
    ``total`` takes the one the callback is given."""
    if callable(progress):
        return progress, lambda: None
    if progress is False:
        return None, lambda: None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        if progress:
            raise ImportError("progress=True needs tqdm: pip install tqdm") from None
        return None, lambda: None
    bar = tqdm(total=total, unit=unit, leave=False)

    def update(done: int, of: int) -> None:
        if of and bar.total != of:
            bar.total = of
        bar.update(done - bar.n)

    return update, bar.close


def sim(
    scenario: Union[None, Scenario, PathLike, Mapping[str, Any]] = None,
    seed: Optional[int] = None,
    policy: Optional[str] = None,
    *,
    trajectory_every: int = 5,
    out: Optional[PathLike] = None,
    replace: bool = False,
    progress: Progress = None,
) -> Result:
    """Runs the one-process reference swarm, the same code as ``nodswarm sim``, and
    returns its :class:`Result` (summary and tables).

    ``scenario``: a :class:`Scenario`, a scenario file's path, a dict shaped as the file,
    or None for the built-in default. ``seed`` and ``policy`` (``"nod"``,
    ``"threshold"``, ``"response-threshold"``, ``"fixed"``, ``"random"``) override the
    scenario's ``seed`` and ``model.policy`` as ``--seed`` does; a bad value raises
    ``ValueError`` with the CLI's message. ``trajectory_every`` is
    ``--trajectory-every`` (ticks between rows of ``trajectories.csv``). With ``out``
    the run's folder is kept there, as ``nodswarm sim --out OUT [--replace]`` leaves it
    (without the report); else it is written into a temporary folder and removed.

    The tables are the bytes ``nodswarm sim --seed SEED`` writes for the same scenario,
    written by the same writer into a temporary folder and read back. The GIL is
    released while it runs; Ctrl-C raises ``KeyboardInterrupt``. ``progress``: a bar if
    tqdm is installed (None), always (True), never (False), or a callable
    ``progress(ticks_done, ticks_total)``.

    >>> r = sim(seed=3)
    >>> r.summary["finished"]
    True
    """
    s = _scenario_of(scenario)
    if seed is not None:
        s["seed"] = seed
    if policy is not None:
        s["model.policy"] = policy
    callback, close = _progress_bar(progress, s.ticks, "ticks")
    try:
        if out is not None:
            out = os.fspath(out)
            _core.simulate_into_folder(s, out, trajectory_every, callback, replace)
            return Result(_core.read_run_files(out), path=out)
        with tempfile.TemporaryDirectory(prefix="nodswarm-sim-") as tmp:
            _core.simulate_into_folder(s, tmp, trajectory_every, callback)
            return Result(_core.read_run_files(tmp))
    finally:
        close()


def read_run(path: PathLike) -> Result:
    """The finished run in the folder ``path`` (from ``nodswarm run`` or ``nodswarm sim``)
    as a :class:`Result`, the same type :func:`sim` returns, so that the distributed
    swarm's output and the reference's are handled alike. The tables are checked with
    the monitor's own reader; a folder that is not a run's raises ``ValueError`` or
    ``OSError`` naming the file."""
    path = os.fspath(path)
    return Result(_core.read_run_files(path), path=path)


def _is_spec_text(spec: str) -> bool:
    """Whether ``spec`` is a spec's TOML text rather than a file's path."""
    return "\n" in spec or ("=" in spec and not os.path.exists(spec))


def sweep(
    spec: Union[PathLike, str],
    out: Optional[PathLike] = None,
    jobs: Optional[int] = None,
    *,
    replace: bool = False,
    progress: Progress = None,
) -> pd.DataFrame:
    """Runs the sweep ``spec`` (a spec file's path, or its TOML text) on every core, as
    ``nodswarm sweep SPEC --out OUT [--jobs JOBS] [--replace]``, and returns its runs
    table (``runs.csv``) as a DataFrame.

    ``out``: the results folder, resumed if it holds the same sweep (None: a temporary
    folder, removed afterwards). ``jobs``: runs at once (default one per core). With the
    text of a spec, its ``scenario`` path is relative to the working folder. The GIL is
    released while it runs; Ctrl-C lets the runs under way finish and raises
    ``KeyboardInterrupt`` (the same sweep into the same ``out`` resumes). ``progress``: a
    bar of runs if tqdm is installed (None), always (True), never (False), or a callable
    ``progress(runs_done, runs_total)`` (the runs a resumed sweep found counted as done).
    """
    text = isinstance(spec, str) and _is_spec_text(spec)
    spec = spec if text else os.fspath(spec)
    callback, close = _progress_bar(progress, None, "runs")
    try:
        if out is not None:
            runs = _core.sweep_into_folder(spec, os.fspath(out), text, jobs, replace, callback)
            return pd.read_csv(runs)
        with tempfile.TemporaryDirectory(prefix="nodswarm-sweep-") as tmp:
            runs = _core.sweep_into_folder(spec, tmp, text, jobs, replace, callback)
            return pd.read_csv(runs)
    finally:
        close()
