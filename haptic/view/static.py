"""``--static OUT``: the served pages as a folder of files (open OUT/index.html anywhere).

The folder is written beside OUT under a temporary name and renamed to OUT when complete, so
an interrupted export leaves no half folder under OUT's name.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from ..errors import HapticError
from ..writes import temp_name, write_error
from . import pages


def site_paths(site) -> list[str]:
    out = [pages.OVERVIEW]
    if site.evaluation is not None:
        out.append(pages.EVALUATION)
    out += [r.page for r in site.catalog.rows if r.readable]
    return out + [f"static/{n}" for n in sorted(site.static)]


def write_static(
    site, out: str | os.PathLike, progress: Callable[[int, int], None] | None = None
) -> list[str]:
    """Write every page of ``site`` into the new folder ``out``; returns the site paths."""
    final = Path(out)
    if final.exists() and (not final.is_dir() or any(final.iterdir())):
        raise HapticError(
            f"{final} already exists and is not an empty folder",
            hint="give a new folder for --static; nothing was written",
        )
    paths = site_paths(site)
    tmp = final.parent / temp_name(final.name)
    try:
        for i, p in enumerate(paths):
            body, _ = site.render(p)
            target = tmp / p
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(body)
            if progress:
                progress(i + 1, len(paths))
        if final.exists():
            final.rmdir()
        os.replace(tmp, final)
    except OSError as exc:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise write_error(final, exc, HapticError, "the static pages") from None
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise
    return paths
