"""The README's Python blocks run as written, in order, as one script."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(text: str) -> list[str]:
    """The bodies of the ```python fenced blocks of ``text``, in order."""
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


def test_python_blocks_are_found():
    text = "a\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = x\n```\n"
    assert python_blocks(text) == ["x = 1\n", "y = x\n"]


def test_the_readme_snippets_run_as_written(tmp_path, monkeypatch, capsys):
    blocks = python_blocks(README.read_text())
    assert len(blocks) >= 6  # one per piece and the life
    monkeypatch.chdir(tmp_path)  # whatever a block writes stays out of the checkout
    namespace: dict = {"__name__": "__readme__"}
    for number, block in enumerate(blocks, 1):
        code = compile(block, f"README.md python block {number}", "exec")
        exec(code, namespace)  # the README's own code
    # what the blocks say they give
    assert namespace["batch"]["source"].unique().tolist() == [0, 1]
    assert namespace["envelope"].F.shape == (1, 4)
    assert bool(namespace["td"]["next", "rational"].dtype == namespace["torch"].bool)
    lines = capsys.readouterr().out.split("\n")
    assert [line.split()[0] for line in lines if line.strip()][-2:] == ["1", "2"]
