"""All or nothing for an import: grasps go into a staging folder (a temporary name that
'haptic clean' knows) and reach the dataset only once every one has been converted."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ...errors import DatasetError
from ...writes import temp_name, write_error
from ..store import DatasetStore, fsync_dir


@contextmanager
def staged_import(dest_path: Path, existing: DatasetStore | None) -> Iterator[DatasetStore]:
    """A store to write the imported grasps into; on a clean exit they join ``dest_path``
    (a new dataset is renamed into place whole, an existing one gets each file renamed in),
    on any error the staging folder goes and ``dest_path`` is as it was."""
    if existing is None:
        dest_path.parent.mkdir(parents=True, exist_ok=True)
        staging = dest_path.parent / temp_name(dest_path.name)
    else:
        staging = dest_path / temp_name("import")
    try:
        store = DatasetStore(staging)
        yield store
        if existing is None:
            os.replace(staging, dest_path)
        else:
            for p in store.grasp_paths():
                os.replace(p, dest_path / p.name)
            staging.rmdir()
        fsync_dir(dest_path)
        fsync_dir(dest_path.parent)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise write_error(dest_path, exc, DatasetError, "the imported grasps into") from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
