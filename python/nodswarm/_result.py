"""The result of a run: its summary and tables, from the exact bytes of its files."""

from __future__ import annotations

import io
import json
from typing import Any, Dict, Mapping, Optional

import pandas as pd

from ._core import Scenario

#: The run's tables, each named for its file (``timeseries`` is ``timeseries.csv``).
TABLES = ("timeseries", "trajectories", "agents", "trash", "events")


class Result:
    """One finished run: ``summary`` (the dict of ``summary.json``), the tables as pandas
    DataFrames (``timeseries``, ``trajectories``, ``agents``, ``trash``, ``events``, and
    all of them in ``tables``), with the column names and units of the CSV files, and
    ``scenario`` (the run's ``scenario.toml``, if the folder has one).

    Every frame is read with ``pandas.read_csv`` from the file's exact bytes, which
    ``csv_bytes(name)`` returns: for :func:`nodswarm.sim` they are the bytes
    ``nodswarm sim`` writes for the same scenario and seed.
    """

    def __init__(self, files: Mapping[str, bytes], path: Optional[str] = None) -> None:
        self._files = dict(files)
        self._frames: Dict[str, pd.DataFrame] = {}
        #: The folder the run was read from (None for a run of :func:`nodswarm.sim`).
        self.path = path
        #: The summary, as ``summary.json`` holds it.
        self.summary: Dict[str, Any] = json.loads(self._files["summary.json"])
        text = self._files.get("scenario.toml")
        #: The scenario as run, if the folder has ``scenario.toml``.
        self.scenario: Optional[Scenario] = (
            Scenario.from_toml(text.decode()) if text is not None else None
        )

    def csv_bytes(self, name: str) -> bytes:
        """The exact bytes of the table ``name`` (``"timeseries"`` or
        ``"timeseries.csv"``), as the run's file holds them."""
        file = name if name.endswith(".csv") else f"{name}.csv"
        if file[: -len(".csv")] not in TABLES:
            raise KeyError(f"{name!r} is not one of the tables {', '.join(TABLES)}")
        return self._files[file]

    def table(self, name: str) -> pd.DataFrame:
        """The table ``name`` (one of :data:`TABLES`) as a pandas DataFrame."""
        if name not in self._frames:
            self._frames[name] = pd.read_csv(io.BytesIO(self.csv_bytes(name)))
        return self._frames[name]

    @property
    def timeseries(self) -> pd.DataFrame:
        """``timeseries.csv``: the allocation, pickups and switches once per sampled second."""
        return self.table("timeseries")

    @property
    def trajectories(self) -> pd.DataFrame:
        """``trajectories.csv``: every robot's position, patch and opinion every few ticks."""
        return self.table("trajectories")

    @property
    def agents(self) -> pd.DataFrame:
        """``agents.csv``: one row per robot, its totals at the end."""
        return self.table("agents")

    @property
    def trash(self) -> pd.DataFrame:
        """``trash.csv``: one row per piece of trash, where and when it was placed and picked."""
        return self.table("trash")

    @property
    def events(self) -> pd.DataFrame:
        """``events.csv``: the world's log (joins, trash events, deaths, the end)."""
        return self.table("events")

    @property
    def tables(self) -> Dict[str, pd.DataFrame]:
        """Every table by name (:data:`TABLES`)."""
        return {name: self.table(name) for name in TABLES}

    def to_polars(self) -> Dict[str, Any]:
        """Every table as a polars DataFrame, read from the same bytes (needs polars)."""
        try:
            import polars as pl
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("to_polars() needs polars: pip install polars") from e
        return {name: pl.read_csv(io.BytesIO(self.csv_bytes(name))) for name in TABLES}

    def __repr__(self) -> str:
        s = self.summary
        where = f", path={self.path!r}" if self.path else ""
        return (
            f"Result(ticks={s.get('ticks')}, agents={s.get('agents')}, "
            f"collected={s.get('trash_collected_total')}{where})"
        )
