"""Regenerate the documentation pages derived from code: ``python -m navscope.gendocs``.

Currently docs/configuration.md (every stage's settings); tests/test_docs.py fails when it is stale.
"""

from __future__ import annotations

from pathlib import Path

from navscope import stages
from navscope.pipeline import settings_doc

DOCS = Path(__file__).resolve().parents[1] / "docs"
MARKER = "<!-- generated below by python -m navscope.gendocs -->\n"


def configuration_page() -> str:
    page = (DOCS / "configuration.md").read_text()
    head = page.split(MARKER)[0] if MARKER in page else page
    return head + MARKER + settings_doc(stages.ALL)


def main() -> None:
    (DOCS / "configuration.md").write_text(configuration_page())
    print(f"wrote {DOCS / 'configuration.md'}")


if __name__ == "__main__":
    main()
