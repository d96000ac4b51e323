"""Fuzz test of the ASF/AMC loading path: a few hundred seeded mutations of the real CMU files
(08.asf and the first 200 frames of 90_02.amc: numbers replaced by nan / inf / huge / tiny /
negated values, lines deleted, duplicated or swapped, hierarchy edits, tokens inserted,
truncation) loaded through the public API
(``rfc_gym.mocap.reference.load_reference(amc, skeleton=asf, use_cache=False)``, which reads
both files, builds the MuJoCo humanoid and computes the reference).

Every mutation must end in exactly one of:

* a reference whose arrays (qpos, qvel, body positions and orientations, end effectors, CoM) are
  all finite; or
* a :class:`rfc_gym.mocap.errors.MocapFormatError` that names the mutated file and a line inside
  it (line 0 only for a whole-file problem: empty file, missing section). When the mutation put a
  non-finite number on one line, the error must point at that very line.

Anything else fails the test: another exception type, an error blaming the other file or a line
outside the file, a NaN/inf in the reference, or a case running past :data:`CASE_TIME_LIMIT_S`
(a hang, e.g. a cycle in the skeleton graph; SIGALRM interrupts the Python loop).

Run it alone with ``python tests/mocap/test_fuzz_parsers.py`` to print the table of cases by kind and
outcome (BENCHMARKS.md, "Reliability").
"""

from __future__ import annotations

import collections
import os
import random
import re
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

SHARED = Path("/work/shared/cmu_mocap")
ASF_SRC = SHARED / "subjects" / "08" / "08.asf"
AMC_SRC = SHARED / "subjects" / "90" / "90_02.amc"
SEED = 20261215
#: Frames of 90_02.amc kept (120 Hz): 50 reference frames, enough for velocities and placement.
AMC_FRAMES = 200
#: Wall-clock limit of one case; a correct load takes ~30 ms.
CASE_TIME_LIMIT_S = 10.0
#: Cases per mutation kind (kind → count); 445 in all.
CASES = {
    "asf_number": 90, "amc_number": 80,
    "asf_delete_line": 30, "amc_delete_line": 20,
    "asf_duplicate_line": 20, "amc_duplicate_line": 15,
    "asf_swap_lines": 25, "amc_swap_lines": 15,
    "asf_hierarchy": 60,
    "asf_token": 30, "amc_token": 20,
    "asf_truncate": 20, "amc_truncate": 20,
}
#: Tokens inserted by the "token" kind: keywords out of place, brackets, words, non-ASCII text.
TOKENS = (":bonedata", ":hierarchy", "begin", "end", "(", ")", "(0", "0)", "root", "lfemur", "dof", "limits",
          "x", "1e5", "-", "#", "\ufeff", "é", "\x00", ":DEGREES", "1")
#: Replacements of one number (``NEG`` = the number with its sign flipped).
REPLACEMENTS = ("nan", "NaN", "inf", "-inf", "1e400", "-1e400", "1e300", "-1e300", "1e-300", "0", "-0",
                "1e6", "-1e6", "NEG", "NEG")
NON_FINITE = {"nan", "NaN", "inf", "-inf", "1e400", "-1e400"}
_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![\w.])")


class CaseTimeout(Exception):
    pass


@dataclass
class Case:
    kind: str
    target: str  # "asf" or "amc": the mutated file
    what: str  # human-readable description
    asf: str
    amc: str
    bad_line: int | None = None  # 1-based line given a non-finite number, if any


def base_texts() -> tuple[str, str]:
    asf = ASF_SRC.read_text()
    lines, n = [], 0
    for line in AMC_SRC.read_text().splitlines():
        if line.strip().isdigit():
            n += 1
            if n > AMC_FRAMES:
                break
        lines.append(line)
    return asf, "\n".join(lines) + "\n"


def _content_lines(lines: list[str]) -> list[int]:
    """Indices of lines that are not blank and not comments."""
    return [i for i, text in enumerate(lines) if text.strip() and not text.lstrip().startswith("#")]


def _mutate_number(rng: random.Random, text: str) -> tuple[str, str, int | None]:
    lines = text.splitlines()
    candidates = [i for i in _content_lines(lines) if _NUMBER.search(lines[i])]
    i = rng.choice(candidates)
    matches = list(_NUMBER.finditer(lines[i]))
    m = rng.choice(matches)
    new = rng.choice(REPLACEMENTS)
    if new == "NEG":
        tok = m.group(0)
        new = tok[1:] if tok.startswith("-") else "-" + tok.lstrip("+")
    lines[i] = lines[i][: m.start()] + new + lines[i][m.end():]
    return "\n".join(lines) + "\n", f"line {i + 1}: {m.group(0)!r} → {new!r}", (i + 1 if new in NON_FINITE else None)


def _delete_line(rng: random.Random, text: str) -> tuple[str, str]:
    lines = text.splitlines()
    i = rng.choice(_content_lines(lines))
    what = f"deleted line {i + 1} {lines[i].strip()!r}"
    del lines[i]
    return "\n".join(lines) + "\n", what


def _duplicate_line(rng: random.Random, text: str) -> tuple[str, str]:
    lines = text.splitlines()
    i = rng.choice(_content_lines(lines))
    lines.insert(i, lines[i])
    return "\n".join(lines) + "\n", f"duplicated line {i + 1} {lines[i].strip()!r}"


def _swap_lines(rng: random.Random, text: str) -> tuple[str, str]:
    lines = text.splitlines()
    content = _content_lines(lines)
    i = rng.choice(content)
    # Half of the swaps are with a near line (inside one bone block / frame), half anywhere.
    j = rng.choice([k for k in content if 0 < abs(k - i) <= 3]) if rng.random() < 0.5 else rng.choice(content)
    lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines) + "\n", f"swapped lines {i + 1} and {j + 1}"


def _insert_token(rng: random.Random, text: str) -> tuple[str, str]:
    """A token inserted between two words of a line, or as a line of its own."""
    lines = text.splitlines()
    i = rng.choice(_content_lines(lines))
    tok = rng.choice(TOKENS)
    if rng.random() < 0.3:
        lines.insert(i, tok)
        return "\n".join(lines) + "\n", f"line {tok!r} inserted before line {i + 1}"
    words = lines[i].split()
    j = rng.randrange(0, len(words) + 1)
    lines[i] = " ".join(words[:j] + [tok] + words[j:])
    return "\n".join(lines) + "\n", f"{tok!r} inserted into line {i + 1} at word {j}"


def _truncate(rng: random.Random, text: str) -> tuple[str, str]:
    cut = rng.randrange(0, len(text))
    return text[:cut], f"truncated at character {cut} of {len(text)}"


def _hierarchy(rng: random.Random, text: str) -> tuple[str, str]:
    """One edit of the ``:hierarchy`` block of an ASF."""
    lines = text.splitlines()
    start = next(i for i, text in enumerate(lines) if text.strip() == ":hierarchy")
    begin = start + 1
    end = next(i for i in range(begin + 1, len(lines)) if lines[i].strip() == "end")
    rows = list(range(begin + 1, end))
    parent_of = {}
    for r in rows:
        tok = lines[r].split()
        for kid in tok[1:]:
            parent_of[kid] = (r, tok[0])
    bones = sorted(parent_of)

    def row_of(name: str) -> int | None:
        return next((r for r in rows if lines[r].split()[0] == name), None)

    def descendants(name: str) -> list[str]:
        out, stack = [], [name]
        while stack:
            n = stack.pop()
            r = row_of(n)
            kids = lines[r].split()[1:] if r is not None else []
            out += kids
            stack += kids
        return out

    def remove_child(name: str) -> None:
        r, _ = parent_of[name]
        tok = lines[r].split()
        tok.remove(name)
        lines[r] = "    " + " ".join(tok)

    def add_child(parent: str, kid: str) -> None:
        r = row_of(parent)
        if r is None:
            lines.insert(end, f"    {parent} {kid}")
        else:
            lines[r] = lines[r] + f" {kid}"

    op = rng.choice(["two_parents", "root_child", "cycle", "move", "orphan", "unknown", "self", "no_end", "empty_row"])
    if op == "two_parents":
        kid = rng.choice(bones)
        other = rng.choice([b for b in ["root"] + bones if b not in (parent_of[kid][1], kid)])
        add_child(other, kid)
        what = f"{kid} also a child of {other}"
    elif op == "root_child":
        host = rng.choice(bones)
        add_child(host, "root")
        what = f"root a child of {host}"
    elif op == "cycle":
        # Detach a bone with descendants and hang it under one of them: a cycle off the root.
        name = rng.choice([b for b in bones if descendants(b)])
        below = rng.choice(descendants(name))
        remove_child(name)
        add_child(below, name)
        what = f"{name} moved under its descendant {below} (cycle)"
    elif op == "move":
        # A valid tree: a bone under another bone that is not its descendant.
        name = rng.choice(bones)
        banned = set(descendants(name)) | {name, parent_of[name][1]}
        new_parent = rng.choice([b for b in ["root"] + bones if b not in banned])
        remove_child(name)
        add_child(new_parent, name)
        what = f"{name} moved under {new_parent}"
    elif op == "orphan":
        name = rng.choice(bones)
        remove_child(name)
        what = f"{name} removed from the hierarchy"
    elif op == "unknown":
        host = rng.choice(["root"] + bones)
        add_child(host, "lwing")
        what = f"unknown bone lwing under {host}"
    elif op == "self":
        name = rng.choice([b for b in bones if row_of(b) is not None])
        add_child(name, name)
        what = f"{name} its own child"
    elif op == "no_end":
        del lines[end]
        what = "hierarchy 'end' removed"
    else:
        r = rng.choice(rows)
        lines[r] = "    " + lines[r].split()[0]
        what = f"children of {lines[r].strip()} removed"
    return "\n".join(lines) + "\n", f"hierarchy {op}: {what}"


def make_cases(seed: int = SEED) -> list[Case]:
    asf, amc = base_texts()
    rng = random.Random(seed)
    cases: list[Case] = []
    for kind, count in CASES.items():
        target = kind.split("_", 1)[0]
        for _ in range(count):
            src = asf if target == "asf" else amc
            bad = None
            if kind.endswith("_number"):
                text, what, bad = _mutate_number(rng, src)
            elif kind.endswith("_delete_line"):
                text, what = _delete_line(rng, src)
            elif kind.endswith("_duplicate_line"):
                text, what = _duplicate_line(rng, src)
            elif kind.endswith("_swap_lines"):
                text, what = _swap_lines(rng, src)
            elif kind.endswith("_truncate"):
                text, what = _truncate(rng, src)
            elif kind.endswith("_token"):
                text, what = _insert_token(rng, src)
            else:
                text, what = _hierarchy(rng, src)
            cases.append(Case(kind, target, what, text if target == "asf" else asf, text if target == "amc" else amc, bad))
    return cases


def _on_alarm(signum, frame):
    raise CaseTimeout()


def run_case(case: Case, folder: Path) -> tuple[str, str | None]:
    """Load one case; returns (outcome, failure or None). Outcomes: "loaded", "MocapFormatError",
    "timeout", or an exception type name."""
    from rfc_gym.mocap.errors import MocapFormatError
    from rfc_gym.mocap.reference import load_reference

    folder.mkdir(parents=True, exist_ok=True)
    asf_path, amc_path = folder / "08.asf", folder / "90_02.amc"
    asf_path.write_text(case.asf)
    amc_path.write_text(case.amc)
    mutated = asf_path if case.target == "asf" else amc_path
    n_lines = len((case.asf if case.target == "asf" else case.amc).splitlines())
    # SIGALRM interrupts a Python loop between bytecodes (what a hang in the parsers would be).
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("the per-case time limit needs SIGALRM, i.e. the main thread")
    old = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, CASE_TIME_LIMIT_S)
    try:
        ref = load_reference(str(amc_path), skeleton=str(asf_path), use_cache=False)
    except CaseTimeout:
        return "timeout", f"no result after {CASE_TIME_LIMIT_S:g} s (a hang)"
    except MocapFormatError as err:
        signal.setitimer(signal.ITIMER_REAL, 0)
        if err.path != str(mutated):
            return "MocapFormatError", f"blames {err.path}, not the mutated {mutated.name}: {err}"
        if not 0 <= err.line <= n_lines:
            return "MocapFormatError", f"line {err.line} outside the file's {n_lines} lines: {err}"
        if err.line == 0 and not re.search(r"empty|missing|no frames", err.problem):
            return "MocapFormatError", f"no line for a problem that has one: {err}"
        if err.line > 0 and not str(err).startswith(f"{mutated}:{err.line}: "):
            return "MocapFormatError", f"message does not start with file:line: {err}"
        if case.bad_line is not None and err.line != case.bad_line:
            return "MocapFormatError", f"non-finite number on line {case.bad_line}, error at line {err.line}: {err}"
        return "MocapFormatError", None
    except Exception as exc:  # noqa: BLE001 - any other type is what the test exists to catch
        signal.setitimer(signal.ITIMER_REAL, 0)
        return type(exc).__name__, f"{type(exc).__name__}: {exc}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    arrays = {k: getattr(ref, k) for k in ("qpos", "qvel", "body_pos", "body_quat", "ee_pos", "com")}
    bad = [k for k, v in arrays.items() if not np.isfinite(v).all()]
    if bad:
        return "loaded", f"reference has non-finite {', '.join(bad)}"
    if ref.num_frames < 1:
        return "loaded", "reference has no frames"
    if case.bad_line is not None:
        # A non-finite number the loader accepted: only legal as an unbounded side of ASF limits
        # ('(-inf 30)': "inf" spelled out, on the right side) or in a field nothing reads (':version').
        line = (case.asf if case.target == "asf" else case.amc).splitlines()[case.bad_line - 1]
        unbounded = case.target == "asf" and re.search(r"\(\s*-inf\s|\s(?:\+)?inf\s*\)", line)
        if not (unbounded or line.strip().startswith(":version")):
            return "loaded", f"accepted the non-finite number on line {case.bad_line} {line.strip()!r}"
    return "loaded", None


def run_all(folder: Path, seed: int = SEED) -> tuple[collections.Counter, list[str], float]:
    counts: collections.Counter = collections.Counter()
    failures: list[str] = []
    t0 = time.perf_counter()
    for k, case in enumerate(make_cases(seed)):
        outcome, failure = run_case(case, folder)
        counts[(case.kind, outcome if failure is None else f"FAIL {outcome}")] += 1
        if failure is not None:
            failures.append(f"case {k} [{case.kind}] {case.what}: {failure}")
    return counts, failures, time.perf_counter() - t0


@pytest.fixture()
def data_env(monkeypatch):
    if not (ASF_SRC.is_file() and AMC_SRC.is_file()):
        pytest.skip("CMU files of /work/shared not available")
    monkeypatch.setenv("RFC_GYM_DATA_DIR", str(SHARED))
    monkeypatch.setenv("RFC_GYM_OFFLINE", "1")


def test_base_files_load(data_env, tmp_path):
    """The unmutated files load (else every mutation would be 'rejected' for nothing)."""
    asf, amc = base_texts()
    assert run_case(Case("none", "amc", "unmutated", asf, amc), tmp_path) == ("loaded", None)


def test_the_harness_catches_hangs_nans_and_foreign_errors(data_env, tmp_path, monkeypatch):
    """The checks themselves work: a loader that hangs, returns NaN, raises another type, or
    blames the wrong line is reported as a failure (so the fuzz test cannot pass by accident)."""
    import dataclasses

    import rfc_gym.mocap.reference as reference
    from rfc_gym.mocap.errors import MocapFormatError

    asf, amc = base_texts()
    real = reference.load_reference
    good = real(str(AMC_SRC), skeleton=str(ASF_SRC), use_cache=False)

    def hang(*a, **k):
        while True:
            pass

    def nan(*a, **k):
        qpos = good.qpos.copy()
        qpos[3, 9] = np.nan
        return dataclasses.replace(good, qpos=qpos)

    def foreign(*a, **k):
        raise IndexError("list index out of range")

    def wrong_line(amc_path, skeleton, use_cache):
        raise MocapFormatError(amc_path, 7, "made up")

    monkeypatch.setattr(sys.modules[__name__], "CASE_TIME_LIMIT_S", 0.5)
    case = Case("t", "amc", "bad number", asf, amc, bad_line=12)
    for fake, outcome in ((hang, "timeout"), (nan, "loaded"), (foreign, "IndexError"), (wrong_line, "MocapFormatError")):
        monkeypatch.setattr(reference, "load_reference", fake)
        got, failure = run_case(case, tmp_path)
        assert got == outcome and failure is not None, (fake.__name__, got, failure)


def test_mutations_hang_never_and_fail_cleanly(data_env, tmp_path):
    counts, failures, seconds = run_all(tmp_path)
    total = sum(counts.values())
    assert total == sum(CASES.values())
    loaded = sum(n for (kind, out), n in counts.items() if out == "loaded")
    rejected = sum(n for (kind, out), n in counts.items() if out == "MocapFormatError")
    assert not failures, f"{len(failures)} of {total} cases failed:\n" + "\n".join(failures[:25])
    # Both outcomes occur: the mutations reach the checks, and the checks do not refuse everything.
    assert loaded > 20 and rejected > 100, counts


def _print_table() -> None:
    import tempfile

    os.environ.setdefault("RFC_GYM_DATA_DIR", str(SHARED))
    os.environ.setdefault("RFC_GYM_OFFLINE", "1")
    with tempfile.TemporaryDirectory() as tmp:
        counts, failures, seconds = run_all(Path(tmp))
    outcomes = sorted({o for _, o in counts})
    print(f"{sum(counts.values())} cases, seed {SEED}, {seconds:.1f} s")
    print("| kind | cases | " + " | ".join(outcomes) + " |")
    print("|---|---:|" + "---:|" * len(outcomes))
    for kind in CASES:
        row = [counts.get((kind, o), 0) for o in outcomes]
        print(f"| {kind} | {sum(row)} | " + " | ".join(str(v) for v in row) + " |")
    for f in failures[:40]:
        print(f)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    _print_table()
