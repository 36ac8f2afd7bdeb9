"""nodswarm from Python: the robot swarm with nonlinear opinion dynamics over the same
Rust code as the ``nodswarm`` binary (no second implementation of anything).

- :class:`Scenario`: a scenario file's values, read and set by their dotted names
  (``s["model.u"] = 1.4``), checked with the CLI's messages.
- :func:`sim`: the one-process reference run (``nodswarm sim``), its tables as pandas
  DataFrames in a :class:`Result`.
- :func:`read_run`: a finished run's folder (from ``nodswarm run`` or ``sim``) as the
  same :class:`Result`.
- :func:`sweep`: a sweep spec run on every core (``nodswarm sweep``), its ``runs.csv``
  as a DataFrame.
- :mod:`nodswarm.analyze`: the model's thresholds, pitchfork and diagram
  (``nodswarm analyze ... --json``).
- :mod:`nodswarm.env` (import it; it needs numpy, gymnasium and pettingzoo): the world as
  a PettingZoo ``ParallelEnv``, each robot an agent, and ``VecEnv``, many worlds stepped
  at once in Rust; :mod:`nodswarm.policies`: NOD and the baselines as policies there.
- ``python -m nodswarm.bench``: robot-steps per second of the environment against the
  Rust loop.

Long calls release the GIL, stop with ``KeyboardInterrupt`` on Ctrl-C, and show a
progress bar if ``tqdm`` is installed.
"""

from __future__ import annotations

from . import analyze
from ._core import DEFAULT_SCENARIO_TOML, Scenario
from ._result import TABLES, Result
from ._runs import read_run, sim, sweep

__all__ = [
    "DEFAULT_SCENARIO_TOML",
    "Result",
    "Scenario",
    "TABLES",
    "analyze",
    "read_run",
    "sim",
    "sweep",
]
__version__ = "0.1.0"
