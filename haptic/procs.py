"""Whether a process of this host still runs: for lock notes and for the temporary files of
interrupted writes, which both name the pid that made them."""

from __future__ import annotations

import os


def pid_alive(pid: int) -> bool:
    """True while process ``pid`` exists (also one of another user's, which refuses the
    signal); False for a pid that is gone, or not a pid at all."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True
