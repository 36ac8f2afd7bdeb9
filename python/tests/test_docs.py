"""Every ```python example of docs/python.md runs as written."""

import os
import pathlib
import re

import pytest

DOC = pathlib.Path(__file__).resolve().parents[2] / "docs" / "python.md"
EXAMPLES = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)


def test_the_page_has_examples():
    assert len(EXAMPLES) >= 5


@pytest.mark.parametrize("index", range(len(EXAMPLES)))
def test_the_example_runs(index, tmp_path, monkeypatch):
    if "NODSWARM_BIN" in EXAMPLES[index] and not os.environ.get("NODSWARM_BIN"):
        pytest.skip("NODSWARM_BIN is not set: this example runs the nodswarm binary")
    monkeypatch.chdir(tmp_path)
    exec(compile(EXAMPLES[index], f"{DOC.name} example {index + 1}", "exec"), {})
