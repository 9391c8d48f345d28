"""The README's Quick start and its Python examples work as written."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _section(title: str) -> str:
    text = README.read_text()
    match = re.search(rf"^## {title}\n(.*?)(?=^## )", text, re.S | re.M)
    assert match, f"README has no section {title!r}"
    return match.group(1)


def test_quick_start_has_exactly_two_commands():
    block = re.search(r"```bash\n(.*?)```", _section("Quick start"), re.S)
    assert block
    commands = [
        line for line in block.group(1).splitlines() if line.strip() and not line.startswith("#")
    ]
    assert commands == ["make reproduce", "make test"]
    ci = (README.parent / ".ci" / "run").read_text()
    assert "make test" in ci


_BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


@pytest.mark.parametrize("index", range(len(_BLOCKS)))
def test_python_examples_run(index):
    exec(compile(_BLOCKS[index], f"README block {index}", "exec"), {})
