"""Prompt templates: a Jinja2 environment over the project's prompts/ folder.

    prompts = PromptLibrary(config.path("prompts"))
    text = prompts.render("arrangement.md.j2", profile=profile, surfaces=surfaces)

StrictUndefined (a missing variable is an error, not an empty string), trim_blocks and
lstrip_blocks (block tags take no room in the output), no HTML autoescaping, and a `json`
filter that keeps non-ASCII text readable (Jinja's own `tojson` escapes <, >, & and ').
The rendered text is stripped of leading and trailing whitespace.
"""

from __future__ import annotations

import json
from pathlib import Path

import jinja2

from apor.errors import InputError


def _json_filter(value: object, indent: int | None = None) -> str:
    return json.dumps(value, ensure_ascii=False, indent=indent, sort_keys=False)


def prompt_environment(folder: Path | str) -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(folder)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=False,
        autoescape=False,
    )
    env.filters["json"] = _json_filter
    return env


class PromptLibrary:
    def __init__(self, folder: Path | str):
        self.folder = Path(folder)
        self.env = prompt_environment(self.folder)

    def __repr__(self) -> str:
        return f"PromptLibrary({str(self.folder)!r})"

    def render(self, template_name: str, **ctx: object) -> str:
        """Render one template; InputError names the template (and line) on any template error."""
        path = self.folder / template_name
        try:
            template = self.env.get_template(template_name)
        except jinja2.TemplateNotFound:
            raise InputError(path, None, "prompt template not found") from None
        except jinja2.TemplateSyntaxError as exc:
            raise InputError(path, None, f"template syntax error at line {exc.lineno}: {exc.message}") from None
        try:
            return template.render(**ctx).strip()
        except jinja2.UndefinedError as exc:
            raise InputError(path, None, f"template variable error: {exc.message}") from None
