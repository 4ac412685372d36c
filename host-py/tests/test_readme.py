"""The Python example in host-py/README.md runs as written (from the workspace root)."""

import re
from pathlib import Path

HOST = Path(__file__).resolve().parents[1]


def test_readme_example_runs(monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", (HOST / "README.md").read_text(), re.S)
    assert len(blocks) == 1, "the test runs the one Python block of host-py/README.md"
    monkeypatch.chdir(HOST.parent)
    namespace = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert namespace["report"].state == "warmup"


def test_the_workspace_readme_lerobot_example_runs(monkeypatch, tmp_path):
    """README.md's "Wrapping a LeRobot policy" block, as written (its /tmp path moved into tmp_path)."""
    import pytest

    pytest.importorskip("lerobot", reason="the example needs lerobot 0.6.1 (requirements-lerobot.txt)")
    text = (HOST.parent / "README.md").read_text()
    block = re.search(r"<!-- readme-lerobot-example -->\n```python\n(.*?)```", text, re.S)
    assert block is not None, "README.md lost its LeRobot example"
    code = block.group(1).replace('"/tmp/corrector"', repr(str(tmp_path / "corrector")))
    assert len([l for l in code.splitlines() if l.strip() and not l.startswith(("import", "from"))]) <= 10
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    summary = namespace["executor"].summary()
    assert summary.steps == 100 and summary.calls >= 10
