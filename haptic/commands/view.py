"""``haptic view``: the dataset (and an evaluation report) in the browser, served locally."""

from __future__ import annotations

import click

from ._common import json_option, print_json


def _bar(console, what: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    return Progress(
        TextColumn(what, markup=False),
        BarColumn(),
        MofNCompleteColumn(),
        console=console,
        transient=True,
    )


def _with_bar(console, what: str, work) -> None:
    with _bar(console, what) as bar:
        task = bar.add_task(what, total=None)
        work(lambda done, total: bar.update(task, completed=done, total=total))


@click.command("view")
@click.argument("dataset", type=click.Path(exists=True))
@click.option(
    "--model",
    default=None,
    help="Show each grasp's top 3 per classifier with this model (a bundle path or 'lhf').",
)
@click.option(
    "--report",
    default=None,
    type=click.Path(exists=True),
    help="Add the evaluation page: the folder (or its evaluation.json) that 'haptic evaluate --report' wrote.",
)
@click.option(
    "--port",
    default=0,
    show_default="a free port",
    type=click.IntRange(0, 65535),
    help="Port on 127.0.0.1.",
)
@click.option(
    "--open", "open_browser", is_flag=True, help="Open the overview in the default browser."
)
@click.option(
    "--static",
    "static_out",
    default=None,
    type=click.Path(),
    help="Write the pages into this new folder (self-contained: open OUT/index.html) instead of serving.",
)
@json_option
def view_cmd(dataset, model, report, port, open_browser, static_out, as_json) -> None:
    """Look at DATASET in the browser: the objects, sessions and validation findings, each
    grasp's tactile frames and joint angles, and with --report an evaluation.

    The server listens on 127.0.0.1 only, answers GET only and loads nothing from any other
    host; Ctrl-C stops it. The validation runs once in the background (the overview says how
    far it is).

    \b
      haptic view recordings                    serve and print the URL
      haptic view lhf --model lhf --report out --open
      haptic view lhf --static lhf-pages        a folder to send to a colleague
    """
    from rich.console import Console

    from ..view.catalog import Catalog
    from ..view.evaluation_view import load_evaluation

    err = Console(stderr=True)
    catalog = Catalog(dataset, model=model)
    evaluation = load_evaluation(report) if report else None
    if model:
        catalog.recogniser  # noqa: B018 -- a bad model is said now, not on the first grasp page
    _with_bar(err, "reading grasps", catalog.load)
    if static_out:
        _write(err, catalog, evaluation, static_out, as_json)
    else:
        _serve(catalog, evaluation, port, open_browser, as_json)


def _write(err, catalog, evaluation, out: str, as_json: bool) -> None:
    from ..view.server import Site
    from ..view.static import write_static

    _with_bar(err, "validating", catalog.validate_now)
    with _bar(err, "writing pages") as bar:
        task = bar.add_task("pages", total=None)
        paths = write_static(
            Site(catalog, evaluation), out, lambda d, t: bar.update(task, completed=d, total=t)
        )
    _said({"static": out, "pages": len(paths), "index": f"{out}/index.html"}, as_json)


def _serve(catalog, evaluation, port: int, open_browser: bool, as_json: bool) -> None:
    import signal

    from ..view.background import BackgroundValidation
    from ..view.server import Site, make_server, url

    server = make_server(Site(catalog, evaluation, live=True), port)
    checker = BackgroundValidation(catalog)
    address = url(server)
    _said(
        {"url": address, "grasps": len(catalog.rows)}, as_json, f"serving {address} (Ctrl-C stops)"
    )
    if open_browser:
        import webbrowser

        webbrowser.open(address)
    # SIGTERM too ends the server through the finally below, so the child process goes with it
    signal.signal(signal.SIGTERM, _terminated)
    try:
        server.serve_forever()
    except (KeyboardInterrupt, _Terminated):
        pass
    finally:
        checker.stop()
        server.server_close()
    click.echo("stopped", err=True)


class _Terminated(Exception):
    pass


def _terminated(signum, frame) -> None:
    raise _Terminated


def _said(doc: dict, as_json: bool, line: str | None = None) -> None:
    if as_json:
        print_json(doc)
    else:
        click.echo(line or f"wrote {doc['pages']} pages into {doc['static']} (open {doc['index']})")


def register(cli: click.Group) -> None:
    cli.add_command(view_cmd)
