"""The commands and outputs the docs show are generated (docs/examples/regenerate.py):
every marked block of README.md and docs/*.md equals its stored transcripts, and the
quick examples, run again now, still print what is stored (timings, dates, pids and
hashes masked). ``python docs/examples/regenerate.py`` rewrites both after a change."""

from __future__ import annotations

import importlib.util
import re
import sys

import pytest

from run_helpers import ROOT

_SPEC = importlib.util.spec_from_file_location("regenerate", ROOT / "docs" / "examples" / "regenerate.py")
regenerate = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault("regenerate", regenerate)  # dataclasses look their module up
_SPEC.loader.exec_module(regenerate)

RERUN = ("help", "error-step", "error-key", "error-missing", "error-fmu", "faults-lock-link", "faults-names",
         "faults-quiet-warning")
"""Re-run here (about 12 s on 2 busy cores); ``regenerate.py --check`` compares every example.
``faults-quiet-warning`` checks that ``run --quiet`` keeps a warning (issue 17: quiet means
no progress, not no result)."""


def test_every_marked_block_is_its_stored_transcript():
    blocks = []
    for doc in regenerate.DOCS:
        text = doc.read_text(encoding="utf-8")
        found = regenerate.marked_blocks(text)
        # a marker that the pattern does not take (e.g. no fenced block after it) is a mistake
        assert len(found) == text.count("<!-- example:"), doc
        blocks += [(doc, names, block) for names, block in found]
    assert {n for _, names, _ in blocks for n in names} == set(regenerate.BY_NAME)  # each shown
    for doc, names, block in blocks:
        assert block == "".join(regenerate.stored(n) for n in names), (
            f"{doc.name}: the block of {' '.join(names)} differs from docs/examples/ "
            "(run python docs/examples/regenerate.py)")


def test_every_shown_command_is_regenerated_or_says_why_not():
    """A block of README.md or docs/*.md that shows a command (``$ ...``) or the CLI's
    output (``ehss-fmi run: error: ...``) is either made by
    regenerate.py (``<!-- example: NAME -->``) or marked ``<!-- not regenerated: REASON
    -->`` on the line before it: a hand-written transcript cannot drift unnoticed."""
    unaccounted = [f"{doc.relative_to(ROOT)}:{block.line}: $ {block.commands[0]}"
                   for doc in regenerate.DOCS for block in regenerate.unaccounted_blocks(doc.read_text(encoding="utf-8"))]
    assert not unaccounted, (
        "blocks of shown commands that regenerate.py does not make and no "
        "'<!-- not regenerated: REASON -->' line explains (add an Example to docs/examples/"
        "regenerate.py, or mark the block):\n" + "\n".join(unaccounted))


def test_the_block_scan_sees_indented_blocks_and_both_markers():
    text = ("Text\n```\n$ ehss-fmi run a.toml\nout\n```\n"
            "- item\n\n  <!-- not regenerated: a benchmark's numbers -->\n  ```\n  $ python b.py\n  ```\n"
            "  <!-- example: help -->\n  ```\n  $ ehss-fmi --help\n  ```\n"
            "<!-- not regenerated:  -->\n```sh\n$ ehss-fmi info x.fmu\n```\n"
            "```toml\nname = \"$ not a command\"\n```\n"
            "```\nehss-fmi run: error: x.toml: an output without its command\n```\n")
    blocks = regenerate.command_blocks(text)
    assert [(b.line, b.commands) for b in blocks] == [
        (2, ("ehss-fmi run a.toml",)), (9, ("python b.py",)), (13, ("ehss-fmi --help",)),
        (17, ("ehss-fmi info x.fmu",)), (23, ())]
    # the first has no marker, the fourth an empty reason, the last (output only) none
    assert [b.line for b in regenerate.unaccounted_blocks(text)] == [2, 17, 23]
    assert regenerate.marked_blocks(text) == [(("help",), "$ ehss-fmi --help\n")]


def test_transcripts_are_commands_with_their_output():
    for example in regenerate.EXAMPLES:
        text = regenerate.stored(example.name)
        commands = [line[2:] for line in text.splitlines() if line.startswith("$ ")]
        assert commands == list(example.commands), example.name
        assert "Traceback" not in text, example.name
        assert ("WARNING" in text) == example.warns, example.name  # only where a warning is the point


def test_masks_cover_only_what_changes_between_runs():
    line = ("paper_step_200kg: 15000 steps to t = 1.5 s in 2.67 s; finished 2026-12-18 10:39:56 UTC "
            "pid 20313 guid: {59bc3146-06fa-57f1-a0ab-7d63ce8da7a7} source_hash: c318691fb42a")
    assert regenerate.normalise(line) == ("paper_step_200kg: 15000 steps to t = 1.5 s in <seconds> s; "
                                          "finished <date> pid <pid> guid: <guid> source_hash: <hash>")
    # the numbers a claim or metric shows are compared as they are
    assert regenerate.normalise("t_reach = 0.0163 s, 35.52 kPa") == "t_reach = 0.0163 s, 35.52 kPa"


@pytest.mark.parametrize("name", RERUN)
def test_quick_examples_print_what_the_docs_show(name, project_fmus):
    example = regenerate.BY_NAME[name]
    assert example.quick
    now = regenerate.transcript(example, project_fmus)
    assert regenerate.normalise(now) == regenerate.normalise(regenerate.stored(name))
    assert not re.search(r"<file>|\.stage-", now)
