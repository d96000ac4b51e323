"""The documents speak of the project as it is: no words of its history, a short README whose
commands parse, the placeholders other tools fill, and the env kwargs table complete.

The history scan looks for numbered rounds of past work ("the <ordinal> session"), issue
numbers, the undefined imitation targets by number, UTC clock times, commit hashes after the
word "commit" and dated headings. The pattern is built from pieces below, so that this file
does not match it itself.
"""

from __future__ import annotations

import inspect
import re
import shlex
from pathlib import Path

import pytest

from rfc_gym.cli import build_parser

REPO = Path(__file__).resolve().parent.parent

_ORDINALS = (
    "first second third fourth fifth sixth seventh eighth ninth tenth eleventh twelfth thirteenth "
    "fourteenth fifteenth sixteenth seventeenth eighteenth nineteenth twentieth"
).split()
_SESSION = "sess" + "ion"
_PARTS = (
    r"\b(" + "|".join(_ORDINALS) + r"|[0-9]+(st|nd|rd|th)) " + _SESSION,
    r"\biss" + r"ue ?#?[0-9]+",
    r"\btar" + r"get [12]\b",
    r"[0-9]{2}:[0-9]{2} " + "U" + "TC",
    r"\bcom" + r"mit [0-9a-f]{7,40}\b",
    r"^#+ .*20[0-9]{2}-[0-9]{2}-[0-9]{2}",
)
HISTORY = re.compile("|".join(f"(?:{p})" for p in _PARTS), re.IGNORECASE | re.MULTILINE)

#: File groups scanned for history words, as globs relative to the repository root.
GROUPS: dict[str, tuple[str, ...]] = {
    "docs": ("README.md", "BENCHMARKS.md", "docs/*.md", "LICENSE"),
    "package": ("rfc_gym/**/*.py", "setup.cfg", "pyproject.toml"),
    "zoo_configs": ("zoo_configs/*.yml",),
    "tests": ("tests/**/*.py",),
    "benchmarks": ("benchmarks/*.py", "benchmarks/*.yml"),
    "examples": ("examples/*.py",),
    "manifests": ("models/*/manifest.json",),
}
#: Groups still being cleaned; remove a name here once its files pass.
PENDING: set[str] = set()


def group_files(group: str) -> list[Path]:
    files: set[Path] = set()
    for pattern in GROUPS[group]:
        files |= {p for p in REPO.glob(pattern) if p.is_file()}
    return sorted(files)


def history_hits(text: str) -> list[tuple[int, str]]:
    """(line number, line) of every match of :data:`HISTORY` in ``text``."""
    return [(text.count("\n", 0, m.start()) + 1, m.group(0)) for m in HISTORY.finditer(text)]


def test_the_pattern_catches_history_and_spares_plain_prose() -> None:
    bad = [
        "as the " + _ORDINALS[10] + " " + _SESSION + " found",
        "the 12th " + _SESSION,
        "see iss" + "ue 12",
        "iss" + "ue #7",
        "tar" + "get 2 is met",
        "run 16:52–19:50 " + "U" + "TC",
        "com" + "mit 862094f",
        "### A run (" + "2026-12-15" + ")",
    ]
    for line in bad:
        assert history_hits(line), line
    good = [
        "the first frame of the clip",
        "the original's targets: root-relative 60 mm",
        "target 12 mm",
        "commit the changes",
        "# Heading without a date",
        "a session of training",
    ]
    for line in good:
        assert not history_hits(line), line


def test_this_file_has_no_history_words() -> None:
    assert not history_hits(Path(__file__).read_text())


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_no_history_words(group: str) -> None:
    if group in PENDING:
        pytest.skip(f"group {group!r} ({', '.join(GROUPS[group])}) is still being cleaned of history words")
    files = group_files(group)
    assert files, f"group {group!r} matches no file"
    hits = [
        f"{path.relative_to(REPO)}:{line}: {word!r}"
        for path in files
        for line, word in history_hits(path.read_text(encoding="utf-8"))
    ]
    assert not hits, "words of the project's history:\n" + "\n".join(hits)


# ------------------------------------------------------------------------------ README


def readme() -> str:
    return (REPO / "README.md").read_text(encoding="utf-8")


def test_readme_is_short() -> None:
    assert len(readme().splitlines()) <= 300


def bash_blocks(text: str) -> list[str]:
    """The bodies of the ```bash fenced blocks of a Markdown text."""
    return re.findall(r"^```bash\n(.*?)^```", text, re.MULTILINE | re.DOTALL)


def rfc_gym_commands(text: str) -> list[list[str]]:
    """The argument lists (after ``rfc-gym``) of every command in ```bash blocks that runs
    ``rfc-gym``: continuation lines joined, comments and leading ``VAR=value`` settings dropped."""
    commands = []
    for block in bash_blocks(text):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            while words and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=\S*", words[0]):
                words = words[1:]
            if words and words[0] == "rfc-gym":
                commands.append(words[1:])
    return commands


def test_readme_has_rfc_gym_commands() -> None:
    commands = rfc_gym_commands(readme())
    assert any(c[:1] == ["train"] for c in commands) and any(c[:1] == ["eval"] for c in commands)


@pytest.mark.parametrize("argv", rfc_gym_commands(readme()), ids=lambda a: " ".join(a)[:60])
def test_readme_rfc_gym_command_parses(argv: list[str]) -> None:
    try:
        build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse's error exit
        pytest.fail(f"`rfc-gym {' '.join(argv)}` does not parse (exit {exc.code})")


def test_readme_python_runs_as_written(cmu_env, capsys) -> None:
    blocks = re.findall(r"^```python\n(.*?)^```", readme(), re.MULTILINE | re.DOTALL)
    assert blocks, "the README has no Python snippet"
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {"__name__": "readme"})  # noqa: S102 - the README's own code
    assert capsys.readouterr().out


def test_readme_keeps_the_results_placeholder() -> None:
    text = readme()
    begin, end = "<!-- results:begin -->", "<!-- results:end -->"
    assert text.count(begin) == 1 and text.count(end) == 1
    assert text.index(begin) < text.index(end)


def test_benchmarks_keeps_the_imitation_placeholder() -> None:
    text = (REPO / "BENCHMARKS.md").read_text(encoding="utf-8")
    begin, end = "<!-- imitation:begin -->", "<!-- imitation:end -->"
    assert text.count(begin) == 1 and text.count(end) == 1
    assert text.index("## Imitation (one recipe)") < text.index(begin) < text.index(end)


def test_readme_links_exist() -> None:
    for target in re.findall(r"\]\(((?!https?:)[^)#]+)\)", readme()):
        assert (REPO / target).exists(), f"README links to {target}, which does not exist"


# ------------------------------------------------------------------------------ env kwargs


def test_env_kwargs_doc_lists_every_constructor_kwarg() -> None:
    from rfc_gym.envs.humanoid_env import RFCHumanoidEnv

    text = (REPO / "docs" / "env_kwargs.md").read_text(encoding="utf-8")
    documented = set(re.findall(r"^\| `([a-z_]+)`", text, re.MULTILINE))
    params = set(inspect.signature(RFCHumanoidEnv.__init__).parameters) - {"self"}
    assert params <= documented, f"kwargs missing from docs/env_kwargs.md: {sorted(params - documented)}"
    assert documented <= params, f"docs/env_kwargs.md lists kwargs the env lacks: {sorted(documented - params)}"


# ------------------------------------------------------------------------------ names


def _resolve(name: str) -> object:
    import importlib

    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(name)


def test_documented_python_names_exist() -> None:
    names: set[str] = set()
    for path in group_files("docs"):
        names |= set(re.findall(r"\brfc_gym(?:\.[A-Za-z_][A-Za-z0-9_]*)+", path.read_text(encoding="utf-8")))
    missing = []
    for name in sorted(names):
        try:
            _resolve(name)
        except (ImportError, AttributeError):
            missing.append(name)
    assert not missing, f"the documents name Python objects that do not exist: {missing}"
