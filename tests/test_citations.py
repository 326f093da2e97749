"""Every reference to a file or a documentation section in the repository resolves.

The checker reads every ``.py``, ``.md`` and ``.toml`` file of the repository (not ``.venv``,
``.git`` or any other hidden folder, not ``runs/``, ``build/``, ``dist/``, ``shared/``); of a
Python file it reads only the prose: comments and string literals, except a literal that is
nothing but one file name (``"README.md"`` is a value the code uses, not a citation). It finds

- file references: ``docs/METHOD.md``, ``acquisition/coarse/model.py``, ``configs/pillow.toml``, a
  bare Markdown file name; each must exist relative to the repository root or to the citing file's
  folder, and inside the repository (``../shared/design/METHOD.md`` does not count). ``.py``
  and ``.toml`` names count only with a folder (a bare ``conftest.py`` is ambiguous);
- folders under ``docs/`` (``docs/results/cut``): they must exist;
- section references after a Markdown file: ``docs/METHOD.md §5``, ``§5.2``, ``§3-§5``,
  ``§3, §5``, the number form ``METHOD.md 5``, and a quoted heading
  ``docs/INTERFACES.md "Stamps"``: the number must start a heading of that file (``## §5 ...``,
  ``## 5. ...``), the quoted text must occur in one of its headings;
- a bare ``§N`` in a Markdown file is a section of that file; in Python and TOML files it must
  say whose section it is (``docs/X.md §N`` or ``paper §N``);
- ``paper §N`` (and ``paper N.M``): N must be a section of the paper (1-8, 4.1-4.4, 6.1-6.6);
- a document named without its path (``ARCHITECTURE``, ``INTERFACES``, ``METHOD 5``) is
  reported: say which file.

``CHANGELOG.md`` is history (names of their time, some removed since) and this file holds
deliberately broken citations in its own tests: both are not scanned.
"""

from __future__ import annotations

import functools
import io
import os
import re
import tokenize
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED_SUFFIXES = (".py", ".md", ".toml")
SKIPPED_DIRS = {"runs", "build", "dist", "shared", "__pycache__", "node_modules"}
#: Not scanned: history keeps the names of its time, and this file's tests cite broken things.
NOT_SCANNED = {"CHANGELOG.md", "tests/test_citations.py"}
#: Sections of the paper (the citations say ``paper §N``).
PAPER_SECTIONS = {"1", "2", "3", "4", "4.1", "4.2", "4.3", "4.4", "5", "6", "6.1", "6.2", "6.3", "6.4",
                  "6.5", "6.6", "7", "8"}
#: Documents that must be cited with their path.
#: File names that stand for a kind of file, not one file: each experiment's hand-written
#: reading is docs/results/<name>/READING.md.
GENERIC_NAMES = ("READING.md",)
DOCUMENT_NAMES = ("METHOD", "ARCHITECTURE", "INTERFACES", "DATABASE", "RELIABILITY", "STACK", "CHANGELOG")

_NUMBER = r"\d+(?:\.\d+)*"
_PATH = re.compile(r"(?<![\w./\-])((?:\.{1,2}/)*(?:[\w.\-]+/)*[\w.\-]+\.(?:md|py|toml))(?![\w/\-])")
_DOCS_DIR = re.compile(r"(?<![\w./\-])(docs/(?:[\w.\-]+/)*[\w.\-]*)")
# what may follow a Markdown path: a section number or list, the number form, a quoted heading
_SECTIONS_AFTER = re.compile(
    rf"(?P<signed>\s*,?\s*(?:section\s+)?§\s*{_NUMBER}(?:\s*(?:[-–]|,|and)\s*§\s*{_NUMBER}|\s*[-–]\s*{_NUMBER})*)"
    rf"|[ \t]+(?P<number>{_NUMBER}(?:[ \t]*[-–][ \t]*{_NUMBER})?)(?![\w.%/]|[ \t]*(?:mm|cm|m|s|ms|us|µs|%)\b)"
)
_QUOTED_AFTER = re.compile(r"(?:,\s*|\s+)(?:section\s+)?\"(?P<quoted>[^\"\n]{1,80})\"")
_SECTION_SIGN = re.compile(rf"§\s*({_NUMBER})")
_PAPER_NUMBER = re.compile(r"\bpaper(?:'s)?\s+(\d\.\d)(?![\d.]|\s*(?:ms|s|us|µs|mm)\b)", re.IGNORECASE)
_BARE_NAME = re.compile(
    r"(?<![\w/.\-])(" + "|".join(re.escape(n) for n in DOCUMENT_NAMES) + r")(?![\w\-]|\.md|\.\d)"
)
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_HEADING_NUMBER = re.compile(rf"^§?\s*({_NUMBER})(?=[\s.:)]|$)")


@dataclass(frozen=True)
class Problem:
    """One reference that does not resolve."""

    path: str
    line: int
    reference: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.reference!r}: {self.reason}"


def source_files(root: Path) -> list[Path]:
    """Every scanned file below ``root``, sorted."""
    out = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and d not in SKIPPED_DIRS
                         and not d.endswith(".egg-info"))
        for name in sorted(files):
            path = Path(folder) / name
            if path.suffix in SCANNED_SUFFIXES and path.relative_to(root).as_posix() not in NOT_SCANNED:
                out.append(path)
    return out


def prose(path: Path, text: str) -> list[tuple[int, str]]:
    """The parts of a file that are prose, as (first line, text).

    Markdown and TOML: the whole text. Python: comments and string literals, except literals
    that are exactly one file name (values of the code).
    """
    if path.suffix != ".py":
        return [(1, text)]
    parts = []
    kinds = {tokenize.COMMENT, tokenize.STRING}
    if hasattr(tokenize, "FSTRING_MIDDLE"):
        kinds.add(tokenize.FSTRING_MIDDLE)
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type not in kinds:
            continue
        if tok.type == tokenize.STRING and _is_a_file_name(tok.string):
            continue
        parts.append((tok.start[0], tok.string))
    return parts


def _is_a_file_name(literal: str) -> bool:
    body = re.sub(r"^[rRbBuUfF]*('''|\"\"\"|'|\")", "", literal)
    body = re.sub(r"('''|\"\"\"|'|\")$", "", body)
    return _PATH.fullmatch(body.strip()) is not None


def headings(path: Path) -> list[str]:
    """The heading texts of a Markdown file (outside fenced code), backticks removed."""
    stat = path.stat()
    return list(_headings(str(path), stat.st_mtime_ns, stat.st_size))


@functools.lru_cache(maxsize=256)
def _headings(path: str, mtime_ns: int, size: int) -> tuple[str, ...]:
    out, fenced = [], False
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        m = None if fenced else _HEADING.match(line)
        if m:
            out.append(m.group(2).replace("`", ""))
    return tuple(out)


def heading_numbers(path: Path) -> set[str]:
    """Section numbers that start a heading (``## §5 ...``, ``### 5.2. ...``)."""
    found = set()
    for text in headings(path):
        m = _HEADING_NUMBER.match(text)
        if m:
            found.add(m.group(1))
    return found


def resolve(reference: str, citing: Path, root: Path) -> Path | None:
    """The file or folder a reference names, relative to the root or the citing folder; None
    if neither exists inside the repository."""
    root = root.resolve()
    for base in (root, citing.parent):
        target = Path(os.path.normpath(base / reference))
        try:
            target.relative_to(root)
        except ValueError:
            continue
        if target.exists():
            return target
    return None


def _section_numbers(spec: str) -> list[str]:
    return re.findall(_NUMBER, spec)


def check_text(text: str, citing: Path, root: Path = ROOT, *, first_line: int = 1,
               seen: list[str] | None = None) -> list[Problem]:
    """Problems of the references in ``text``, a piece of prose of the file ``citing``; every
    file or section reference that resolves is appended to ``seen``."""
    rel = (citing.resolve().relative_to(root.resolve()).as_posix() if citing.is_absolute()
           else citing.as_posix())
    citing = citing if citing.is_absolute() else root / citing
    problems: list[Problem] = []
    claimed: set[int] = set()  # positions of § signs already checked as part of a reference

    def report(pos: int, reference: str, reason: str) -> None:
        problems.append(Problem(rel, first_line + text.count("\n", 0, pos), reference, reason))

    for m in _PATH.finditer(text):
        name = m.group(1)
        if name.endswith((".py", ".toml")) and "/" not in name:
            continue
        if name in GENERIC_NAMES or "NAME" in name.split("/")[-1]:
            continue  # the name of a kind of file (every docs/results/<name>/ has a READING.md)
        target = resolve(name, citing, root)
        if target is None:
            report(m.start(1), name, "no such file in the repository")
            continue
        if seen is not None:
            seen.append(name)
        if target.suffix != ".md":
            continue
        after = text[m.end(1):]
        sec = _SECTIONS_AFTER.match(after)
        if sec:
            spec = sec.group(0)
            for k, ch in enumerate(sec.group(0)):
                if ch == "§":
                    claimed.add(m.end(1) + k)
            known = heading_numbers(target)
            for number in _section_numbers(spec):
                if number not in known:
                    report(m.start(1), f"{name} §{number}", f"no heading numbered {number} in {name}")
                elif seen is not None:
                    seen.append(f"{name} §{number}")
            continue
        quoted = _QUOTED_AFTER.match(after)
        if quoted:
            wanted = quoted.group("quoted").replace("`", "").lower()
            if not any(wanted in h.lower() for h in headings(target)):
                report(m.start(1), f'{name} "{quoted.group("quoted")}"', f"no heading of {name} contains it")

    for m in _DOCS_DIR.finditer(text):
        name = m.group(1).rstrip(".")
        if name.endswith(SCANNED_SUFFIXES):
            continue  # a file, checked above
        if resolve(name, citing, root) is None:
            report(m.start(1), name, "no such folder or file in the repository")

    for m in _SECTION_SIGN.finditer(text):
        if m.start() in claimed:
            continue
        number = m.group(1)
        line_start = text.rfind("\n", 0, m.start()) + 1
        if citing.suffix == ".md" and text.startswith("#", line_start):
            continue  # a heading defines its number
        before = text[max(0, m.start() - 40):m.start()].lower()
        before = before[max(before.rfind("\n\n"), before.rfind("\n#")) + 1:]  # this paragraph only
        if "paper" in before:
            if number not in PAPER_SECTIONS:
                report(m.start(), f"paper §{number}", "the paper has no such section")
        elif citing.suffix == ".md":
            if number not in heading_numbers(citing):
                report(m.start(), f"§{number}", f"no heading numbered {number} in this file")
        else:
            report(m.start(), f"§{number}", "whose section? write docs/<FILE>.md §N or paper §N")

    for m in _PAPER_NUMBER.finditer(text):
        if m.group(1) not in PAPER_SECTIONS:
            report(m.start(1), m.group(0), "the paper has no such section")

    for m in _BARE_NAME.finditer(text):
        report(m.start(1), m.group(1), "a document named without its path: write docs/<FILE>.md")
    return problems


def check_file(path: Path, root: Path = ROOT, *, seen: list[str] | None = None) -> list[Problem]:
    """Problems of every reference in one file's prose."""
    text = path.read_text(encoding="utf-8")
    problems = []
    for line, part in prose(path, text):
        problems += check_text(part, path, root, first_line=line, seen=seen)
    return problems


def check_repository(root: Path = ROOT, *, seen: list[str] | None = None) -> list[Problem]:
    """Problems of every reference in the repository."""
    problems = []
    for path in source_files(root):
        problems += check_file(path, root, seen=seen)
    return problems


# -- tests -----------------------------------------------------------------------------------


def test_every_citation_in_the_repository_resolves():
    seen: list[str] = []
    problems = check_repository(ROOT, seen=seen)
    assert not problems, f"{len(problems)} unresolved references:\n" + "\n".join(map(str, problems))
    # the scan finds the citations it is meant to check (a pattern that matched nothing would pass)
    method_sections = [r for r in seen if r.startswith("docs/METHOD.md §")]
    assert len(method_sections) >= 60, len(method_sections)
    assert "docs/ARCHITECTURE.md §8.4" in seen and "acquisition/coarse/model.py" in seen


def test_the_scan_covers_code_docs_and_configs():
    names = {p.relative_to(ROOT).as_posix() for p in source_files(ROOT)}
    assert {"docs/METHOD.md", "docs/ARCHITECTURE.md", "README.md", "descriptors/_frame.py",
            "configs/pillow.toml"} <= names
    assert "CHANGELOG.md" not in names and not any(n.startswith(".venv/") for n in names)


def _tiny_repository(root: Path) -> Path:
    """docs/A.md with numbered and named headings, and an empty module."""
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "results").mkdir()
    (root / "docs" / "A.md").write_text("# A\n\n## §1 First\n\n### §1.2 Detail\n\n## 2. Second\n\n"
                                        "## Stamps (grid)\n\n```\n## §9 not a heading\n```\n")
    (root / "pkg").mkdir()
    (root / "pkg" / "mod.py").write_text("")
    return root


def _reported(problems, *fragments):
    text = "\n".join(map(str, problems))
    return all(f in text for f in fragments)


def test_a_missing_file_is_reported(tmp_path):
    root = _tiny_repository(tmp_path)
    problems = check_text("see docs/B.md and pkg/gone.py, not pkg/mod.py", root / "docs" / "A.md", root)
    assert _reported(problems, "'docs/B.md'", "'pkg/gone.py'")
    assert len(problems) == 2


def test_a_missing_section_is_reported_and_existing_ones_are_not(tmp_path):
    root = _tiny_repository(tmp_path)
    citing = root / "pkg" / "notes.md"
    ok = "docs/A.md §1, docs/A.md §1.2, docs/A.md §1-§2, docs/A.md §1, §2, docs/A.md 2, docs/A.md \"Stamps\""
    assert check_text(ok, citing, root) == []
    problems = check_text("docs/A.md §3 and docs/A.md §1.3 and docs/A.md §9", citing, root)
    assert _reported(problems, "docs/A.md §3", "docs/A.md §1.3", "docs/A.md §9")  # §9 is in a code fence
    assert _reported(check_text("docs/A.md 7", citing, root), "no heading numbered 7")
    assert _reported(check_text('docs/A.md "Runtime"', citing, root), "no heading of docs/A.md contains it")


def test_the_legacy_form_without_a_folder_is_reported(tmp_path):
    """`METHOD.md 5` in a module: there is no METHOD.md beside it or at the root."""
    root = _tiny_repository(tmp_path)
    problems = check_text("(METHOD.md 5, paper eq. 3)", root / "pkg" / "mod.py", root)
    assert _reported(problems, "'METHOD.md'", "no such file")


def test_a_file_outside_the_repository_does_not_count(tmp_path):
    root = _tiny_repository(tmp_path / "repo")
    (tmp_path / "shared").mkdir()
    (tmp_path / "shared" / "M.md").write_text("# M\n")
    assert _reported(check_text("`../shared/M.md`", root / "docs" / "A.md", root), "'../shared/M.md'")


def test_bare_sections_paper_sections_and_bare_names(tmp_path):
    root = _tiny_repository(tmp_path)
    doc = root / "docs" / "A.md"
    assert check_text("as §1.2 shows (paper §4.4, the paper's 6.1)", doc, root) == []
    assert _reported(check_text("as §5 shows", doc, root), "'§5'", "in this file")
    assert _reported(check_text("(paper §9)", doc, root), "the paper has no such section")
    assert _reported(check_text("see §2 above", root / "pkg" / "mod.py", root), "whose section?")
    assert _reported(check_text("rule (INTERFACES) and METHOD 5", doc, root), "'INTERFACES'", "'METHOD'")


def test_python_files_are_read_for_prose_only(tmp_path):
    root = _tiny_repository(tmp_path)
    source = root / "pkg" / "cites.py"
    value = "NOTE" + "S.md"  # a file name the code uses (built here so this file cites nothing)
    source.write_text(f'"""Module; see docs/B.md."""\nPATH = "{value}"  # but docs/A.md §7 here\n'
                      'name = f"{stem}.md"\n')
    problems = check_file(source, root)
    assert _reported(problems, "cites.py:1: 'docs/B.md'", "cites.py:2: 'docs/A.md §7'")
    assert len(problems) == 2  # the literal file name and the f-string are code, not citations


def test_folders_under_docs_must_exist(tmp_path):
    root = _tiny_repository(tmp_path)
    doc = root / "docs" / "A.md"
    assert check_text("in docs/results/ and docs/results.", doc, root) == []
    assert _reported(check_text("in docs/results/cut", doc, root), "'docs/results/cut'")
