"""The Python example in host-py/README.md runs as written (from the workspace root)."""

import re
from pathlib import Path

HOST = Path(__file__).resolve().parents[1]


def test_readme_example_runs(monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", (HOST / "README.md").read_text(), re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(HOST.parent)
    namespace = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert namespace["report"].state == "warmup"
