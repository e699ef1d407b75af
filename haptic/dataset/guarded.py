"""Every h5py access of the readers, guarded: a damaged file is a :class:`Problem`, never a
traceback.

h5py reports damage in a file's metadata as whichever exception its C call happened to
raise: ``OSError`` for an attribute whose heap record runs past the buffer, ``RuntimeError``
("bad heap free list") for a link lookup in a damaged symbol table, ``ValueError``,
``KeyError``, ``TypeError``, ``OverflowError`` or ``UnicodeDecodeError`` elsewhere. The
helpers here turn each into a :class:`ProblemError` carrying a ``file.damaged`` problem;
the reader's entry points (:func:`naming`) re-raise it as a one-line
:class:`~haptic.errors.DatasetError` that names the file.

Strings are read with a bound: a variable-length string is converted by HDF5 into a fixed
buffer one byte longer than the limit, so a 10 MB label is refused without being decoded
(HDF5 before 2.0 cannot convert; there the string is read whole, which the file's own size
bounds, and then measured).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import h5py
import numpy as np

from ..errors import DatasetError
from . import limits as L

#: what h5py raises for damage in a file's metadata or data
H5_ERRORS = (
    OSError,
    RuntimeError,
    ValueError,
    KeyError,
    TypeError,
    OverflowError,
    UnicodeDecodeError,
)
DAMAGED_HINT = "the file is truncated or corrupt; record, import or pack it again"


@dataclass(frozen=True)
class Problem:
    code: str
    message: str
    hint: str = ""
    #: False where the rest of the file can still be decoded and checked (validate goes on)
    fatal: bool = True

    def error(self, where: str | os.PathLike) -> DatasetError:
        return DatasetError(
            f"{where}: [{self.code}] {self.message}",
            hint=self.hint or "run 'haptic validate' on the dataset",
        )


class ProblemError(DatasetError):
    """A problem found by a guarded access; :func:`naming` adds the file's name. Raised
    outside :func:`naming` it is still one line (without the file)."""

    def __init__(self, problem: Problem) -> None:
        super().__init__(f"[{problem.code}] {problem.message}", hint=problem.hint or None)
        self.problem = problem


def first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:160]


def damaged(what: str, exc: BaseException) -> Problem:
    return Problem("file.damaged", f"{what} cannot be read ({first_line(exc)})", DAMAGED_HINT)


@contextmanager
def guard(what: str) -> Iterator[None]:
    """Around one h5py call: its exceptions become a ``file.damaged`` ProblemError."""
    try:
        yield
    except ProblemError:
        raise
    except H5_ERRORS as exc:
        raise ProblemError(damaged(what, exc)) from None


@contextmanager
def naming(where: str | os.PathLike) -> Iterator[None]:
    """Around a reader's work on one file: a ProblemError becomes the DatasetError naming it."""
    try:
        yield
    except ProblemError as exc:
        raise exc.problem.error(where) from None


def problems_guarded(what: str, *, with_rows: bool = False) -> Callable:
    """For the metadata checks that return a list of problems (``(rows, problems)`` with
    ``with_rows``): h5py's exceptions anywhere in them become one ``file.damaged`` problem."""

    def wrap(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def inner(*args, **kw):
            try:
                return fn(*args, **kw)
            except ProblemError as exc:
                p = [exc.problem]
            except H5_ERRORS as exc:
                p = [damaged(what, exc)]
            return (0, p) if with_rows else p

        return inner

    return wrap


# --------------------------------------------------------------------------- links, nodes
def link(group: h5py.Group, name: str, where: str = ""):
    """The link ``name`` of ``group`` (None where absent), without following it."""
    with guard(f"the link /{where or name}"):
        return group.get(name, getlink=True)


def has(group: h5py.Group, name: str, where: str = "") -> bool:
    return link(group, name, where) is not None


def child(group: h5py.Group, name: str, where: str = ""):
    with guard(f"/{where or name}"):
        return group[name]


def keys(group: h5py.Group, where: str = "") -> list[str]:
    """The names in a group, at most ``limits.MAX_GROUP_MEMBERS`` (counted before listed)."""
    with guard(f"the members of /{where}"):
        n = group.id.get_num_objs()
        if n > L.MAX_GROUP_MEMBERS:
            raise ProblemError(
                Problem(
                    "schema.members",
                    f"/{where} holds {n} members (at most {L.MAX_GROUP_MEMBERS})",
                    "the file was written by another program or edited by hand",
                )
            )
        return list(group.keys())


def read(ds: h5py.Dataset, where: str, sel=()) -> np.ndarray:
    with guard(f"/{where}"):
        return ds[sel]


def shape(ds: h5py.Dataset, where: str) -> tuple:
    with guard(f"/{where}"):
        return tuple(ds.shape)


# --------------------------------------------------------------------------- attributes
# ``obj``: an HDF5 object or its ``.attrs``
def _attrs(obj):
    return getattr(obj, "attrs", obj)


def attr_names(obj, where: str) -> list[str]:
    with guard(f"the attributes of {where}"):
        return list(_attrs(obj).keys())


def has_attr(obj, name: str, where: str = "the file") -> bool:
    with guard(f"the attributes of {where}"):
        return name in _attrs(obj)


def attr_scalar(obj, name: str, where: str = "the file"):
    """A scalar attribute for a type check (None where absent): a number as stored, a
    string read within the text limit, else the name of what it is (an array, a record)."""
    what = f"attribute {name!r} of {where}"
    attrs = _attrs(obj)
    with guard(what):
        if name not in attrs:
            return None
        aid = attrs.get_id(name)
        dt, shp = aid.dtype, aid.shape
        if isinstance(aid.get_type(), h5py.h5t.TypeStringID):
            return attr_str(attrs, name, where=where)
        if dt.kind not in "biuf" or dt.names or shp != ():
            return f"a {dt} value of shape {shp}"
        return attrs[name]


def attr_str(obj, name: str, default: str = "", *, where: str = "the file", limit: int = 0) -> str:
    """A string attribute, read within ``limit`` bytes (``limits.MAX_TEXT_BYTES`` by
    default); a longer one, an array of many strings or invalid UTF-8 is a ProblemError."""
    limit = limit or L.MAX_TEXT_BYTES
    what = f"attribute {name!r} of {where}"
    attrs = _attrs(obj)
    with guard(what):
        if name not in attrs:
            return default
        aid = attrs.get_id(name)
        npoints = aid.get_space().get_simple_extent_npoints()
        tid = aid.get_type()
    if npoints > L.MAX_TEXT_ITEMS:
        raise ProblemError(
            Problem("schema.attrs", f"{what} holds {npoints} values (at most {L.MAX_TEXT_ITEMS})")
        )
    if not isinstance(tid, h5py.h5t.TypeStringID):
        with guard(what):
            v = attrs[name]  # a number (validate's checks name it where it matters)
        return ",".join(str(x) for x in np.ravel(v).tolist()) if np.ndim(v) else str(v)
    if not tid.is_variable_str():
        if tid.get_size() * npoints > limit:
            raise _too_long(what, limit)
        # a fixed-size string is bounded by its size already; read as stored, so that an
        # embedded NUL reaches the name checks rather than ending the text where it stands
        with guard(what):
            v = attrs[name]
        raw = [x if isinstance(x, bytes) else str(x).encode("utf-8") for x in np.ravel(v)]
        return ",".join(_decode(raw, what))
    values = _bounded_strings(aid, tid, npoints, limit, what, lambda: attrs[name])
    return ",".join(values)


def _decode(raw: list[bytes], what: str) -> list[str]:
    try:
        return [x.decode("utf-8") for x in raw]
    except UnicodeDecodeError:
        raise ProblemError(Problem("schema.attrs", f"{what} is not valid UTF-8")) from None


def _too_long(what: str, limit: int) -> ProblemError:
    return ProblemError(
        Problem(
            "schema.attrs",
            f"{what} is longer than {limit} bytes",
            "haptic writes short text attributes; the file was edited or forged",
        )
    )


#: what a bounded string read may allocate beyond the process's current address space
STRING_READ_HEADROOM_BYTES = 256 * 2**20


@contextmanager
def address_space_capped(headroom: int = STRING_READ_HEADROOM_BYTES) -> Iterator[None]:
    """The process's address space capped at its current size plus ``headroom`` for the
    block (Linux; elsewhere nothing changes). HDF5 allocates a variable-length string's
    buffer from the length its reference declares before it finds that the heap object is
    shorter, so one damaged reference would cost up to 4 GB; under the cap that allocation
    fails, and HDF5 reports it as the read error it is."""
    try:
        import resource

        with open("/proc/self/statm") as fh:
            vm_bytes = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    except (OSError, ValueError, ImportError):
        yield
        return
    cap = vm_bytes + headroom
    if soft != resource.RLIM_INFINITY:
        cap = min(cap, soft)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    try:
        resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    except (OSError, ValueError):
        yield
        return
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _no_conversion(exc: BaseException) -> bool:
    """HDF5's word for a conversion it does not have (variable to fixed strings before 2.0);
    any other failure of a bounded read is damage, and is not retried unbounded."""
    return "conversion path" in str(exc)


def _bounded_strings(aid, tid, npoints: int, limit: int, what: str, whole) -> list[str]:
    mtype = h5py.h5t.C_S1.copy()
    mtype.set_size(limit + 1)
    mtype.set_cset(tid.get_cset())
    buf = np.zeros(aid.shape, dtype=f"S{limit + 1}")
    try:
        with address_space_capped():
            aid.read(buf, mtype=mtype)
        raw = [bytes(x) for x in np.ravel(buf)]
    except H5_ERRORS as exc:
        if not _no_conversion(exc):
            raise ProblemError(damaged(what, exc)) from None
        # an HDF5 that cannot convert variable to fixed strings: read whole, then measure
        with guard(what), address_space_capped():
            v = whole()
        raw = [x if isinstance(x, bytes) else str(x).encode("utf-8") for x in np.ravel(v)]
    if any(len(x) > limit for x in raw):
        raise _too_long(what, limit)
    return _decode(raw, what)


def dataset_strings(ds: h5py.Dataset, where: str, *, limit: int = 0) -> list[str]:
    """A 1-D dataset of strings, each read within ``limit`` bytes (see :func:`attr_str`)."""
    limit = limit or L.MAX_TEXT_BYTES
    what = f"/{where}"
    with guard(what):
        tid = ds.id.get_type()
        n = ds.shape[0] if ds.ndim else 1
    if not isinstance(tid, h5py.h5t.TypeStringID):
        raise ProblemError(Problem("pack.dtype", f"{what} is not a dataset of strings"))
    if not tid.is_variable_str() and tid.get_size() > limit:
        raise _too_long(what, limit)
    mtype = h5py.h5t.C_S1.copy()
    mtype.set_size(limit + 1)
    mtype.set_cset(tid.get_cset())
    # in blocks: the bounded buffer stays a few MB whatever the row count
    block = max(1, 2**23 // (limit + 1))
    buf = np.zeros((min(n, block),), dtype=f"S{limit + 1}")
    raw: list[bytes] = []
    try:
        fspace = ds.id.get_space()
        for start in range(0, n, block):
            count = min(block, n - start)
            fspace.select_hyperslab((start,), (count,))
            with address_space_capped():
                ds.id.read(h5py.h5s.create_simple((count,)), fspace, buf[:count], mtype=mtype)
            raw += [bytes(x) for x in buf[:count]]
    except H5_ERRORS as exc:
        if not _no_conversion(exc):
            raise ProblemError(damaged(what, exc)) from None
        with guard(what), address_space_capped():
            raw = [x if isinstance(x, bytes) else str(x).encode("utf-8") for x in np.ravel(ds[()])]
    if any(len(x) > limit for x in raw):
        raise _too_long(f"a string of {what}", limit)
    try:
        return [x.decode("utf-8") for x in raw]
    except UnicodeDecodeError:
        raise ProblemError(Problem("file.damaged", f"{what} holds invalid UTF-8")) from None
