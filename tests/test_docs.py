"""The README's Python examples and the docstring examples run as written."""

import doctest
import importlib
import pkgutil
import re
from pathlib import Path

import pytest

import gpmap3d

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for code in blocks:  # later blocks use names from earlier ones, as a reader would
        exec(compile(code, str(README), "exec"), namespace)
    assert namespace["m"].hyperparameters == namespace["fit"].hyperparameters


MODULES = sorted(m.name for m in pkgutil.walk_packages(gpmap3d.__path__, "gpmap3d."))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
