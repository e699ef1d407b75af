"""What the pages show, read once: a row per grasp (attributes only), the validation report
(the ``validate`` library code), and per grasp its arrays and raw streams on demand (cached).

Nothing here writes: the server is read-only, and a URL never reaches the file system (a
page name is looked up among the grasp files listed at start).
"""

from __future__ import annotations

import re
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from ..errors import DatasetError
from ..grasp import Grasp

SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
#: grasp details kept in memory (a grasp with its raw streams is a few MB at most)
DETAIL_CACHE = 64


@dataclass(frozen=True)
class GraspRow:
    """One grasp as the overview lists it (read from the file's attributes and shapes)."""

    key: str  #: the page name: the uuid where it is URL-safe and unique, else "n<index>"
    file: str
    uuid: str
    label: str
    session_id: str
    operator: str
    source: str
    started_utc: str
    modalities: tuple[str, ...]
    raw_streams: tuple[str, ...]
    readable: bool = True
    problem: str = ""  #: why the file could not be read (validate says more)

    @property
    def page(self) -> str:
        return f"grasp/{self.key}.html"


def _row(path: Path, key: str) -> GraspRow:
    from ..dataset import guarded as G
    from ..dataset import schema as S
    from ..dataset.hdf5io import _str_attr
    from ..dataset.reader import grasp_file_problems, open_h5

    with open_h5(path) as f, G.naming(path.name):
        fatal = [p for p in grasp_file_problems(f) if p.fatal]
        if fatal:
            raise fatal[0].error(path.name)
        res = G.child(f, S.GROUP_RESAMPLED)
        raw = sorted(G.keys(G.child(f, S.GROUP_RAW), S.GROUP_RAW)) if G.has(f, S.GROUP_RAW) else []
        return GraspRow(
            key=key,
            file=path.name,
            uuid=_str_attr(f.attrs, S.ATTR_UUID),
            label=_str_attr(f.attrs, S.ATTR_LABEL),
            session_id=_str_attr(f.attrs, S.ATTR_SESSION_ID),
            operator=_str_attr(f.attrs, S.ATTR_OPERATOR),
            source=_str_attr(f.attrs, S.ATTR_SOURCE),
            started_utc=_str_attr(f.attrs, S.ATTR_STARTED_UTC),
            modalities=tuple(m for m in S.MODALITIES if G.has(res, m)),
            raw_streams=tuple(raw),
        )


def _keys(paths: list[Path]) -> list[str]:
    from ..dataset import schema as S

    ids = [S.uuid_from_file_name(p.name) or "" for p in paths]
    seen = Counter(ids)
    return [u if SAFE_ID.match(u) and seen[u] == 1 else f"n{i}" for i, u in enumerate(ids, start=0)]


@dataclass
class Catalog:
    """A dataset directory, as the pages need it."""

    path: Path
    model: str | None = None
    _details: dict = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    report: object = None  #: validate.ValidationReport once validate_now has run
    findings_by_file: dict = field(default_factory=dict, repr=False)
    checked: int = 0
    total: int = 0
    validation_error: str = ""
    _rows: list | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        from ..dataset.store import DatasetStore

        self.path = Path(self.path)
        if self.path.is_file():
            raise DatasetError(
                f"{self.path} is a packed file; haptic view reads a dataset directory",
                hint="give the directory the pack was made from",
            )
        self._paths = DatasetStore(self.path, create=False).grasp_paths()
        if not self._paths:
            raise DatasetError(
                f"{self.path} holds no grasp files (*.h5): not a dataset",
                hint="give a dataset directory (haptic import ... -o DIR makes one)",
            )

    def load(self, progress: Callable[[int, int], None] | None = None) -> list[GraspRow]:
        """Read every grasp's row once (attributes and shapes, not the arrays)."""
        if self._rows is None:
            out = []
            keys = _keys(self._paths)
            for i, (p, key) in enumerate(zip(self._paths, keys, strict=True)):
                try:
                    out.append(_row(p, key))
                except DatasetError as exc:
                    out.append(_unreadable(p, key, str(exc)))
                if progress:
                    progress(i + 1, len(keys))
            self._rows = out
        return self._rows

    @property
    def rows(self) -> list[GraspRow]:
        return self.load()

    @cached_property
    def by_key(self) -> dict[str, GraspRow]:
        return {r.key: r for r in self.rows}

    def validate_now(self, progress: Callable[[int, int], None] | None = None) -> None:
        """Run the validation here (the same checks as ``haptic validate``); the server runs
        it in a child process instead (background.py)."""
        from ..dataset.validate import validate_directory

        try:
            self.set_report(validate_directory(self.path, progress=progress))
        except DatasetError as exc:
            self.validation_error = str(exc)

    def set_report(self, report) -> None:
        by_file: dict[str, list] = {}
        for f in report.findings:
            by_file.setdefault(f.file or "", []).append(f)
        self.findings_by_file = by_file
        self.report = report

    def findings_for(self, file: str) -> list | None:
        """The file's findings, or None while the validation is still running."""
        return None if self.report is None else self.findings_by_file.get(file, [])

    def grasp(self, row: GraspRow) -> Grasp:
        from ..dataset.reader import read_grasp

        return read_grasp(self.path / row.file, raw=True)

    def detail(self, row: GraspRow):
        """The grasp page's values (cached: the last DETAIL_CACHE grasps looked at)."""
        from .grasp_view import grasp_detail

        with self._lock:
            hit = self._details.get(row.key)
        if hit is not None:
            return hit
        value = grasp_detail(self, row)
        with self._lock:
            if len(self._details) >= DETAIL_CACHE:
                self._details.pop(next(iter(self._details)))
            self._details[row.key] = value
        return value

    @cached_property
    def recogniser(self):
        if self.model is None:
            return None
        from ..classify.recognise import Recogniser

        return Recogniser(self.model)


def _unreadable(p: Path, key: str, why: str) -> GraspRow:
    return GraspRow(key, p.name, "", "", "", "", "", "", (), (), readable=False, problem=why)
