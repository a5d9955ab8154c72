"""Every code block of the README (and of the guide pages in docs/) is checked, and every relative link
resolves, so the guide cannot drift from the code.

- ```python blocks run; the ```toml block loads as a patient file;
- ```sh / ```bash / ```console blocks: every `lvadcore ...` (`.venv/bin/lvadcore`, `python -m
  lvadcore`) command names a subcommand of `lvadcore.cli.build_parser()`, uses only flags that
  subcommand's parser defines (spelt in full: no argparse abbreviations), and parses (parse_known_args,
  nothing left over; nothing is run); every `make TARGET` names a target of the Makefile; every
  `python path/to/script.py` names a file that exists;
- every relative markdown link of README.md and docs/**/*.md points at a file that exists, and a
  `#fragment` into a markdown file at one of its headings.
"""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
# The guide pages whose shell blocks are current usage, checked like the README's. docs/results/ is a
# journal of commands as they ran (some flags have changed since), so it is not.
GUIDE_PAGES = [README] + [
    ROOT / "docs" / f
    for f in ("cli.md", "estimator.md", "evaluation.md", "reproduce.md", "reliability.md", "benchmarks.md")
]

FENCE = re.compile(r"^```([A-Za-z]*)\n(.*?)^```", flags=re.S | re.M)


def blocks(path: Path, *langs: str) -> list[str]:
    return [body for lang, body in FENCE.findall(path.read_text(encoding="utf-8")) if lang in langs]


def python_blocks() -> list[str]:
    return blocks(README, "python")


def test_readme_has_an_example() -> None:
    assert python_blocks()


def test_readme_example_runs() -> None:
    for block in python_blocks():
        exec(compile(block, str(README), "exec"), {"__name__": "readme"})


def test_readme_toml_example_loads(tmp_path: Path) -> None:
    from lvadcore import Patient

    (toml,) = blocks(README, "toml")
    f = tmp_path / "patient.toml"
    f.write_text(toml)
    assert Patient.from_toml(f).overrides == {"e_es_lvf": 1.2, "r_sa": 1.1}


# ----------------------------------------------------------------------------- shell blocks


def shell_commands(path: Path) -> list[list[str]]:
    """The simple commands of a page's shell blocks, as token lists: continuation lines joined,
    comments, prompts and redirections dropped, pipelines and lists split."""
    out: list[list[str]] = []
    for block in blocks(path, "sh", "bash", "console", "shell"):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"^\s*\$ ", "", line)
            lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
            lexer.whitespace_split = True
            words: list[str] = []
            for tok in lexer:
                if tok in {"|", "||", "&&", ";", "&"}:
                    out.append(words)
                    words = []
                elif tok in {">", ">>", "<", "2>"}:
                    next(lexer, None)  # the file it redirects to
                else:
                    words.append(tok)
            out.append(words)
    return [w for w in out if w]


def lvadcore_args(words: list[str]) -> list[str] | None:
    """The arguments after `lvadcore` of a command line that runs the CLI, else None."""
    if Path(words[0]).name == "lvadcore":
        return words[1:]
    if len(words) >= 3 and Path(words[0]).name.startswith("python") and words[1:3] == ["-m", "lvadcore"]:
        return words[3:]
    return None


def commands_of(kind: str) -> list[tuple[str, list[str]]]:
    found = []
    for page in GUIDE_PAGES:
        for words in shell_commands(page):
            args = lvadcore_args(words)
            if kind == "lvadcore" and args is not None:
                found.append((f"{page.name}: {' '.join(words)}", args))
            elif kind == "make" and words[0] == "make":
                found.append((f"{page.name}: {' '.join(words)}", words[1:]))
            elif kind == "script" and Path(words[0]).name.startswith("python") and len(words) > 1:
                if words[1].endswith(".py"):
                    found.append((f"{page.name}: {' '.join(words)}", words[1:2]))
    return found


def line_id(value: object) -> str:
    return value if isinstance(value, str) else ""


def subparsers() -> dict[str, argparse.ArgumentParser]:
    from lvadcore.cli import build_parser

    (action,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_the_readme_has_shell_commands() -> None:
    names = {args[0] for _, args in commands_of("lvadcore") if args}
    assert {"simulate", "cohort", "train", "evaluate", "reproduce"} <= names
    assert {"demo", "test"} <= {args[0] for _, args in commands_of("make") if args}


@pytest.mark.parametrize(("line", "args"), commands_of("lvadcore"), ids=line_id)
def test_cli_command_lines_parse(line: str, args: list[str]) -> None:
    parsers = subparsers()
    assert args and args[0] in parsers, f"{line}: no subcommand {args[:1]} (known: {sorted(parsers)})"
    sub = parsers[args[0]]
    rest: list[str] = []
    for tok in args[1:]:
        flag = tok.split("=", 1)[0]
        if flag.startswith("--") and flag not in sub._option_string_actions:
            pytest.fail(f"{line}: `lvadcore {args[0]}` has no flag {flag}")
        rest.append(tok)
    try:
        _, unknown = sub.parse_known_args(rest)
    except SystemExit as e:  # argparse refused the values (it printed why)
        pytest.fail(f"{line}: argparse refused it (exit {e.code})")
    assert not unknown, f"{line}: not accepted: {unknown}"


def make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text(encoding="utf-8")
    return set(re.findall(r"^([A-Za-z0-9_.-]+):(?!=)", text, flags=re.M))


@pytest.mark.parametrize(("line", "args"), commands_of("make"), ids=line_id)
def test_make_targets_exist(line: str, args: list[str]) -> None:
    targets = [a for a in args if not a.startswith("-") and "=" not in a]
    assert targets, f"{line}: no target"
    missing = [t for t in targets if t not in make_targets()]
    assert not missing, f"{line}: no make target {missing}"


@pytest.mark.parametrize(("line", "args"), commands_of("script"), ids=line_id)
def test_python_scripts_exist(line: str, args: list[str]) -> None:
    assert (ROOT / args[0]).is_file(), f"{line}: {args[0]} does not exist"


# ----------------------------------------------------------------------------- links

INLINE_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$", flags=re.M)


def without_fences(text: str) -> str:
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def prose(text: str) -> str:
    """The text without fenced code blocks and inline code spans (no links there)."""
    return re.sub(r"`[^`\n]*`", "", without_fences(text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = without_fences(path.read_text(encoding="utf-8"))
    return {slug(h) for h in re.findall(r"^#{1,6}\s+(.*?)\s*#*\s*$", text, flags=re.M)}


def relative_links(path: Path) -> list[str]:
    text = prose(path.read_text(encoding="utf-8"))
    targets = INLINE_LINK.findall(text) + REFERENCE_DEF.findall(text)
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:", t, flags=re.I)]


def broken_links(path: Path) -> list[str]:
    bad = []
    for target in relative_links(path):
        file_part, _, fragment = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            bad.append(f"{target} (no such file)")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            bad.append(f"{target} (no heading #{fragment} in {dest.name})")
    return bad


def test_readme_links_resolve() -> None:
    assert relative_links(README), "the README links to its docs"
    assert broken_links(README) == []


@pytest.mark.parametrize(
    "page", sorted((ROOT / "docs").rglob("*.md")), ids=lambda p: str(p.relative_to(ROOT))
)
def test_docs_links_resolve(page: Path) -> None:
    assert broken_links(page) == []


def test_slug_matches_github() -> None:
    assert slug("Cohorts: `cohort`") == "cohorts-cohort"
    assert slug("Current figures beside the paper's") == "current-figures-beside-the-papers"
    assert slug("Safety supervisor and impairments (`rust/src/supervisor.rs`)") == (
        "safety-supervisor-and-impairments-rustsrcsupervisorrs"
    )
