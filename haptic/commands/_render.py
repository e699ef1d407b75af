"""Tables the commands print, shared so that no command imports another's private helpers."""

from __future__ import annotations

_STYLE = {"pass": "green", "warn": "yellow", "fail": "bold red"}


def print_check_table(title: str, results, ok: bool) -> None:
    """The rig check's results as a table, then one unwrapped line per failure."""
    from rich.console import Console
    from rich.table import Table

    from ..text import MAX_MESSAGE_CHARS, markup

    def escape(text) -> str:  # a device's answers and the checks' advice, shown as they are
        return markup(text, MAX_MESSAGE_CHARS)

    table = Table(title=escape(f"haptic rig check: {title}"), title_justify="left")
    for col in ("device", "check", "status", "value", "what to do"):
        table.add_column(col, overflow="fold")
    for r in results:
        table.add_row(
            escape(r.device),
            escape(r.check),
            f"[{_STYLE[r.status]}]{r.status}[/]",
            escape(r.value),
            escape(r.hint),
        )
    console = Console()
    console.print(table)
    fails = sum(r.status == "fail" for r in results)
    warns = sum(r.status == "warn" for r in results)
    if ok:
        console.print(f"[green]all devices pass[/]{f' ({warns} warning(s))' if warns else ''}")
        return
    console.print(
        f"[bold red]{fails} check(s) failed[/]{f', {warns} warning(s)' if warns else ''}:"
    )
    # One unwrapped line per failure, whatever the terminal width: easy to read out or paste.
    for r in results:
        if r.status == "fail":
            console.print(escape(f"  {r.device} {r.check}: {r.value} -> {r.hint}"), soft_wrap=True)
