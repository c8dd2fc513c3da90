"""The user documentation (README.md, docs/*.md; not docs/notebook/ nor CHANGELOG.md): no relative
time words, a short README, and relative links that point at files of the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Phrases that only make sense against a moment in the project's history; the docs say what the
# software does, with dates and commits where a figure needs them (history: CHANGELOG.md).
RELATIVE = ("this stop", "previous release", "next release", "the default before", "used to be",
            "no longer", "earlier release", "last release", "this release", "earlier version")
PATTERN = re.compile(r"\b(" + "|".join(re.escape(p).replace(r"\ ", r"\s+") for p in RELATIVE) + r")\b",
                     re.IGNORECASE)

# Linked from the README before it is written (the ROS 2 section's own page).


def user_docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def relative_phrases(path: Path, root: Path = ROOT) -> list[str]:
    """`file:line: phrase` for every relative time phrase in ``path`` (a phrase broken over two
    lines is reported at the line it starts on)."""
    text = path.read_text(encoding="utf-8")
    hits = []
    for m in PATTERN.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        hits.append(f"{path.relative_to(root)}:{line}: {' '.join(m.group(0).split())!r}")
    return hits


def test_no_relative_time_words_in_user_docs():
    hits = [h for p in user_docs() for h in relative_phrases(p)]
    assert not hits, "relative time words (say the date or commit instead):\n" + "\n".join(hits)


def test_the_checker_finds_a_phrase_and_its_line(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("fine\nas in the Previous\nRelease, and\nnot previously released\n")
    assert relative_phrases(doc, tmp_path) == ["x.md:2: 'Previous Release'"]


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= 250, f"README.md has {n} lines (at most 250: details belong in docs/)"


def test_relative_links_point_at_files():
    link = re.compile(r"\]\(([^)\s]+)\)")
    missing = []
    for path in user_docs():
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for target in link.findall(line):
                if re.match(r"[a-z]+:", target) or target.startswith("#"):
                    continue
                file = (path.parent / target.split("#")[0]).resolve()
                if not file.exists():
                    missing.append(f"{path.relative_to(ROOT)}:{i}: {target}")
    assert not missing, "links to files that do not exist:\n" + "\n".join(missing)
