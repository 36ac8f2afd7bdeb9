"""The bifurcation analysis of one agent's coupled model, as ``nodswarm analyze``
computes it (the agent core's own functions; the parameters checked with the CLI's
messages, named by their flags). The defaults are the CLI's: d 1, u 1.3, K_x 3, K_z 2,
k 10, sigma 0.1, rho/l 0.5.
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, Union

import pandas as pd

from . import _core


def thresholds(
    d: float = 1.0,
    u: float = 1.3,
    kx: float = 3.0,
    kz: float = 2.0,
    k: float = 10.0,
    sigma: float = 0.1,
    rho: float = 0.5,
) -> Dict[str, Any]:
    """``nodswarm analyze thresholds --json``: the fold points of the equilibrium curve
    b = B(z) (``folds``, each ``{"z", "b"}``), and the bias at which a committed robot
    switches down (``switch_down_b``) and up (``switch_up_b``), None if it never does.

    >>> t = thresholds()
    >>> round(t["switch_down_b"], 3) == -round(t["switch_up_b"], 3)
    True
    """
    return json.loads(_core.thresholds_json(d, u, kx, kz, k, sigma, rho))


def pitchfork(
    d: float = 1.0,
    u: float = 1.3,
    kx: float = 3.0,
    kz: float = 2.0,
    k: float = 10.0,
    sigma: float = 0.1,
    rho: float = 0.5,
) -> Dict[str, Any]:
    """``nodswarm analyze pitchfork --json``: the pitchfork of (0, 0) at u* = d
    (``u_star``), its cubic coefficient numerically (``cubic``), in closed form and as
    the paper prints it, and its ``kind`` (supercritical, subcritical, degenerate)."""
    return json.loads(_core.pitchfork_json(d, u, kx, kz, k, sigma, rho))


def diagram(
    param: str,
    from_: float,
    to: float,
    steps: int = 400,
    d: float = 1.0,
    u: float = 1.3,
    b: float = 0.0,
    kx: float = 3.0,
    kz: float = 2.0,
    k: float = 10.0,
    sigma: float = 0.1,
    rho: float = 0.5,
) -> pd.DataFrame:
    """``nodswarm analyze diagram --param PARAM --from FROM --to TO --steps STEPS
    --json``: every equilibrium at each of ``steps`` values of ``param`` (``"u"``,
    ``"b"`` or ``"kx"``), one row each, with columns ``PARAM`` (the value), ``z``, ``x``
    and ``stable`` (the diagram's branches); the parameters in ``frame.attrs["params"]``."""
    value = json.loads(
        _core.diagram_json(param, from_, to, steps, d, u, b, kx, kz, k, sigma, rho)
    )
    frame = pd.DataFrame(value["points"], columns=["param", "z", "x", "stable"])
    frame = frame.rename(columns={"param": value["param"]})
    frame.attrs["params"] = value["params"]
    return frame


def sensitivity(
    d: float = 1.0,
    u: float = 1.3,
    kx: float = 3.0,
    kz: float = 2.0,
    k: float = 10.0,
    sigma: float = 0.1,
    rho: float = 0.5,
) -> Dict[str, Any]:
    """``nodswarm analyze sensitivity --json``: how the switching threshold b* moves with
    u (``db_du``) and with K_x (``db_dkx``), each by finite differences and by the
    implicit function theorem, at the switching fold (``switch_fold``). A model with no
    switching fold raises ``ValueError``.

    >>> s = sensitivity()
    >>> abs(s["db_du"]["finite_difference"] - s["db_du"]["implicit_function"]) < 1e-6
    True
    """
    return json.loads(_core.sensitivity_json(d, u, kx, kz, k, sigma, rho))


def safety_filter(scene: Union[Dict[str, Any], str, "os.PathLike[str]"]) -> Dict[str, Any]:
    """``nodswarm analyze safety-filter --scene SCENE --json``: the world's collision
    filter applied once to a scene (a dict shaped as the scene file, or the path of a
    JSON scene file): ``v_safe``, each robot's filtered velocity, and ``infeasible``,
    the solves that had no safe answer. A bad scene raises ``ValueError`` naming what is
    wrong, as the CLI does.
    """
    if isinstance(scene, dict):
        return json.loads(_core.safety_filter_json(json.dumps(scene), "<dict>"))
    path = os.fspath(scene)
    with open(path, encoding="utf-8") as f:
        return json.loads(_core.safety_filter_json(f.read(), path))
