"""The Jinja2 prompt environment."""

from __future__ import annotations

import pytest

from apor.errors import InputError
from apor.llm.prompts import PromptLibrary


@pytest.fixture
def library(tmp_path):
    (tmp_path / "list.md.j2").write_text(
        "Objects:\n{% for o in objects %}\n- {{ o }}\n{% endfor %}\nSchema: {{ schema | json }}\n"
    )
    (tmp_path / "needs.md.j2").write_text("Hello {{ name }}\n")
    (tmp_path / "broken.md.j2").write_text("{% for x in %}\n")
    return PromptLibrary(tmp_path)


def test_blocks_take_no_room_and_json_keeps_text_readable(library):
    text = library.render("list.md.j2", objects=["mug", "café cup"], schema={"a": "<b>"})
    assert text == 'Objects:\n- mug\n- café cup\nSchema: {"a": "<b>"}'


def test_a_missing_variable_is_an_error_naming_the_template(library):
    with pytest.raises(InputError, match=r"needs\.md\.j2.*'name' is undefined"):
        library.render("needs.md.j2")


def test_missing_and_broken_templates_are_input_errors(library):
    with pytest.raises(InputError, match="prompt template not found"):
        library.render("nope.md.j2")
    with pytest.raises(InputError, match="syntax error at line 1"):
        library.render("broken.md.j2")
