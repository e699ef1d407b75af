"""The server's validation in a child process: the pages serve while it runs, and stopping
the server ends it at once (a thread inside an HDF5 call cannot be stopped, and one still
running kept the interpreter from exiting)."""

from __future__ import annotations

import multiprocessing as mp
import threading
from pathlib import Path

from ..errors import HapticError


def _child(path: str, conn, checked, total) -> None:
    from ..dataset.validate import validate_directory

    def progress(done: int, of: int) -> None:
        checked.value, total.value = done, of

    try:
        conn.send(("ok", validate_directory(Path(path), progress=progress)))
    except HapticError as exc:
        conn.send(("error", str(exc)))
    except Exception as exc:  # noqa: BLE001 -- said on the overview, the pages still serve
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


class BackgroundValidation:
    """Runs ``validate_directory`` for ``catalog`` and hands the report to it when done."""

    def __init__(self, catalog) -> None:
        ctx = mp.get_context()
        self._checked, self._total = ctx.Value("i", 0), ctx.Value("i", 0)
        parent, child = ctx.Pipe(duplex=False)
        args = (str(catalog.path), child, self._checked, self._total)
        self.proc = ctx.Process(target=_child, args=args, name="haptic-validate", daemon=True)
        self.proc.start()
        child.close()
        self.thread = threading.Thread(target=self._wait, args=(parent, catalog), daemon=True)
        self.thread.start()

    def _wait(self, conn, catalog) -> None:
        while not conn.poll(0.5):
            catalog.checked, catalog.total = self._checked.value, self._total.value
            if not self.proc.is_alive() and not conn.poll():
                catalog.validation_error = catalog.validation_error or "the validation ended early"
                return
        try:
            kind, value = conn.recv()
        except (EOFError, OSError):
            return
        if kind == "ok":
            catalog.set_report(value)
        else:
            catalog.validation_error = value

    def stop(self) -> None:
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(timeout=30)
