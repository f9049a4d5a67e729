"""Refresh (or check) every figure the README and docs/*.md quote from a ``trackdesigner`` run.

Usage::

    python docs/update_figures.py            # run the quick entries, rewrite their figures
    python docs/update_figures.py --slow     # every entry (race lines, sweeps: tens of minutes)
    python docs/update_figures.py --check    # report drift, write nothing (exit 1 on drift)
    python docs/update_figures.py -k lsy     # only entries whose command or text contains "lsy"

Two kinds of documented figures are covered (docs/figures.md says which covers what):

* **Transcripts**: a fenced block whose first line starts with ``$ trackdesigner`` is a
  command and what it printed. The command is run as written; each documented line is
  matched with the next printed line that has the same words (printed lines the block leaves
  out are skipped), and its numbers are compared (:func:`numbers_agree`). Rewriting replaces
  each documented line by the printed one.
* **Prose figures**: ``docs/figures.py`` lists them (:class:`figures.Figure`): the doc, the
  text with ``{placeholder:format}`` where the figures stand, and the command whose ``--json``
  output gives them. Rewriting replaces only the numbers, keeping the text around them.

Commands run through the real entry point (``python -P -m trackdesigner.cli``) with this
checkout first on ``PYTHONPATH``, in a temporary directory that sees the checkout's
``trackdesigner/`` and ``tests/`` folders (so documented relative paths resolve) and receives
every file a command writes.

Number rule (transcripts and registry alike): a documented number ``d`` agrees with the
computed ``v`` when ``|d - v| <= max(rel * |v|, abs_floor, half a unit of d's last digit)``,
rel 20 % and abs_floor 0.002 by default; integers formatted ``d`` (counts: gates, rounds,
runs) must be equal. Timing figures, which depend on the machine, are not compared
(:func:`timing_spans`): a number followed by ``ms``, ``us`` or ``x real time``, the wall time
after ``simulated in``, and every number on a line labelled ``solve``, ``compile``,
``start-up`` or ``wall``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import io
import json
import math
import os
import re
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

REPO = Path(__file__).resolve().parent.parent
DOCS = sorted([REPO / "README.md", *(REPO / "docs").glob("*.md")])
REL_TOL = 0.2
ABS_FLOOR = 0.002

NUMBER = r"-?\d+(?:\.\d+)?"
NUMBER_RE = re.compile(NUMBER)
TIMING_LABELS = ("solve", "compile", "start-up", "startup", "wall")
TIMING_RES = (re.compile(rf"({NUMBER})\s*(?:ms|us|µs)\b"),
              re.compile(rf"({NUMBER})x real time"),
              re.compile(rf"simulated in ({NUMBER}) s"))


def load_registry() -> ModuleType:
    """``docs/figures.py`` as a module (docs/ is not a package)."""
    spec = importlib.util.spec_from_file_location("doc_figures_registry",
                                                  REPO / "docs" / "figures.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


# --- running a command ------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Run:
    """One finished command: its argv (after ``trackdesigner``), exit code and output."""

    argv: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str

    def json(self) -> Any:
        """The command's ``--json`` object (the last line of stdout that parses)."""
        for line in reversed(self.stdout.strip().splitlines()):
            if line.startswith("{"):
                return json.loads(line)
        raise ValueError(f"trackdesigner {' '.join(self.argv)} printed no JSON "
                         f"(exit {self.returncode}): {self.stderr.strip()[-500:]}")


def run_cli(argv: Sequence[str], workdir: Path | None = None, timeout_s: float = 3600) -> Run:
    """Run ``trackdesigner ARGV`` through the CLI entry point in a temporary directory.

    ``{out}`` in an argument is replaced by a fresh folder inside it. Exit codes 0 and 3 (a
    flight that crashed, whose report is printed all the same) are results; others raise.
    """
    with tempfile.TemporaryDirectory(prefix="td-docs-") as tmp:
        work = Path(workdir) if workdir is not None else Path(tmp)
        for name in ("trackdesigner", "tests"):
            link = work / name
            if not link.exists():
                link.symlink_to(REPO / name, target_is_directory=True)
        out = work / "out"
        args = [a.replace("{out}", str(out)) for a in argv]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(REPO), *filter(None, env.get("PYTHONPATH", "").split(os.pathsep))])
        env.setdefault("MPLBACKEND", "Agg")
        env.pop("COLUMNS", None)
        # -P: the working folder (with its link to the package) is not put on sys.path, so the
        # package is imported from REPO by its real path (and numba's cache is shared).
        proc = subprocess.run([sys.executable, "-P", "-m", "trackdesigner.cli", *args],
                              cwd=work, env=env, capture_output=True, text=True,
                              timeout=timeout_s, stdin=subprocess.DEVNULL, check=False)
    if proc.returncode not in (0, 3):
        raise RuntimeError(f"trackdesigner {' '.join(argv)} exited {proc.returncode}:\n"
                           f"{proc.stderr.strip()[-2000:]}")
    return Run(tuple(argv), proc.returncode, proc.stdout, proc.stderr)


class RunCache:
    """One run per distinct command line."""

    def __init__(self, runner: Callable[[Sequence[str]], Run] = run_cli) -> None:
        self._runner = runner
        self._runs: dict[tuple[str, ...], Run] = {}

    def get(self, argv: Sequence[str]) -> Run:
        key = tuple(argv)
        if key not in self._runs:
            self._runs[key] = self._runner(key)
        return self._runs[key]


# --- comparing numbers ------------------------------------------------------------------------

def half_unit(text: str) -> float:
    """Half a unit of the last digit written: ``0.005`` -> 0.0005, ``98`` -> 0.5."""
    return 0.5 * 10.0 ** -(len(text.split(".")[1]) if "." in text else 0)


def numbers_agree(doc: str, value: float, *, rel: float = REL_TOL, abs_floor: float = ABS_FLOOR,
                  exact: bool = False) -> bool:
    """Whether the documented number ``doc`` (as written) agrees with the computed ``value``."""
    d = float(doc)
    if exact:
        return d == round(value)
    return abs(d - value) <= max(rel * abs(value), abs_floor, half_unit(doc)) + 1e-12


def timing_spans(line: str) -> list[tuple[int, int]]:
    """The character spans of the machine-dependent numbers on a printed line."""
    words = line.split()
    if words and words[0].lower().rstrip(":") in TIMING_LABELS:
        return [m.span() for m in NUMBER_RE.finditer(line)]
    return [m.span(1) for r in TIMING_RES for m in r.finditer(line)]


def _rel(path: Path) -> str:
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


# --- transcripts ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Transcript:
    """A fenced ``$ trackdesigner ...`` block: its file, the line of its command, the
    command's argv (after ``trackdesigner``) and the documented output lines."""

    doc: Path
    line: int
    argv: tuple[str, ...]
    output: tuple[str, ...]
    indent: str

    @property
    def where(self) -> str:
        return f"{_rel(self.doc)}:{self.line}"


FENCE_RE = re.compile(r"^([ \t]*)```[^\n]*\n(.*?)^[ \t]*```[ \t]*$", re.M | re.S)


def fenced_blocks(text: str) -> Iterator[tuple[int, str, list[str]]]:
    """(line number of the first content line, indent, content lines) of each fenced block."""
    for m in FENCE_RE.finditer(text):
        indent = m.group(1)
        lines = [ln[len(indent):] if ln.startswith(indent) else ln.lstrip()
                 for ln in m.group(2).splitlines()]
        yield text.count("\n", 0, m.start(2)) + 1, indent, lines


def transcripts(docs: Sequence[Path] = DOCS) -> list[Transcript]:
    out = []
    for doc in docs:
        for line, indent, lines in fenced_blocks(doc.read_text(encoding="utf-8")):
            if lines and lines[0].startswith("$ trackdesigner"):
                argv = tuple(shlex.split(lines[0][2:]))[1:]
                out.append(Transcript(doc, line, argv, tuple(lines[1:]), indent))
    return out


def _words(line: str) -> list[str]:
    return NUMBER_RE.sub("#", line).split()


def compare_line(doc: str, printed: str) -> list[str]:
    """The disagreements between a documented and a printed line with the same words."""
    timing = timing_spans(printed)
    problems = []
    for d, p in zip(NUMBER_RE.finditer(doc), NUMBER_RE.finditer(printed), strict=True):
        if any(a <= p.start() < b for a, b in timing):
            continue
        if not numbers_agree(d.group(), float(p.group())):
            problems.append(f"{d.group()} (documented) against {p.group()} (printed)")
    return problems


def keep_timing(doc: str, printed: str) -> str:
    """The printed line with its timing figures as documented (they are not compared, so a
    refresh does not churn them)."""
    timing = timing_spans(printed)
    out = printed
    pairs = list(zip(NUMBER_RE.finditer(doc), NUMBER_RE.finditer(printed), strict=True))
    for d, p in reversed(pairs):
        if any(a <= p.start() < b for a, b in timing):
            out = out[:p.start()] + d.group() + out[p.end():]
    return out


def match_transcript(t: Transcript, printed: str) -> tuple[list[str], list[str]]:
    """Match each documented line with the next printed line with the same words.

    Returns (problems, the printed lines matched, one per documented line, with the documented
    timing figures; a documented line without a match keeps its text).
    """
    lines = printed.rstrip("\n").splitlines()
    problems, matched, i = [], [], 0
    for doc_line in t.output:
        j = next((k for k in range(i, len(lines)) if _words(lines[k]) == _words(doc_line)),
                 None)
        if j is None:
            problems.append(f"{t.where}: no printed line reads like {doc_line!r}")
            matched.append(doc_line)
            continue
        problems += [f"{t.where}: {doc_line.split()[0] if doc_line.split() else ''}: {p}"
                     for p in compare_line(doc_line, lines[j])]
        matched.append(keep_timing(doc_line, lines[j]))
        i = j + 1
    return problems, matched


def rewrite_transcript(text: str, t: Transcript, matched: Sequence[str]) -> str:
    lines = text.splitlines(keepends=True)
    first = t.line  # the command is on line t.line (1-based), output from t.line + 1
    for k, new in enumerate(matched):
        old = lines[first + k]
        lines[first + k] = t.indent + new + ("\n" if old.endswith("\n") else "")
    return "".join(lines)


# --- documented command lines -----------------------------------------------------------------

INLINE_RE = re.compile(r"(?<!`)`([^`]+)`(?!`)")
SYNOPSIS_RE = re.compile(r"[\[\]|]|\.\.\.|^[A-Z][A-Z0-9_.]*$|^[A-Z]+(?:_[A-Z]+)*\.[a-z]+$")


@dataclasses.dataclass(frozen=True)
class CommandLine:
    """A ``trackdesigner ...`` command line written in a doc (in a block or inline)."""

    doc: Path
    line: int
    text: str

    @property
    def where(self) -> str:
        return f"{_rel(self.doc)}:{self.line}"

    @property
    def synopsis(self) -> bool:
        """Written with placeholders (``[--pieces K]``, ``TRACK``, ``a|b``, ``...``)."""
        return any(SYNOPSIS_RE.search(tok) for tok in self.text.split()[1:])


def _commands_in(text: str) -> Iterator[str]:
    for part in re.split(r"&&|\|\||;|(?<![\[\w])\|(?![\w\]])", text):
        part = part.strip()
        if part.startswith("$ "):
            part = part[2:]
        if re.match(r"trackdesigner\s+\S", part):
            yield part


def command_lines(docs: Sequence[Path] = DOCS) -> list[CommandLine]:
    """Every ``trackdesigner ...`` command in a fenced block (continuation lines joined) or in
    an inline code span that begins with ``trackdesigner`` (error messages, whose second word
    ends with ``:``, are not commands)."""
    out = []
    for doc in docs:
        text = doc.read_text(encoding="utf-8")
        spans = []
        for line, _indent, lines in fenced_blocks(text):
            if lines and lines[0].startswith("$ trackdesigner"):
                lines = lines[:1]  # a transcript: its output is no command
            joined, start = "", line
            for k, ln in enumerate(lines):
                if not joined:
                    start = line + k
                joined += ln.rstrip("\\").rstrip() + " "
                follows = k + 1 < len(lines) and lines[k + 1][:1].isspace()
                if not ln.rstrip().endswith("\\") and not follows:
                    spans.append((start, joined.strip()))
                    joined = ""
        masked = FENCE_RE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
        for m in INLINE_RE.finditer(masked):
            spans.append((masked.count("\n", 0, m.start()) + 1, " ".join(m.group(1).split())))
        for line, span in spans:
            for cmd in _commands_in(span):
                words = cmd.split()
                if len(words) > 1 and words[1].endswith(":"):
                    continue
                out.append(CommandLine(doc, line, cmd))
    return out


def check_command_line(cl: CommandLine, parser: argparse.ArgumentParser) -> str | None:
    """None if the documented command parses, else what is wrong.

    A concrete command goes through ``parser.parse_args`` as written; a synopsis (with
    placeholders) must name an existing subcommand, and each of its ``--flags`` must be an
    option of that subcommand.
    """
    subparsers = next(a for a in parser._actions
                      if isinstance(a, argparse._SubParsersAction))
    commands: dict[str, argparse.ArgumentParser] = subparsers.choices
    words = cl.text.split()[1:]
    if not cl.synopsis:
        try:
            argv = shlex.split(cl.text)[1:]
        except ValueError as e:
            return f"{cl.where}: {cl.text!r}: {e}"
        err: list[str] = []
        targets = [parser, *commands.values()]
        saved = [(p, p.error) for p in targets]

        def fail(message: str) -> Any:
            err.append(message)
            raise SystemExit(2)
        for p in targets:
            p.error = fail  # type: ignore[method-assign]
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                parser.parse_args(argv)
        except SystemExit as e:
            if e.code == 0:  # --help, --version
                return None
            return f"{cl.where}: {cl.text!r} does not parse: {'; '.join(err) or 'exit'}"
        finally:
            for p, error in saved:
                p.error = error  # type: ignore[method-assign]
        return None
    name = words[0] if words else ""
    if name.startswith("-"):
        known = set(parser._option_string_actions)
    elif name in commands:
        known = set(commands[name]._option_string_actions)
    else:
        return f"{cl.where}: {cl.text!r}: no subcommand {name!r}"
    unknown = [f for f in re.findall(r"(?<![\w-])--?[a-zA-Z][\w-]*", " ".join(words))
               if f.split("=")[0] not in known]
    if unknown:
        return f"{cl.where}: {cl.text!r}: {name} has no option {', '.join(unknown)}"
    return None


# --- the registry of prose figures ------------------------------------------------------------

PLACEHOLDER_RE = re.compile(r"\{([^{}:]+)(?::([^{}]*))?\}")


def lookup(data: Any, path: str) -> Any:
    """``a.b[2].c`` in a JSON object."""
    for part in re.findall(r"[^.\[\]]+|\[-?\d+\]", path):
        data = data[int(part[1:-1])] if part.startswith("[") else data[part]
    return data


def template_regex(template: str) -> tuple[re.Pattern[str], list[tuple[str, str]]]:
    """The regex that finds a template's text in a doc (any run of whitespace matches any
    other, so prose may wrap anywhere) and its placeholders (name, format), in order."""
    parts, fields, pos = [], [], 0
    for m in PLACEHOLDER_RE.finditer(template):
        parts.append(_literal(template[pos:m.start()]))
        fmt = m.group(2) or ""
        parts.append(r"([^|\n]+?)" if fmt.endswith("s") else f"({NUMBER})")
        fields.append((m.group(1), fmt))
        pos = m.end()
    parts.append(_literal(template[pos:]))
    return re.compile("".join(parts)), fields


def _literal(text: str) -> str:
    text = text.replace("{{", "{").replace("}}", "}")
    return "".join(r"\s+" if tok.isspace() else re.escape(tok)
                   for tok in re.split(r"(\s+)", text) if tok)


def figure_values(fig: Any, data: Any) -> list[Any]:
    """The figure's values from the command's JSON, one per placeholder."""
    _regex, fields = template_regex(fig.text)
    values = []
    for name, _fmt in fields:
        how = fig.values.get(name, name)
        values.append(how(data) if callable(how) else lookup(data, how))
    return values


def format_value(value: Any, fmt: str) -> str:
    if fmt.endswith("s"):
        return str(value)
    if fmt.endswith("d"):
        return format(round(value), fmt)
    return format(value, fmt)


def find_figure(fig: Any, text: str) -> re.Match[str] | str:
    """The one place of the figure's text in its doc, or why there is none."""
    regex, _fields = template_regex(fig.text)
    hits = list(regex.finditer(text))
    if len(hits) != 1:
        where = "not found" if not hits else f"found {len(hits)} times"
        return f"{fig.doc}: {fig.text!r}: {where}"
    return hits[0]


def check_figure(fig: Any, text: str, data: Any) -> tuple[list[str], str]:
    """(disagreements, the doc text with this figure's numbers rewritten)."""
    hit = find_figure(fig, text)
    if isinstance(hit, str):
        return [hit], text
    _regex, fields = template_regex(fig.text)
    values = figure_values(fig, data)
    problems, new = [], text
    for k in reversed(range(len(fields))):
        name, fmt = fields[k]
        doc, value = hit.group(k + 1), values[k]
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            problems.append(f"{fig.doc}: {name} of `{command_text(fig)}` is {value}")
            continue
        if fmt.endswith("s"):
            ok = doc.strip() == str(value)
        else:
            ok = numbers_agree(doc, float(value), rel=fig.rel, abs_floor=fig.abs_floor,
                               exact=fmt.endswith("d"))
        if not ok:
            problems.append(f"{fig.doc}: {name} {doc!r} (documented) against "
                            f"{format_value(value, fmt)!r} from `{command_text(fig)}`")
        new = new[:hit.start(k + 1)] + format_value(value, fmt) + new[hit.end(k + 1):]
    return problems, new


def figure_commands(fig: Any) -> list[tuple[str, ...]]:
    """The argv of each of the figure's commands (``--json`` added)."""
    commands = fig.command.values() if isinstance(fig.command, dict) else [fig.command]
    return [_json_argv(c) for c in commands]


def _json_argv(command: str) -> tuple[str, ...]:
    argv = tuple(shlex.split(command))
    return argv if "--json" in argv else (*argv, "--json")


def figure_data(fig: Any, cache: RunCache) -> Any:
    """The JSON output of the figure's command (a dict of them by name for several)."""
    if isinstance(fig.command, dict):
        return {name: cache.get(_json_argv(c)).json() for name, c in fig.command.items()}
    return cache.get(_json_argv(fig.command)).json()


def command_text(fig: Any) -> str:
    return " ".join(fig.command.values()) if isinstance(fig.command, dict) else fig.command


# --- the script ---------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slow", action="store_true",
                    help="run the slow entries too (race lines, sweeps, long plans)")
    ap.add_argument("--check", action="store_true", help="report drift, write nothing")
    ap.add_argument("-k", metavar="TEXT", help="only entries whose command or text has TEXT")
    ap.add_argument("--exclude", metavar="TEXT", action="append", default=[],
                    help="leave out entries whose command or text has TEXT (repeatable)")
    args = ap.parse_args(argv)

    def wanted(text: str) -> bool:
        return (not args.k or args.k in text) and not any(x in text for x in args.exclude)
    registry = load_registry()
    cache = RunCache()
    originals = {doc: doc.read_text(encoding="utf-8") for doc in DOCS}
    texts = dict(originals)
    drift: list[str] = []

    for t in transcripts():
        if not wanted(" ".join(t.argv)):
            continue
        print(f"running: trackdesigner {' '.join(t.argv)}  ({t.where})", file=sys.stderr)
        run = cache.get(t.argv)
        problems, matched = match_transcript(t, run.stdout)
        drift += problems
        texts[t.doc] = rewrite_transcript(texts[t.doc], t, matched)

    for fig in registry.FIGURES:
        if not wanted(command_text(fig) + fig.text):
            continue
        doc = REPO / fig.doc
        if fig.slow and not args.slow:
            hit = find_figure(fig, texts[doc])
            if isinstance(hit, str):
                drift.append(hit)
            continue
        print(f"running: {fig.doc}: {command_text(fig)}", file=sys.stderr)
        data = figure_data(fig, cache)
        problems, texts[doc] = check_figure(fig, texts[doc], data)
        drift += problems

    for p in drift:
        print(p)
    if not args.check:
        for doc, text in texts.items():
            if text == originals[doc]:
                continue
            if doc.read_text(encoding="utf-8") != originals[doc]:
                print(f"{_rel(doc)} changed while the commands ran: not written")
                continue
            doc.write_text(text, encoding="utf-8")
            print(f"wrote {_rel(doc)}")
    print(f"{len(drift)} figure(s) off by more than the tolerance"
          + (" (written anew)" if drift and not args.check else ""))
    return 1 if drift and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
