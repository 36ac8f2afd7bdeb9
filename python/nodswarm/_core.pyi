"""Type stubs of ``nodswarm._core``, the Rust binding (see the docstrings there)."""

from os import PathLike
from typing import Any, Callable, Dict, List, Optional, Union

DEFAULT_SCENARIO_TOML: str

class Scenario:
    """A nodswarm scenario, always valid; fields by their dotted names in the file."""

    @staticmethod
    def default() -> Scenario: ...
    @staticmethod
    def load(path: Union[str, PathLike[str]]) -> Scenario: ...
    @staticmethod
    def from_toml(text: str) -> Scenario: ...
    @staticmethod
    def from_dict(d: Dict[str, Any]) -> Scenario: ...
    def to_toml(self) -> str: ...
    def to_dict(self) -> Dict[str, Any]: ...
    def get(self, name: str) -> Any: ...
    def set(self, name: str, value: Any) -> None: ...
    def update(self, values: Dict[str, Any]) -> None: ...
    def with_duration(self, duration_s: float) -> Scenario: ...
    def keys(self) -> List[str]: ...
    def copy(self) -> Scenario: ...
    @property
    def ticks(self) -> int: ...
    def __getitem__(self, name: str) -> Any: ...
    def __setitem__(self, name: str, value: Any) -> None: ...
    def __contains__(self, name: str) -> bool: ...
    def __eq__(self, other: object) -> bool: ...

def simulate_into_folder(
    scenario: Scenario,
    out: Union[str, PathLike[str]],
    trajectory_every: int = 5,
    progress: Optional[Callable[[int, int], Any]] = None,
    replace: bool = False,
) -> None: ...
def read_run_files(dir: Union[str, PathLike[str]]) -> Dict[str, bytes]: ...
def sweep_into_folder(
    spec: str,
    out: Union[str, PathLike[str]],
    is_text: bool = False,
    jobs: Optional[int] = None,
    replace: bool = False,
) -> str: ...
def thresholds_json(
    d: float = 1.0,
    u: float = 1.3,
    kx: float = 3.0,
    kz: float = 2.0,
    k: float = 10.0,
    sigma: float = 0.1,
    rho: float = 0.5,
) -> str: ...
def pitchfork_json(
    d: float = 1.0,
    u: float = 1.3,
    kx: float = 3.0,
    kz: float = 2.0,
    k: float = 10.0,
    sigma: float = 0.1,
    rho: float = 0.5,
) -> str: ...
def diagram_json(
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
) -> str: ...
