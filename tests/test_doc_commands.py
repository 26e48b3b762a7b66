"""Every ``hoprep ...`` / ``hoeval ...`` / ``hogsdf ...`` command line in README.md and docs/*.md parses.

The lines are parsed with the real argument parsers (``cli.hoprep_main.build_parser``,
``cli.hoeval_main.build_parser``, ``cli.hogsdf_main.build_parser``), so a renamed or removed
option breaks this test, not a reader's first command. Checked: every line of a fenced code
block that starts with ``hoprep``, ``hoeval`` or ``hogsdf`` (``\\`` continuations joined,
``&&`` / ``;`` chains split, ``#`` comments dropped) and every inline code span that starts
so and passes an option (``--``); an inline span may leave out required arguments (prose
names the options it talks about), but every option it names must exist and take the value
it shows.
Usage synopses are read as the simplest call they describe: ``[...]`` optional parts kept,
the first of ``a|b`` alternatives, ``...`` dropped, numeric placeholders (``N``, ``K/N``)
given a number.
"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from cli import hoeval_main, hogsdf_main, hoprep_main

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
PARSERS = {"hoprep": hoprep_main.build_parser, "hoeval": hoeval_main.build_parser,
           "hogsdf": hogsdf_main.build_parser}
# placeholders standing for numbers in synopses
NUMBERS = {"N": "1", "S": "0", "W": "1", "K/N": "0/2", "M": "1", "K": "1"}
_FENCE = re.compile(r"^\s*(```|~~~)")
_INLINE = re.compile(r"`((?:hoprep|hoeval|hogsdf) [^`]*)`", re.S)


def _fenced(text: str) -> list[tuple[int, str]]:
    lines, out, inside, start, buf = text.splitlines(), [], False, 0, ""
    for n, line in enumerate(lines, 1):
        if _FENCE.match(line):
            inside, buf = not inside, ""
            continue
        if not inside:
            continue
        stripped = line.strip()
        if stripped.startswith("$ "):
            stripped = stripped[2:]
        if not buf and not stripped.startswith(("hoprep ", "hoeval ", "hogsdf ")) \
                and not any(f"&& {p} " in stripped for p in PARSERS):
            continue
        if not buf:
            start = n
        if stripped.endswith("\\"):
            buf += stripped[:-1] + " "
            continue
        out.append((start, buf + stripped))
        buf = ""
    return out


def _inline(text: str) -> list[tuple[int, str]]:
    out = []
    for m in _INLINE.finditer(text):
        if "--" in m.group(1):
            out.append((text.count("\n", 0, m.start()) + 1, " ".join(m.group(1).split())))
    return out


def _commands(line: str) -> list[list[str]]:
    """The hoprep / hoeval / hogsdf invocations of one shell line, as argument lists."""
    line = line.replace("\\|", "|")
    line = re.sub(r"\[([^\[\]]*)\]", r"\1", re.sub(r"\[([^\[\]]*)\]", r"\1", line))  # optional parts
    try:
        tokens = shlex.split(line, comments=True)
    except ValueError:
        tokens = line.split()
    cmds, cur = [], None
    for tok in tokens:
        if tok in ("&&", ";", "||"):
            cur = None
            continue
        if cur is None:
            if tok in PARSERS:
                cur = [tok]
                cmds.append(cur)
            continue
        if tok in ("...", "…") or tok.startswith(">"):
            continue
        tok = tok.rstrip(".") if tok.endswith("...") else tok
        if "|" in tok and not tok.startswith("|"):
            tok = tok.split("|")[0]
        cur.append(NUMBERS.get(tok, tok))
    return cmds


def _cases():
    cases = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        for full, found in ((True, _fenced(text)), (False, _inline(text))):
            for n, line in found:
                for argv in _commands(line):
                    if len(argv) > 1:
                        cases.append(pytest.param(argv, full, id=f"{doc.relative_to(REPO)}:{n}:{' '.join(argv[:3])}"))
    return cases


CASES = _cases()


def test_the_docs_have_command_lines():
    readme = [c for c in CASES if c.id.startswith("README.md")]
    assert len(CASES) > 30 and len(readme) >= 5
    # the real-data section names the real-data options
    text = " ".join(" ".join(c.values[0]) for c in readme)
    for flag in ("--shapenet-root", "--split-file", "--setup", "--mano-root"):
        assert flag in text, flag


@pytest.mark.parametrize("argv, full", CASES)
def test_doc_command_parses(argv, full):
    parser = PARSERS[argv[0]]()
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = parser.parse_args(argv[1:])
        except SystemExit as exc:
            partial = not full and "the following arguments are required" in err.getvalue()
            if exc.code not in (0, None) and not partial:  # --help / --version exit 0
                pytest.fail(f"{' '.join(argv)}\n{err.getvalue().strip()}")
            return
    assert getattr(args, "_run", None) is not None, f"{' '.join(argv)}: no subcommand"
