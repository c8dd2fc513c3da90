"""The option reference of docs/options.md, generated from the typer app itself (click's
parameters: names, value, default, help), so the table cannot drift from the CLI:
``python -m trackagent.cli.reference > docs/options.md``; ``tests/test_cli_reference.py``
checks the file is current."""

from __future__ import annotations

import typer


def _commands(group, prefix: str = ""):
    """(full name, command) for every command of ``group``, sub-groups flattened, in the
    order they were added (typer vendors click in 0.29, so the objects are duck-typed)."""
    for name, cmd in group.commands.items():
        if getattr(cmd, "hidden", False):
            continue
        full = f"{prefix}{name}"
        if getattr(cmd, "commands", None) is not None:
            yield from _commands(cmd, full + " ")
        else:
            yield full, cmd


def _cell(text) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _is_argument(p) -> bool:
    return p.param_type_name == "argument"


def _default(p) -> str:
    d = p.default
    if d is None or callable(d) or (_is_argument(p) and p.required):
        return ""
    if p.is_flag and p.secondary_opts:  # --x/--no-x: name the side that is on
        return (p.opts if d else p.secondary_opts)[0]
    if p.is_flag:
        return ""
    if isinstance(d, (list, tuple)):
        return ", ".join(map(str, d))
    return str(d)


def _names(p) -> str:
    if _is_argument(p):
        return f"`{p.metavar or p.name.upper()}` (argument)"
    return " / ".join(f"`{n}`" for n in (*p.opts, *p.secondary_opts))


def _value(p) -> str:
    if not _is_argument(p) and p.is_flag:
        return "flag"
    return p.metavar or p.name.upper()


def option_table(app: typer.Typer) -> str:
    """Markdown: one section per command, a row per argument and option."""
    root = typer.main.get_command(app)
    out = ["# Command-line options", "",
           "Every option of every command, generated from the command line itself",
           "(`python -m trackagent.cli.reference > docs/options.md`; a test keeps it current).",
           "`trackagent COMMAND --help` says the same.", ""]
    for full, cmd in _commands(root):
        out += [f"## `trackagent {full}`", ""]
        if cmd.help:
            out += [_cell(cmd.help.split("\n\n")[0]), ""]
        params = [p for p in cmd.params if p.name != "help" and not getattr(p, "hidden", False)]
        if not params:
            out += ["(no options)", ""]
            continue
        out += ["| option | value | default | what it does |", "|---|---|---|---|"]
        for p in params:
            help_ = getattr(p, "help", None) or ""
            out.append(f"| {_names(p)} | {_cell(_value(p))} | {_cell(_default(p))} | {_cell(help_)} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def main() -> None:
    from trackagent.cli.main import app

    print(option_table(app), end="")


if __name__ == "__main__":
    main()
