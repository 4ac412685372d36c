"""The repository's Markdown points only inside the repository, and its runnable shell blocks can run.

What is checked, in every Markdown file git tracks (and new ones it does not ignore):

* **Links and images** ``[text](target)``, ``![alt](target)`` and ``[label]: target``: a relative
  target must resolve to a file or folder inside the clone; ``#anchor`` (alone or after a Markdown
  file) must name a heading of that file, spelled as GitHub spells heading anchors. A target outside
  the clone (``../shared/...``) or a missing file fails. ``http(s):`` and ``mailto:`` targets are not
  fetched (no network).
* **Paths in inline code**: a backticked span without spaces that starts with a top-level folder of
  the repository (``docs/``, ``scripts/``, ``fixtures/``, ``core/`` ...) or with ``../`` must exist,
  from the repository root or from the file's own folder (a host README may name ``tests/x.rs`` of
  its own crate). Spans with placeholders (``<run>``, ``*``, ``{...}``) are skipped.

Runnable shell blocks, in ``README.md``, ``docs/**/*.md`` and the hosts' READMEs. **The convention:**
a fenced block opened with ```` ```sh ```` or ```` ```bash ```` is a command a user may paste as
written, from the repository root. Each must parse (``bash -n``) and each of its commands must start
with a program that exists: a shell builtin, a program on the ``PATH``, an executable file of the
repository (``scripts/test.sh``), ``.venv/bin/NAME`` where NAME is an entry point of
``host-py/pyproject.toml``, Python or pip, or a file of the ``.venv``, and ``target/...`` only in a
block that builds it with cargo first. A block shown for another machine (a ROS installation, a real
arm) or a program's output is fenced ```` ```text ````; other shell fence names (``shell``,
``console``, ``zsh``) are refused, so that nothing escapes the check by its spelling.

The checkers are also run on small broken inputs here, so that each test is seen to fail on what it
must catch.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: Top-level folders whose backticked paths are checked.
TOP_DIRS = ("docs", "scripts", "fixtures", "host-py", "host-ros", "host-can", "core", "tests", "demo")
#: Fence names that mark a runnable shell block, and those refused as ambiguous.
RUNNABLE = {"sh", "bash"}
REFUSED = {"shell", "console", "zsh", "shell-session", "shellsession"}
BUILTINS = {"cd", "source", ".", "export", "echo", "set", "unset", "exit", "true", "false", "test", "[", "wait",
            "kill", "read", "printf", "pushd", "popd", "trap", "ulimit", "umask", "alias", "type", "command"}
WRAPPERS = {"sudo", "env", "time", "exec", "nohup", "nice"}


@dataclass(frozen=True)
class Fence:
    """A fenced code block: its info string's first word, first line number (1-based) and text."""

    lang: str
    line: int
    body: str


def markdown_files() -> list[Path]:
    """Every Markdown file git tracks, plus new ones it does not ignore."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "*.md"],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every file but the build trees
        skip = {"target", ".venv", ".git", "node_modules"}
        return sorted(p for p in ROOT.rglob("*.md") if not skip & set(p.relative_to(ROOT).parts))
    return sorted({ROOT / line for line in out.splitlines() if line and (ROOT / line).is_file()})


def split_fences(text: str) -> tuple[list[Fence], list[tuple[int, str]]]:
    """The fenced blocks of ``text`` and its other lines (number, text), so that code is not prose."""
    fences: list[Fence] = []
    prose: list[tuple[int, str]] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"^\s{0,3}(`{3,}|~{3,})\s*([^\s`]*)", lines[i])
        if not m:
            prose.append((i + 1, lines[i]))
            i += 1
            continue
        marker, lang = m.group(1), m.group(2).split(",")[0].lower()
        start, body = i + 1, []
        i += 1
        while i < len(lines) and not re.match(rf"^\s{{0,3}}{marker[0]}{{{len(marker)},}}\s*$", lines[i]):
            body.append(lines[i])
            i += 1
        i += 1  # the closing fence
        fences.append(Fence(lang, start, "\n".join(body) + "\n"))
    return fences, prose


def heading_anchors(text: str) -> set[str]:
    """The anchors GitHub gives the ATX headings of ``text`` (lower case, punctuation dropped, spaces to
    hyphens, ``-1``, ``-2`` ... for repeats)."""
    seen: dict[str, int] = {}
    anchors = set()
    for _, line in split_fences(text)[1]:
        m = re.match(r"^\s{0,3}#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        title = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", m.group(1))  # a link's text only
        slug = re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*(<[^>]*>|[^\s)]+)(?:\s+\"[^\"]*\")?\s*\)")
_REF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*(\S+)")
_CODE = re.compile(r"(`+)(.+?)\1")


def _inside(path: Path) -> bool:
    try:
        path.resolve().relative_to(ROOT)
    except ValueError:
        return False
    return True


def check_target(md: Path, target: str, text: str) -> str | None:
    """Why the link ``target`` of ``md`` (whose contents are ``text``) does not resolve inside the
    repository, or None."""
    target = target.strip("<>")
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
        return None
    path_part, _, anchor = target.partition("#")
    if not path_part:
        return None if anchor.lower() in heading_anchors(text) else f"{target!r}: no heading with that anchor here"
    dest = md.parent / path_part
    if not _inside(dest):
        return f"{target!r} points outside the repository"
    if not dest.exists():
        return f"{target!r}: {dest.relative_to(ROOT) if _inside(dest) else dest} does not exist"
    if anchor and dest.is_file() and dest.suffix == ".md":
        if anchor.lower() not in heading_anchors(dest.read_text(encoding="utf-8")):
            return f"{target!r}: no heading with the anchor #{anchor} in {dest.relative_to(ROOT)}"
    return None


def check_code_path(md: Path, span: str) -> str | None:
    """Why the backticked ``span`` of ``md``, if it is a repository path, does not exist, or None."""
    span = span.strip()
    if " " in span or any(c in span for c in "<>*{}$|;,()[]") or span.startswith("//"):
        return None
    if not (span.startswith("../") or span.split("/")[0] in TOP_DIRS and "/" in span):
        return None
    candidates = [md.parent / span] if span.startswith("../") else [ROOT / span, md.parent / span]
    for c in candidates:
        if not _inside(c):
            return f"`{span}` points outside the repository"
        if c.exists():
            return None
    return f"`{span}` does not exist (from the repository root or from {md.parent.relative_to(ROOT) or '.'}/)"


def link_problems(md: Path, text: str) -> list[str]:
    """Every unresolved link, image or backticked path of ``text`` (the contents of ``md``)."""
    problems = []
    for number, line in split_fences(text)[1]:
        without_code = _CODE.sub(lambda m: " " * len(m.group(0)), line)
        targets = [m.group(1) for m in _LINK.finditer(without_code)]
        ref = _REF.match(without_code)
        if ref:
            targets.append(ref.group(1))
        for target in targets:
            why = check_target(md, target, text)
            if why:
                problems.append(f"{md.relative_to(ROOT)}:{number}: link {why}")
        for m in _CODE.finditer(line):
            why = check_code_path(md, m.group(2))
            if why:
                problems.append(f"{md.relative_to(ROOT)}:{number}: {why}")
    return problems


def _entry_points() -> set[str]:
    project = tomllib.loads((ROOT / "host-py" / "pyproject.toml").read_text(encoding="utf-8"))
    return set(project.get("project", {}).get("scripts", {}))


def _commands(body: str) -> list[list[str]]:
    """The simple commands of a shell block: words, continuation lines joined, comments dropped, split
    at ``;``, ``&&``, ``||``, ``|`` and ``&``."""
    commands: list[list[str]] = []
    for line in body.replace("\\\n", " ").splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lexer.whitespace_split = True
        current: list[str] = []
        for token in lexer:
            if token and set(token) <= set(";&|"):
                if current:
                    commands.append(current)
                current = []
            else:
                current.append(token)
        if current:
            commands.append(current)
    return commands


def program_problem(words: list[str], built: bool) -> str | None:
    """Why the command ``words`` does not start with a program that exists, or None. ``built``: an
    earlier command of the block ran ``cargo build`` or ``cargo run``."""
    words = [w for w in words if w not in ("(", "{", "!")]
    while words and (re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", words[0]) or words[0] in WRAPPERS):
        words = words[1:]
    if not words:
        return None
    program = words[0]
    if program in BUILTINS:
        return None
    if "/" not in program:
        # /usr/sbin and /sbin too: a user's PATH may lack them, and `ip` lives there (run as root).
        path = os.pathsep.join([os.environ.get("PATH", ""), "/usr/sbin", "/sbin"])
        return None if shutil.which(program, path=path) else f"{program!r} is not on the PATH"
    if program.startswith(".venv/bin/"):
        name = program.removeprefix(".venv/bin/")
        if name in _entry_points() or re.fullmatch(r"python(3(\.\d+)?)?|pip3?", name) or (ROOT / program).exists():
            return None
        return f"{program!r}: {name} is no entry point of host-py/pyproject.toml and not in the .venv"
    if program.startswith("target/"):
        return None if built else f"{program!r} is a build output, but the block builds nothing before it"
    path = ROOT / program
    if not _inside(path) or not path.is_file():
        return f"{program!r} does not exist in the repository"
    if not os.access(path, os.X_OK):
        return f"{program!r} is not executable"
    return None


def shell_problems(md: Path, text: str) -> list[str]:
    """Every runnable shell block of ``text`` that does not parse or whose program does not exist."""
    problems = []
    where = md.relative_to(ROOT) if _inside(md) else md
    for fence in split_fences(text)[0]:
        if fence.lang in REFUSED:
            problems.append(f"{where}:{fence.line}: a ```{fence.lang} block: fence it as sh/bash (runnable) or text")
            continue
        if fence.lang not in RUNNABLE:
            continue
        parsed = subprocess.run(["bash", "-n"], input=fence.body, capture_output=True, text=True)
        if parsed.returncode != 0:
            problems.append(f"{where}:{fence.line}: does not parse: {parsed.stderr.strip()}")
            continue
        built = False
        for words in _commands(fence.body):
            why = program_problem(words, built)
            if why:
                problems.append(f"{where}:{fence.line}: {why}")
            built = built or (len(words) > 1 and words[0] == "cargo" and words[1] in ("build", "run"))
    return problems


def runnable_docs() -> list[Path]:
    """README.md, docs/**/*.md and the hosts' READMEs."""
    return [p for p in markdown_files()
            if p == ROOT / "README.md" or p.is_relative_to(ROOT / "docs") or re.fullmatch(r"host-[a-z]+/README\.md",
                                                                                           p.relative_to(ROOT).as_posix())]


# ----------------------------------------------------------------------------------------------- the tests


def test_every_markdown_link_and_path_resolves_inside_the_repository():
    files = markdown_files()
    assert ROOT / "README.md" in files and ROOT / "docs" / "design.md" in files
    problems = [p for md in files for p in link_problems(md, md.read_text(encoding="utf-8"))]
    assert not problems, "links or paths that do not resolve inside the repository:\n" + "\n".join(problems)


def test_every_runnable_shell_block_parses_and_its_programs_exist():
    files = runnable_docs()
    assert ROOT / "README.md" in files and ROOT / "host-can" / "README.md" in files
    blocks = sum(f.lang in RUNNABLE for md in files for f in split_fences(md.read_text(encoding="utf-8"))[0])
    assert blocks >= 10, f"only {blocks} runnable blocks found: is the convention still sh/bash?"
    problems = [p for md in files for p in shell_problems(md, md.read_text(encoding="utf-8"))]
    assert not problems, "runnable shell blocks that cannot run as written:\n" + "\n".join(problems)


def test_readme_keeps_the_two_commands_and_the_sections_others_rely_on():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    fences = split_fences(text)[0]
    assert fences[0].lang == "sh" and [c[0] for c in _commands(fences[0].body)] == [
        "scripts/metaworld-demo.sh", "scripts/test.sh"], "README's first block is the two commands"
    anchors = heading_anchors(text)
    assert {"results", "the-two-commands", "what-the-test-command-touches-outside-the-repository"} <= anchors
    for marker in ("<!-- readme-c-example -->", "<!-- readme-lerobot-example -->"):
        assert marker in text, f"{marker} (read by tests/c_abi.rs and host-py/tests/test_readme.py)"


# The checkers on deliberately broken input: each must report what it is there to catch.


@pytest.mark.parametrize("target", ["../shared/paper/vla-corrector.tex", "../../outside.md", "docs/nope.md",
                                    "design.md#no-such-heading", "#nowhere"])
def test_a_broken_link_is_reported(target):
    md = ROOT / "docs" / "example.md"
    text = f"# Example\n\nSee [the thing]({target}) and ![a plot]({target}).\n"
    assert len(link_problems(md, text)) == 2, target


def test_a_good_link_is_not_reported():
    md = ROOT / "docs" / "example.md"
    text = "# Example\n\n[design](design.md#3-detector), [up](../README.md#results), [here](#example), " \
           "[web](https://example.org/x), `docs/design.md`, `../scripts/test.sh`.\n\n```text\n[x](gone.md)\n```\n"
    assert link_problems(md, text) == []


@pytest.mark.parametrize("span", ["../shared/SPEC.md", "docs/missing.md", "scripts/nope.sh", "../../etc/passwd"])
def test_a_missing_backticked_path_is_reported(span):
    assert len(link_problems(ROOT / "README.md", f"A path: `{span}`.\n")) == 1, span


@pytest.mark.parametrize("block", [
    "```sh\nno-such-program-vlac --help\n```\n",
    "```bash\nscripts/no-such-script.sh\n```\n",
    "```sh\nif then fi (\n```\n",
    "```sh\n.venv/bin/no-such-entry-point run\n```\n",
    "```sh\ntarget/release/vla-corrector-ros run\n```\n",
    "```sh\nfixtures/TRACE_FORMAT.md\n```\n",
    "```console\n$ ls\n```\n",
])
def test_a_broken_shell_block_is_reported(block):
    assert len(shell_problems(ROOT / "README.md", block)) == 1, block


def test_a_good_shell_block_is_not_reported():
    block = ("```sh\nVLAC_INSTALL_SYSTEM=1 scripts/test.sh   # comment\ncargo build --release -p vla-corrector-ros\n"
             "target/release/vla-corrector-ros run \\\n    --params p.yaml &\n.venv/bin/vlac metaworld --help | head\n"
             "cd /tmp && echo ok; .venv/bin/python -c 'print(1)'\n```\n\n```text\nnot-a-program\n```\n")
    assert shell_problems(ROOT / "README.md", block) == []
