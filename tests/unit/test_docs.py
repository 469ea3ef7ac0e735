"""The repository's own documents: every docs/*.md section the code and the README cite exists."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

PRIVATE_NOTES = "/".join(("shared", "notes"))  # the team's own notes, which users of the repository lack
ROOT = Path(__file__).resolve().parents[2]
# docs/paper.md "Mission", docs/paper.md, "Mission", (docs/paper.md, "Mission"), docs/paper.md ("Mission")
CITATION = re.compile(r'docs/([\w-]+\.md)\)?[,:]?\s*\(?"([^"\n]+)"')
FILE = re.compile(r"docs/([\w-]+\.md)")


def tracked_texts() -> dict[str, str]:
    names = subprocess.run(["git", "ls-files", "*.py", "*.md", "*.toml", "*.json5", "run"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    return {n: (ROOT / n).read_text(errors="replace") for n in names if (ROOT / n).is_file() and not n.startswith("docs/")}


def headings(doc: str) -> set[str]:
    return {m.group(1).strip() for m in re.finditer(r"^#{1,6}\s+(.+)$", (ROOT / "docs" / doc).read_text(), re.M)}


@pytest.fixture(scope="module")
def texts() -> dict[str, str]:
    try:
        return tracked_texts()
    except (OSError, subprocess.CalledProcessError) as exc:  # not a git checkout (an sdist)
        pytest.skip(f"needs the git checkout: {exc}")


def test_every_cited_document_exists(texts) -> None:
    cited = {(name, doc) for name, text in texts.items() for doc in FILE.findall(text)}
    assert cited, "no citation of docs/ found: the pattern is wrong"
    missing = sorted(f"{name} cites docs/{doc}" for name, doc in cited if not (ROOT / "docs" / doc).is_file())
    assert not missing


def test_every_cited_section_exists(texts) -> None:
    # GIVEN every citation of a docs file's "Section" in the code, the tests and the README
    cited = {(name, doc, section) for name, text in texts.items()
             for doc, section in CITATION.findall(re.sub(r"\s*\n\s*#?\s*", " ", text))}
    assert any(section == "Mission protocol (MAVLink spec)" for _, _, section in cited)
    # THEN each names a heading of that document
    missing = sorted(f'{name} cites docs/{doc} "{section}"' for name, doc, section in cited
                     if (ROOT / "docs" / doc).is_file() and section not in headings(doc))
    assert not missing


def test_the_docs_cite_no_notes_a_user_does_not_have() -> None:
    for doc in (ROOT / "docs").glob("*.md"):
        assert PRIVATE_NOTES not in doc.read_text(), doc.name
