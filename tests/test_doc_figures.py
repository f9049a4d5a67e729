"""The prose figures of README.md and docs/*.md agree with the commands that give them.

``docs/figures.py`` lists each figure with its command; here every quick entry's command is
run once (``--json``, through the real CLI entry point) and the doc's numbers are compared
with its output within the entry's tolerance (20 % by default). Every entry's text, slow ones
included, must be in its doc exactly once, so the registry and the docs cannot part.
``python docs/update_figures.py [--slow]`` rewrites the figures from fresh runs.
"""

from __future__ import annotations

from typing import Any

import pytest

from tests.doc_support import REPO, load_update_figures

U = load_update_figures()
FIGURES = U.load_registry().FIGURES
QUICK = [f for f in FIGURES if not f.slow]
CACHE = U.RunCache()  # one run per distinct command in the session


def _id(fig: Any) -> str:
    return f"{fig.doc} {fig.text[:50]}"


@pytest.mark.parametrize("fig", FIGURES, ids=_id)
def test_entry_text_is_in_its_doc_once(fig: Any) -> None:
    hit = U.find_figure(fig, (REPO / fig.doc).read_text(encoding="utf-8"))
    assert not isinstance(hit, str), hit


@pytest.mark.parametrize("fig", QUICK, ids=_id)
def test_documented_figure_agrees_with_its_command(fig: Any) -> None:
    text = (REPO / fig.doc).read_text(encoding="utf-8")
    problems, _new = U.check_figure(fig, text, U.figure_data(fig, CACHE))
    assert not problems, "\n".join(problems) + "\n(python docs/update_figures.py rewrites them)"


def test_the_registry_covers_the_readme_and_keeps_quick_ones_quick() -> None:
    assert {"README.md", "docs/planner.md", "docs/mpc.md"} <= {f.doc for f in QUICK}
    assert len(QUICK) >= 15 and any(f.slow for f in FIGURES)


def test_check_and_rewrite_keep_the_text_around_the_figures() -> None:
    reg = U.load_registry()
    fig = reg.Figure("x.md", "within limits against {b.lap:.2f} s at {b.v:.2f} m/s, {n:d} rounds",
                     {"b": "solve"}, values={"n": lambda d: d["b"]["rounds"]})
    text = "Lap: within\n  limits against 31.54 s at 10.73 m/s, 5 rounds; done"
    ok, same = U.check_figure(fig, text, {"b": {"lap": 31.6, "v": 10.7, "rounds": 5}})
    assert ok == [] and same == text.replace("31.54", "31.60").replace("10.73", "10.70")
    problems, new = U.check_figure(fig, text, {"b": {"lap": 109.87, "v": 0.12, "rounds": 6}})
    assert len(problems) == 3
    assert new == "Lap: within\n  limits against 109.87 s at 0.12 m/s, 6 rounds; done"
    assert "not found" in U.check_figure(fig, "no such text", {})[0][0]
