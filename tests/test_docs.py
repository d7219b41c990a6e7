"""The documentation pages generated from code are current."""

from pathlib import Path

from navscope import stages
from navscope.pipeline import settings_doc

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_configuration_page_lists_every_setting():
    assert settings_doc(stages.ALL) in (DOCS / "configuration.md").read_text()
