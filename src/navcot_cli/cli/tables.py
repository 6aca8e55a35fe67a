"""The rich tables commands print (rich is imported only when a table is shown)."""

from __future__ import annotations

from collections.abc import Callable

METRIC_COLUMNS = (
    ("TL", "tl"),
    ("NE", "ne"),
    ("OSR", "osr"),
    ("SR", "sr"),
    ("SPL", "spl"),
    ("CLS", "cls"),
    ("nDTW", "ndtw"),
    ("SDTW", "sdtw"),
)


def print_metrics(title: str, rows: list[tuple[str | None, dict]], err: bool = False) -> None:
    """One row of TL..SDTW per (agent name, scores); the agent column only when rows are named.
    `err`: on stderr (when stdout carries data)."""
    from rich.console import Console
    from rich.table import Table

    named = any(name is not None for name, _ in rows)
    table = Table(title=title)
    if named:
        table.add_column("agent")
    for col, _ in METRIC_COLUMNS:
        table.add_column(col, justify="right")
    for name, scores in rows:
        cells = [f"{scores[k]:.2f}" for _, k in METRIC_COLUMNS]
        table.add_row(*([name] if named else []), *cells)
    Console(stderr=err).print(table)


def print_fields(
    title: str, fields: dict, header: str = "what", value: Callable[[object], str] = str, err: bool = False
) -> None:
    """A two-column table: field name, formatted value."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column(header)
    table.add_column("value", justify="right")
    for k, v in fields.items():
        table.add_row(k, value(v))
    Console(stderr=err).print(table)


def print_plan(title: str, plan: dict, json_out: bool) -> None:
    """A `--dry-run` plan: one JSON object on stdout, or its field table."""
    if json_out:
        import json

        print(json.dumps(plan))
        return
    from ..models.weights.plan import table_rows

    print_fields(title, table_rows(plan), header="plan")


def print_counts(title: str, stats: dict, as_json: bool, out) -> None:
    """A labelling command's counts as a table or JSON: on stdout, or on stderr when its data went to
    stdout (--out -)."""
    import json

    import typer

    err = str(out) == "-"
    if as_json:
        typer.echo(json.dumps(stats, ensure_ascii=False), err=err)
        return
    print_fields(
        title,
        stats,
        value=lambda v: json.dumps(v, ensure_ascii=False) if isinstance(v, (list, dict)) else str(v),
        err=err,
    )
