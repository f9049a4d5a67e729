"""Every documented command runs as written and prints what the docs say it prints.

* A fenced block in README.md or docs/*.md whose first line starts with ``$ trackdesigner``
  is a transcript: the command is run through the real CLI entry point (in a temporary
  folder) and each documented line is compared with the printed line that has the same
  words, its numbers within 20 % (timing figures exempt; the rule is
  ``docs/update_figures.py``'s).
* Every ``trackdesigner ...`` command line in those docs, in a block or an inline code span,
  is parsed by the CLI's own parser, so a documented flag that no longer exists fails here.

``python docs/update_figures.py`` rewrites the transcripts from a fresh run.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.doc_support import REPO, load_update_figures
from trackdesigner.cli import build_parser

U = load_update_figures()
TRANSCRIPTS = U.transcripts()
COMMAND_LINES = U.command_lines()
# Flags written in inline code that belong to a script, not to the trackdesigner command.
SCRIPT_FLAGS = {"--case": "benchmarks/bench_robust_sweeps.py",
                "--corpus": "benchmarks/bench_crossim.py",
                "--attitude": "benchmarks/bench_crossim.py"}


def test_the_docs_have_transcripts_and_command_lines() -> None:
    where = {t.where.split(":")[0] for t in TRANSCRIPTS}
    assert "README.md" in where
    assert {("solve",), ("simulate", "--speed", "6")} <= {t.argv for t in TRANSCRIPTS}
    assert len(COMMAND_LINES) >= 20
    assert any(c.synopsis for c in COMMAND_LINES) and any(not c.synopsis for c in COMMAND_LINES)


@pytest.mark.parametrize("transcript", TRANSCRIPTS, ids=lambda t: f"{t.where} {' '.join(t.argv)}")
def test_transcript_prints_what_the_doc_shows(transcript: object) -> None:
    run = U.run_cli(transcript.argv)  # type: ignore[attr-defined]
    assert run.returncode == 0, run.stderr
    problems, _matched = U.match_transcript(transcript, run.stdout)
    assert not problems, "\n".join(problems) + "\n(python docs/update_figures.py rewrites them)"


@pytest.mark.parametrize("line", COMMAND_LINES, ids=lambda c: f"{c.where} {c.text[:60]}")
def test_documented_command_line_parses(line: object) -> None:
    assert U.check_command_line(line, build_parser()) is None


def test_every_inline_flag_is_an_option() -> None:
    """A ``--flag`` in inline code anywhere in the docs is an option of some subcommand (or
    of the script it is documented for)."""
    parser = build_parser()
    known = set(parser._option_string_actions)
    for sub in parser._subparsers._group_actions[0].choices.values():  # type: ignore[union-attr]
        known |= set(sub._option_string_actions)
    unknown = []
    for doc in U.DOCS:
        text = U.FENCE_RE.sub("", doc.read_text(encoding="utf-8"))
        for m in U.INLINE_RE.finditer(text):
            named = re.search(r"\b((?:benchmarks|docs)/\w+\.py)\b", m.group(1))
            if not named and re.match(r"\s*(python|curl|ssh|pip)\b", m.group(1)):
                continue
            for flag in re.findall(r"(?<![\w-])--[a-zA-Z][\w-]*", m.group(1)):
                # a script's own flags: the script must define them
                script = named.group(1) if named else SCRIPT_FLAGS.get(flag)
                if script:
                    if f'"{flag}"' not in (REPO / script).read_text(encoding="utf-8"):
                        unknown.append(f"{doc.relative_to(REPO)}: {script} has no {flag}")
                    continue
                if flag in known:
                    continue
                unknown.append(f"{doc.relative_to(REPO)}: {flag} in `{m.group(1)}`")
    assert not unknown, "\n".join(unknown)


# --- the rules themselves ------------------------------------------------------------------

def test_number_rule() -> None:
    assert U.numbers_agree("27.87", 27.867)
    assert U.numbers_agree("0.005", 0.0065)            # the absolute floor (0.002)
    assert not U.numbers_agree("0.005", 0.0081)
    assert not U.numbers_agree("0.901", 0.0699)
    assert U.numbers_agree("41.82", 41.82 * 1.19) and not U.numbers_agree("27.94", 41.82)
    assert U.numbers_agree("98", 98.4, exact=True) and not U.numbers_agree("98", 99, exact=True)


def test_timing_figures_are_exempt() -> None:
    line = "time           54.40 s simulated in 0.640 s (85x real time)"
    spans = U.timing_spans(line)
    exempt = {line[a:b] for a, b in spans}
    assert exempt == {"0.640", "85"}
    solve = "solve          24.089 ms"
    assert {solve[a:b] for a, b in U.timing_spans(solve)} == {"24.089"}
    assert U.timing_spans("controller     solve p50 0.07 ms, p99 4.1 ms") != []
    assert U.timing_spans("gates          15/15, lap times 54.39 s") == []


def test_a_transcript_that_drifted_is_caught(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text("x\n\n```\n$ trackdesigner simulate --speed 6\ncontroller     lqr: finished\n"
                   "position error RMSE 0.005 m, max 0.012 m\n```\n", encoding="utf-8")
    (t,) = U.transcripts([doc])
    printed = ("controller     lqr: finished\ngates          15/15, lap times 54.39 s\n"
               "position error RMSE 0.001 m, max 0.003 m\ntime 54.40 s simulated in 9 s\n")
    problems, matched = U.match_transcript(t, printed)
    assert len(problems) == 2 and "0.005" in problems[0] and "0.012" in problems[1]
    new = U.rewrite_transcript(doc.read_text(), t, matched)
    assert "RMSE 0.001 m, max 0.003 m\n```" in new and "gates" not in new
    problems, _ = U.match_transcript(t, "controller     mpc: crashed\n")
    assert problems  # a line that reads differently is not matched


def test_a_removed_flag_fails_the_parse() -> None:
    parser = build_parser()
    doc = REPO / "README.md"
    assert U.check_command_line(U.CommandLine(doc, 1, "trackdesigner solve --speed 8"), parser) \
        is None
    assert "--gone" in U.check_command_line(
        U.CommandLine(doc, 1, "trackdesigner solve --speed 8 --gone"), parser)
    assert "--gone" in U.check_command_line(
        U.CommandLine(doc, 1, "trackdesigner solve [TRACK] [--gone K]"), parser)
    assert U.check_command_line(U.CommandLine(doc, 1, "trackdesigner fly TRACK"), parser)
