"""MkDocs hooks: pages that are generated from the code when the site is built.

Markers in the Markdown sources are replaced, so these pages can never drift from the code:

* ``<!-- readme-commands -->``: the first ``bash`` block of README.md (install and run);
* ``<!-- gtmoac-presets -->``: a table of the GT-MOAC presets (fields that differ from
  ``default``), from ``netmorl.algos.gtmoac.PRESETS``;
* ``<!-- config-fields: ALGO -->``: a table of an algorithm's ``Config`` fields (type,
  default, documentation), read from the dataclass;
* ``<!-- cli-reference -->``: the ``--help`` text of ``netmorl`` and of every subcommand;
* ``<!-- env-arguments -->``: a table per registered environment of its ``Arguments``
  fields (type, default, documentation), read from the dataclass;
* ``<!-- study-report: PATH -->``: the body of a ``report.md`` written by
  ``netmorl reproduce`` (PATH relative to docs/), its image links made relative to the page.
"""

from __future__ import annotations

import dataclasses
import posixpath
import re
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if "<!-- readme-commands -->" in markdown:
        markdown = markdown.replace("<!-- readme-commands -->", readme_commands())
    if "<!-- gtmoac-presets -->" in markdown:
        markdown = markdown.replace("<!-- gtmoac-presets -->", presets_table("gtmoac"))
    if "<!-- cli-reference -->" in markdown:
        markdown = markdown.replace("<!-- cli-reference -->", cli_reference())
    if "<!-- env-arguments -->" in markdown:
        markdown = markdown.replace("<!-- env-arguments -->", env_arguments_tables())
    markdown = re.sub(
        r"<!-- config-fields: (\w+) -->", lambda match: config_table(match.group(1)), markdown
    )
    page_dir = posixpath.dirname(page.file.src_uri)
    return re.sub(
        r"<!-- study-report: (\S+) -->",
        lambda match: study_report(match.group(1), page_dir),
        markdown,
    )


def readme_commands() -> str:
    """The README's first ``bash`` code block, verbatim (fenced)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    match = re.search(r"```bash\n.*?```", text, flags=re.S)
    if match is None:
        raise ValueError("README.md has no ```bash block to show on the getting-started page")
    return match.group(0)


def presets_table(algo: str) -> str:
    """Markdown table: one row per preset, the fields where it differs from ``default``."""
    from netmorl.algos import get

    module = get(algo)
    presets = module.PRESETS
    default = presets["default"]
    rows = ["| preset | differs from `default` |", "| --- | --- |"]
    fields = [f.name for f in dataclasses.fields(default)]
    rows.append(
        "| `default` | "
        + ", ".join(f"`{name}={getattr(default, name)!r}`" for name in fields)
        + " |"
    )
    for name, cfg in presets.items():
        if name == "default":
            continue
        diff = [
            f"`{f}={getattr(cfg, f)!r}`" for f in fields if getattr(cfg, f) != getattr(default, f)
        ]
        rows.append(f"| `{name}` | {', '.join(diff) or '(same as default)'} |")
    return "\n".join(rows)


def config_table(algo: str) -> str:
    """Markdown table of an algorithm's ``Config`` fields: option, type, default, meaning."""
    from netmorl.algos import get
    from netmorl.config import config_fields

    rows = ["| field (`--set` / option) | type | default | meaning |", "| --- | --- | --- | --- |"]
    for f in config_fields(get(algo).Config).values():
        option = "--" + f.name.replace("_", "-")
        # A "|" inside a table cell must be escaped, and inside a code span the escape
        # would show: spans holding one are written as plain text.
        kind = f.type_text.replace("|", "\\|")
        doc = re.sub(r"``([^`|]+)``", r"`\1`", f.doc).replace("``", "").replace("|", "\\|")
        rows.append(f"| `{f.name}` / `{option}` | {kind} | `{f.default!r}` | {doc} |")
    return "\n".join(rows)


def _cell(text: str) -> str:
    """Text for a Markdown table cell: ``|`` escaped, reST code spans as Markdown ones."""
    return re.sub(r"``([^`|]+)``", r"`\1`", text).replace("``", "").replace("|", "\\|")


def env_arguments_tables() -> str:
    """One Markdown table per registered environment that declares its ``Arguments``:
    argument, type, default, meaning."""
    from netmorl.envs import arguments, registry

    parts = []
    for env_id, constructor in sorted(registry().items()):
        declared = arguments.arguments_class(constructor)
        if declared is None:
            continue
        rows = [f"### `{env_id}`", "", "| argument | type | default | meaning |",
                "| --- | --- | --- | --- |"]
        for f in arguments.fields(declared).values():
            rows.append(f"| `{f.name}` | {_cell(arguments.describe(f.type))} | "
                        f"`{f.default!r}` | {_cell(f.doc)} |")
        parts.append("\n".join(rows))
    return "\n\n".join(parts)


def cli_reference() -> str:
    """``netmorl --help`` and ``netmorl COMMAND --help`` for every command, as plain text."""
    import typer
    import typer.core

    from netmorl.cli import app

    root = typer.main.get_command(app)
    sections: list[str] = []
    has_rich = typer.core.HAS_RICH
    typer.core.HAS_RICH = False  # plain click formatting: no ANSI boxes in a code block
    try:

        def walk(command: Any, path: list[str], parent: Any) -> None:
            # Typer vendors its own click: use the command's own context class, duck-typed.
            ctx = command.context_class(
                command, info_name=path[-1], parent=parent, terminal_width=100,
                max_content_width=100,
            )
            title = " ".join(path)
            sections.append(f"## `{title}`\n\n```text\n{command.get_help(ctx).rstrip()}\n```\n")
            if hasattr(command, "list_commands"):
                for name in command.list_commands(ctx):
                    sub = command.get_command(ctx, name)
                    if sub is not None and not sub.hidden:
                        walk(sub, [*path, name], ctx)

        walk(root, ["netmorl"], None)
    finally:
        typer.core.HAS_RICH = has_rich
    return "\n".join(sections)


def study_report(path: str, page_dir: str) -> str:
    """The body of a study ``report.md`` (its H1 dropped), links rebased onto the page."""
    report = DOCS / path
    if not report.is_file():
        raise FileNotFoundError(f"study report {report} is missing; run `netmorl reproduce`")
    body = report.read_text(encoding="utf-8")
    body = re.sub(r"\A# .*\n", "", body)
    base = posixpath.relpath(posixpath.dirname(path), page_dir or ".")

    def rebase(match: re.Match[str]) -> str:
        target = match.group(2)
        if re.match(r"[a-z]+://", target) or target.startswith("/"):
            return match.group(0)
        return f"{match.group(1)}({posixpath.normpath(posixpath.join(base, target))})"

    body = re.sub(r"(!?\[[^\]]*\])\(([^)\s]+)\)", rebase, body)
    # The report's own headings start at H2; keep them below the page's H2 sections.
    return re.sub(r"^(#{2,5}) ", r"#\1 ", body, flags=re.M)
