"""The documentation pages generated from code are current (regenerate with
``python -m navscope.gendocs``)."""

from navscope.gendocs import DOCS, configuration_page


def test_configuration_page_lists_every_setting():
    assert (DOCS / "configuration.md").read_text() == configuration_page()
