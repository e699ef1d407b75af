"""``haptic validate``: check a dataset directory or a packed file offline.

Every problem is a :class:`Finding` about one grasp file (or the dataset as a whole) with a
severity, a stable code and a hint. A damaged file is a finding about that file and never
stops the others. Thresholds are named constants below; docs/dataset.md lists the codes.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path

import h5py
import numpy as np

from ..grasp import KINESTHETIC_CHANNELS, Grasp
from . import schema as S
from .guarded import ProblemError
from .hdf5io import _str_attr, decode_grasp
from .rawcheck import raw_findings, resample_params_problem
from .reader import (
    array_problems,
    grasp_file_problems,
    grasp_value_problems,
    packed_file_problems,
    packed_source_file,
    value_problems,
)
from .store import DatasetStore

SEVERITIES = ("info", "warn", "error")

#: a frame with more than this fraction of its sensels at full scale is saturated
SATURATED_FRACTION = 0.10
#: a sensel that reads 0 inside a contact (its 4 neighbours all above this, raw units) ...
DEAD_NEIGHBOUR_MIN = 20.0
#: ... in at least this fraction of the tactile grasps (and at least DEAD_MIN_GRASPS) is dead
DEAD_FRACTION = 0.05
DEAD_MIN_GRASPS = 3
#: a joint whose resampled angle spans less than this (deg) did not move
STUCK_RANGE_DEG = 0.05
#: plausible range of every joint angle (deg); outside it the sensor or calibration is off
JOINT_LIMITS_DEG = {
    "theta_2l": (-10.0, 150.0),
    "theta_2r": (-10.0, 150.0),
    "theta_al": (-10.0, 180.0),
    "theta_ar": (-10.0, 180.0),
}
#: the largest class may be at most this many times the smallest
IMBALANCE_RATIO = 2.0
#: fewer grasps than this of one object is too few to train on
FEW_GRASPS = 5
#: RMS distance, relative to the modality's spread over the dataset, below which two
#: grasps of one object count as near-duplicates (published real grasps: >= 0.02)
NEAR_DUPLICATE_REL = 0.005
#: tolerance of the "resampled follows from raw" check
RESAMPLE_ATOL_DEG = 0.05
RESAMPLE_ATOL_TACTILE = 0.5
#: rows per block of the near-duplicate distance matrix
_BLOCK = 512


@dataclass
class Finding:
    severity: str  #: info, warn or error
    code: str
    message: str
    file: str | None = None  #: the grasp file (name within the dataset), None for the dataset
    hint: str = ""


@dataclass
class ValidationReport:
    path: str
    kind: str  #: "directory" or "packed"
    grasps_checked: int = 0
    findings: list[Finding] = field(default_factory=list)

    def count(self, severity: str) -> int:
        return sum(1 for f in self.findings if f.severity == severity)

    def fails(self, threshold: str = "error") -> bool:
        level = SEVERITIES.index(threshold)
        return any(SEVERITIES.index(f.severity) >= level for f in self.findings)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "kind": self.kind,
            "grasps_checked": self.grasps_checked,
            "counts": {s: self.count(s) for s in SEVERITIES},
            "files_with_errors": sorted(
                {f.file for f in self.findings if f.severity == "error" and f.file}
            ),
            "findings": [asdict(f) for f in self.findings],
        }


@dataclass
class _Row:
    """What the dataset-wide checks need of one grasp (small: no full tactile arrays)."""

    file: str
    uuid: str
    label: str
    group: str
    kin_hash: str | None
    tac_hash: str | None
    kin_fp: np.ndarray | None  #: (164,) float32
    tac_fp: np.ndarray | None  #: (21*7*10,) pooled
    holes: np.ndarray | None  #: (28, 50) bool, sensels 0 inside the contact


class _Collector:
    def __init__(self) -> None:
        self.findings: list[Finding] = []

    def add(
        self, severity: str, code: str, message: str, file: str | None = None, hint: str = ""
    ) -> None:
        self.findings.append(Finding(severity, code, message, file, hint))


# --------------------------------------------------------------------------- arrays
def _array_hash(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype="<f4").tobytes()).hexdigest()


def _pool_tactile(t: np.ndarray) -> np.ndarray:
    return t.reshape(S.TACTILE_SHAPE[0], 7, 4, 10, 5).mean(axis=(2, 4)).ravel().astype(np.float32)


def _holes(t: np.ndarray) -> np.ndarray:
    frame = t[int(np.argmax(t.reshape(t.shape[0], -1).sum(axis=1)))]
    p = np.pad(frame, 1)
    nb = np.minimum.reduce([p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]])
    return (frame == 0) & (nb > DEAD_NEIGHBOUR_MIN)


def check_arrays(
    c: _Collector,
    file: str,
    label: str,
    kin: np.ndarray | None,
    tac: np.ndarray | None,
    steps: tuple[int, int] | None = None,
) -> _Row | None:
    """Shape, dtype and value checks of the resampled arrays; the row for the dataset checks
    (None when the arrays are too broken to compare). ``steps``: a grasp stopped early, whose
    first (kinesthetic, tactile) rows were recorded (the NaN after them are checked by
    :func:`haptic.dataset.stopped.stop_problems`); its values are checked in those rows, and
    it takes no part in the near-duplicate comparison (its NaN rows have no distance)."""
    ok = True
    for name, arr, n in ((S.DS_KINESTHETIC, kin, 0), (S.DS_TACTILE, tac, 1)):
        if arr is None:
            continue
        rows = arr if steps is None else arr[: steps[n]]
        problems = array_problems(name, arr.shape, arr.dtype) or value_problems(name, rows)
        # the range of tactile values is a finding of its own below, and does not stop the row
        for p in problems:
            if p.code != "tactile.range":
                c.add("error", p.code, p.message, file, p.hint)
                ok = False
    if not ok:
        return None
    full = (kin, tac)
    if steps is not None:
        kin = kin[: steps[0]] if kin is not None else None
        tac = tac[: steps[1]] if tac is not None else None
    if kin is not None:
        rng = kin.max(axis=0) - kin.min(axis=0)
        for k, ch in enumerate(KINESTHETIC_CHANNELS):
            lo, hi = JOINT_LIMITS_DEG[ch]
            if kin[:, k].min() < lo or kin[:, k].max() > hi:
                c.add(
                    "warn",
                    "joint.limits",
                    f"{ch} reaches {kin[:, k].min():.1f}..{kin[:, k].max():.1f} deg, outside {lo}..{hi}",
                    file,
                    "check the calibration of this joint (haptic config show)",
                )
        stuck = [ch for k, ch in enumerate(KINESTHETIC_CHANNELS) if rng[k] < STUCK_RANGE_DEG]
        if stuck and len(stuck) < len(KINESTHETIC_CHANNELS):
            c.add(
                "warn",
                "joint.stuck",
                f"{', '.join(stuck)} did not move during the grasp "
                f"(range < {STUCK_RANGE_DEG} deg) while the others did",
                file,
                "a rigid object can stop a distal joint; otherwise check that sensor's wiring",
            )
        elif stuck:
            c.add(
                "warn",
                "joint.stuck",
                "no joint moved during the grasp",
                file,
                "the gripper did not close: check the servos and the EP",
            )
    holes = None
    if tac is not None:
        for p in value_problems(S.DS_TACTILE, tac):
            c.add("error", p.code, p.message, file, p.hint)
        sat = (tac >= S.TACTILE_MAX).reshape(tac.shape[0], -1).mean(axis=1)
        if sat.max() > SATURATED_FRACTION:
            c.add(
                "warn",
                "tactile.saturated",
                f"{sat.max():.0%} of the sensels are at full scale in frame {int(sat.argmax())}",
                file,
                "lower the Tekscan sensitivity or the EP's pwm_max",
            )
        if tac.max() <= 0:
            c.add(
                "warn",
                "tactile.no_contact",
                "the tactile sensor saw no contact at all",
                file,
                "check the sensor connection and that the object touches the fixed finger",
            )
        holes = _holes(tac)
    return _Row(
        file=file,
        uuid="",
        label=label,
        group="",
        kin_hash=_array_hash(full[0]) if kin is not None else None,
        tac_hash=_array_hash(full[1]) if tac is not None else None,
        kin_fp=kin.ravel().astype(np.float32) if kin is not None and steps is None else None,
        tac_fp=_pool_tactile(tac) if tac is not None and steps is None else None,
        holes=holes,
    )


# --------------------------------------------------------------------------- raw streams
def _check_raw(c: _Collector, file: str, g: Grasp) -> None:
    for severity, p in raw_findings(g):
        c.add(severity, p.code, p.message, file, p.hint)


def _check_pwm_followed(c: _Collector, file: str, g: Grasp) -> None:
    from .pwm_follow import PWM_FOLLOW_TOL, pwm_disagreements

    for d in pwm_disagreements(g):
        c.add(
            "error",
            "ep.pwm_mismatch",
            f"the {d.finger} servo did not drive the commanded PWM for {d.off_s:.1f} s of the "
            f"{d.window_s:.1f} s squeeze (Present PWM {100 * d.present_frac:.0f} % while "
            f"commanded {100 * d.commanded_frac:.0f} %, off by more than "
            f"{100 * PWM_FOLLOW_TOL:.0f} % of full scale)",
            file,
            "its torque went off or it restarted during the EP (another program on the bus, "
            "a power cycle, a stalled host); record the grasp again",
        )


def _check_resampled_follow(c: _Collector, file: str, g: Grasp) -> None:
    has_kin_raw = g.servos is not None and g.potentiometers is not None
    has_tac_raw = g.tactile_raw is not None and len(g.tactile_raw.t_s) > 0
    if not (has_kin_raw or has_tac_raw):
        return
    from ..signal import resample_grasp

    p = resample_params_problem(g.resample or {})
    if p is not None:
        c.add("error", p.code, p.message, file, p.hint)
        return
    try:
        res = resample_grasp(g)
    except Exception as exc:  # noqa: BLE001 -- any failure of re-derivation is a finding
        c.add(
            "error",
            "resample.failed",
            f"the raw streams cannot be resampled again: {exc}",
            file,
            "the raw streams are incomplete or the stored resample parameters are wrong",
        )
        return
    for name, stored, derived, atol, unit in (
        (
            "kinesthetic",
            g.kinesthetic,
            res.kinesthetic if has_kin_raw else None,
            RESAMPLE_ATOL_DEG,
            "deg",
        ),
        (
            "tactile",
            g.tactile,
            res.tactile if has_tac_raw else None,
            RESAMPLE_ATOL_TACTILE,
            "units",
        ),
    ):
        if derived is None:
            continue
        if stored is None:
            c.add(
                "warn",
                "resample.missing",
                f"raw streams give {name} but the grasp stores none",
                file,
            )
            continue
        if stored.shape != derived.shape:
            c.add(
                "error",
                "resample.mismatch",
                f"{name} is {stored.shape} but its raw streams give {derived.shape}",
                file,
            )
            continue
        diff = np.abs(stored.astype(np.float64) - derived)
        # a stopped grasp's steps after the stop are NaN on both sides, and only there
        same_nan = np.array_equal(np.isnan(stored), np.isnan(derived))
        err = float(np.nanmax(diff)) if same_nan and not np.all(np.isnan(diff)) else np.inf
        if not err <= atol:
            c.add(
                "error",
                "resample.mismatch",
                f"stored {name} differs from the one its raw streams "
                f"give by up to {err:.3g} {unit} (tolerance {atol})",
                file,
                "the resampled arrays were edited or computed from other streams; resample again",
            )


def _check_attrs(c: _Collector, file: str, g: Grasp, name: str) -> None:
    shared = {p.code: p for p in grasp_value_problems(g)}
    if "label.missing" in shared:
        p = shared["label.missing"]
        c.add("error", p.code, p.message, file, p.hint)
    elif g.label != g.label.strip() or g.label.endswith("_"):
        c.add(
            "warn",
            "label.odd",
            f"label {g.label!r} has leading/trailing spaces or a trailing '_'",
            file,
        )
    if "source.unknown" in shared:
        c.add("error", "source.unknown", shared["source.unknown"].message, file)
    for p in grasp_value_problems(g):
        if p.code in ("name.control", "stop.steps"):  # one per attribute or array
            c.add("error", p.code, p.message, file, p.hint)
    if g.early_stop is not None:
        top, prob = g.early_stop.top
        c.add(
            "info",
            "stop.early",
            f"the squeeze was stopped at {100 * g.early_stop.fraction:.0f} % once sure "
            f"({top} {100 * prob:.0f} %, threshold {100 * g.early_stop.threshold:.0f} %): "
            f"{g.early_stop.kinesthetic_steps} of {S.KINESTHETIC_STEPS} kinesthetic and "
            f"{g.early_stop.tactile_steps} of {S.TACTILE_STEPS} tactile steps recorded",
            file,
        )
    if g.started_utc:
        try:
            datetime.fromisoformat(g.started_utc)
        except ValueError:
            c.add(
                "warn",
                "started_utc.invalid",
                f"started_utc {g.started_utc!r} is not ISO 8601",
                file,
            )
    elif g.source != "imported":
        c.add("warn", "started_utc.missing", "the grasp has no start time", file)
    uid = S.uuid_from_file_name(name)
    if uid is not None and uid != g.uuid:
        c.add(
            "warn",
            "uuid.file_name",
            f"file name says uuid {uid} but the file holds {g.uuid}",
            file,
            "the file was renamed; rename it back to <label>--<uuid>.h5",
        )
    if "modality.none" in shared:
        c.add("error", "modality.none", shared["modality.none"].message, file)
    if "text.control" in shared:
        p = shared["text.control"]
        c.add("error", p.code, p.message, file, p.hint)


# --------------------------------------------------------------------------- one grasp file
def check_grasp_file(c: _Collector, path: Path, name: str, *, resample: bool = True) -> _Row | None:
    try:
        f = h5py.File(path, "r")
    except Exception as exc:  # noqa: BLE001 -- not HDF5, truncated, unreadable: a finding, never a crash
        c.add(
            "error",
            "file.unreadable",
            f"not a readable HDF5 file ({_first_line(exc)})",
            name,
            "the file is truncated, corrupt or of another kind; move it out of the dataset",
        )
        return None
    try:
        with f:
            return _check_open_file(c, f, name, resample=resample)
    except ProblemError as exc:
        c.add("error", exc.problem.code, exc.problem.message, name, exc.problem.hint)
        return None
    except Exception as exc:  # noqa: BLE001
        c.add(
            "error",
            "file.damaged",
            f"the file cannot be read to the end ({_first_line(exc)})",
            name,
            "the file is truncated or corrupt; record or import the grasp again",
        )
        return None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:160]


def _check_open_file(c: _Collector, f: h5py.File, name: str, *, resample: bool) -> _Row | None:
    # the checked reader's layout checks, from metadata only: nothing is read before they pass
    problems = grasp_file_problems(f)
    for p in problems:
        c.add("error", p.code, p.message, name, p.hint)
    if any(p.fatal for p in problems):
        return None
    g = decode_grasp(f, name, raw=True)
    _check_attrs(c, name, g, name)
    stop = g.early_stop
    steps = (stop.kinesthetic_steps, stop.tactile_steps) if stop is not None else None
    row = check_arrays(c, name, g.label, g.kinesthetic, g.tactile, steps)
    _check_raw(c, name, g)
    _check_pwm_followed(c, name, g)
    if resample and row is not None:
        _check_resampled_follow(c, name, g)
    if row is not None:
        row.uuid, row.group = g.uuid, str(g.provenance.get("group") or g.uuid)
    return row


# --------------------------------------------------------------------------- the dataset
def _check_dataset(c: _Collector, rows: list[_Row]) -> None:
    if not rows:
        c.add("warn", "dataset.empty", "the dataset holds no readable grasp")
        return
    by_uuid: dict[str, list[str]] = defaultdict(list)
    for r in rows:
        by_uuid[r.uuid].append(r.file)
    for uid, files in by_uuid.items():
        if len(files) > 1:
            for f in files:
                c.add(
                    "error",
                    "duplicate.uuid",
                    f"grasp {uid} is stored {len(files)} times ({', '.join(files)})",
                    f,
                    "keep one copy",
                )
    counts: dict[str, int] = defaultdict(int)
    for r in rows:
        counts[r.label] += 1
    if len(counts) == 1:
        c.add(
            "info",
            "classes.single",
            f"one object only ({next(iter(counts))}); nothing to classify yet",
        )
    elif len(counts) > 1:
        lo, hi = min(counts.values()), max(counts.values())
        if hi > IMBALANCE_RATIO * lo:
            small = sorted(k for k, v in counts.items() if v == lo)
            big = sorted(k for k, v in counts.items() if v == hi)
            c.add(
                "warn",
                "classes.imbalance",
                f"class imbalance: {hi} grasps of {', '.join(big[:3])} but "
                f"{lo} of {', '.join(small[:3])}",
                None,
                "record more grasps of the small classes",
            )
    for label, n in sorted(counts.items()):
        if n < FEW_GRASPS and len(counts) > 1:
            c.add(
                "warn",
                "classes.few",
                f"only {n} grasp(s) of {label}",
                None,
                f"at least {FEW_GRASPS} per object are needed to train and test",
            )
    _check_duplicates(c, rows)
    _check_dead_sensels(c, rows)


def _check_duplicates(c: _Collector, rows: list[_Row]) -> None:
    for modality, key in (("kinesthetic", "kin_hash"), ("tactile", "tac_hash")):
        same: dict[str, list[_Row]] = defaultdict(list)
        for r in rows:
            h = getattr(r, key)
            if h is not None:
                same[h].append(r)
        for dup in same.values():
            if len(dup) < 2:
                continue
            labels = sorted({r.label for r in dup})
            dup.sort(key=lambda r: _natural(r.group if r.group != r.uuid else r.file))
            names = ", ".join(r.group if r.group != r.uuid else r.file for r in dup[:8])
            more = f" and {len(dup) - 8} more" if len(dup) > 8 else ""
            if len(labels) > 1:
                c.add(
                    "error",
                    "duplicate.across_labels",
                    f"{len(dup)} grasps labelled "
                    f"{', '.join(labels)} have identical {modality} arrays ({names}{more})",
                    dup[0].file,
                    "one of the labels is wrong, or a file was copied",
                )
            elif len(dup) == 2:
                c.add(
                    "warn",
                    "duplicate.data",
                    f"2 grasps of {labels[0]} have identical {modality} arrays ({names})",
                    dup[0].file,
                    "a grasp was stored twice; drop the copy, or keep both: `haptic evaluate` "
                    "(its default --split grouped) keeps copies on one side of every split",
                )
            else:
                c.add(
                    "warn",
                    "duplicate.data",
                    f"{len(dup)} grasps of {labels[0]} have identical "
                    f"{modality} arrays ({names}{more})",
                    dup[0].file,
                    f"three or more grasps sharing one {modality} array is no grasp stored twice: "
                    f"the data repeats (one recording copied into many grasps, or a {modality} "
                    "stream that never changed); their other modality may still differ. Check "
                    "how they were made; a test grasp that shares its array with a training "
                    "grasp is no unseen data (`haptic evaluate --split grouped`, the default, "
                    "keeps them together and reports `leaked`)",
                )
    _check_near_duplicates(c, rows)


def _natural(text: str) -> tuple:
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", text))


def _check_near_duplicates(c: _Collector, rows: list[_Row]) -> None:
    """Per object, pairwise RMS distances of small fingerprints (one matrix product each)."""
    for modality, fp_key, h_key in (
        ("kinesthetic", "kin_fp", "kin_hash"),
        ("tactile", "tac_fp", "tac_hash"),
    ):
        have = [r for r in rows if getattr(r, fp_key) is not None]
        if len(have) < 2:
            continue
        spread = float(np.std(np.stack([getattr(r, fp_key) for r in have]).astype(np.float64)))
        if spread <= 0:
            continue
        by_label: dict[str, list[_Row]] = defaultdict(list)
        for r in have:
            by_label[r.label].append(r)
        for label, rs in by_label.items():
            # one representative per identical-array set (exact copies are reported above)
            uniq = list({getattr(r, h_key): r for r in rs}.values())
            if len(uniq) < 2:
                continue
            x = np.stack([getattr(r, fp_key) for r in uniq]).astype(np.float64)
            sq = (x * x).sum(axis=1)
            limit2 = (NEAR_DUPLICATE_REL * spread) ** 2
            # blocks of rows bound the memory of the distance matrix for big classes
            for start in range(0, len(uniq), _BLOCK):
                blk = slice(start, start + _BLOCK)
                d2 = np.maximum(sq[blk, None] + sq[None, :] - 2.0 * x[blk] @ x.T, 0.0) / x.shape[1]
                for bi, j in np.argwhere(d2 < limit2):
                    i = start + int(bi)
                    if i >= j:
                        continue
                    a, b = uniq[i], uniq[j]
                    c.add(
                        "warn",
                        "duplicate.near",
                        f"{modality} of {a.file} and {b.file} ({label}) "
                        f"are nearly identical (RMS distance {np.sqrt(d2[bi, j]):.3g}, spread {spread:.3g})",
                        a.file,
                        "the same grasp may have been stored twice with tiny changes",
                    )


def _check_dead_sensels(c: _Collector, rows: list[_Row]) -> None:
    holes = [r.holes for r in rows if r.holes is not None]
    if not holes:
        return
    count = np.sum(np.stack(holes), axis=0)
    need = max(DEAD_MIN_GRASPS, DEAD_FRACTION * len(holes))
    dead = np.argwhere(count >= need)
    if dead.size:
        cells = ", ".join(f"(row {r}, col {k})" for r, k in dead[:10])
        c.add(
            "warn",
            "tactile.dead_sensels",
            f"{len(dead)} sensel(s) read 0 inside the contact in at "
            f"least {need:.0f} of {len(holes)} tactile grasps: {cells}",
            None,
            "a damaged sensor trace; check the Tekscan sensor and its handle",
        )


# --------------------------------------------------------------------------- entry points
def validate_directory(
    path: Path, *, resample: bool = True, progress: Callable[[int, int], None] | None = None
) -> ValidationReport:
    store = DatasetStore(path, create=False)
    report = ValidationReport(path=str(path), kind="directory")
    c = _Collector()
    paths = store.grasp_paths()
    rows: list[_Row] = []
    for i, p in enumerate(paths):
        row = check_grasp_file(c, p, p.name, resample=resample)
        if row is not None:
            rows.append(row)
        if progress:
            progress(i + 1, len(paths))
    report.grasps_checked = len(paths)
    for t in store.temp_leftovers():
        c.add(
            "warn",
            "temp.leftover",
            "temporary file of an interrupted write",
            t.name,
            f"remove it with 'haptic clean {path}' once no writer is running",
        )
    for o in store.other_files():
        c.add("info", "file.stray", "a file that is not a grasp (ignored)", o.name)
    _check_dataset(c, rows)
    report.findings = c.findings
    return report


def validate_packed(path: Path) -> ValidationReport:
    report = ValidationReport(path=str(path), kind="packed")
    c = _Collector()
    name = path.name
    try:
        f = h5py.File(path, "r")
    except Exception as exc:  # noqa: BLE001
        c.add("error", "file.unreadable", f"not a readable HDF5 file ({_first_line(exc)})", name)
        report.findings = c.findings
        return report
    try:
        with f:
            _check_packed(c, f, path, report)
    except ProblemError as exc:
        c.add("error", exc.problem.code, exc.problem.message, name, exc.problem.hint)
    except Exception as exc:  # noqa: BLE001
        c.add(
            "error",
            "file.damaged",
            f"the packed file cannot be read to the end ({_first_line(exc)})",
            name,
            "pack the dataset again",
        )
    report.findings = c.findings
    return report


def _check_packed(c: _Collector, f: h5py.File, path: Path, report: ValidationReport) -> None:
    name = path.name
    n, problems = packed_file_problems(f)
    if problems:
        report.grasps_checked = n
        for p in problems:
            c.add("error", p.code, p.message, name, p.hint)
        return
    from ..errors import DatasetError
    from .packcheck import (
        array_blocks,
        check_row,
        column_problems,
        count_problem,
        fingerprint_problem,
        header_problem,
        raw_digest,
        raw_owner_problem,
        read_columns,
    )

    cols = read_columns(f)
    ids, labels, groups, files = cols.ids, cols.labels, cols.groups, cols.files
    report.grasps_checked = n
    # the dataset check below names every copy of a duplicated grasp id
    problems = [p for p in column_problems(cols) if p.code != "duplicate.uuid"]
    problems += [p for p in (count_problem(f, n), header_problem(f)) if p is not None]
    owner = raw_owner_problem(f, ids)
    for p in problems + ([owner] if owner is not None else []):
        c.add("error", p.code, p.message, name, p.hint)
    if problems:
        return
    rows: list[_Row] = []
    recomputed: list[str] = []
    for start, kin_block, tac_block in array_blocks(f, n):
        for j in range(kin_block.shape[0]):
            i = start + j
            where = f"{name}[{i}] {files[i]}"
            try:
                raw = raw_digest(f, ids[i], where)
            except DatasetError as exc:
                c.add("error", "pack.raw", exc.message, where, exc.hint or "")
                raw = b""
            digest, p = check_row(cols, i, kin_block[j], tac_block[j], raw)
            recomputed.append(digest)
            if p is not None:
                c.add("error", p.code, p.message, where, p.hint)
            kin = kin_block[j] if cols.has_k[i] else None
            tac = tac_block[j] if cols.has_t[i] else None
            row = check_arrays(c, where, labels[i], kin, tac)
            if row is not None:
                row.uuid, row.group = ids[i], groups[i]
                rows.append(row)
    p = fingerprint_problem(_str_attr(f.attrs, S.ATTR_FINGERPRINT), recomputed)
    if p is not None:
        c.add("error", p.code, p.message, name, p.hint)
    src_text = _str_attr(f.attrs, S.ATTR_SOURCE_PATH)
    src = Path(src_text)
    if src_text and src.is_absolute() and src.is_dir():
        _check_against_source(c, name, src, files, cols.file_sha)
    _check_dataset(c, rows)


def _check_against_source(
    c: _Collector, name: str, src: Path, files: list[str], file_sha: list[str]
) -> None:
    stale = []
    for fname, sha in zip(files, file_sha, strict=True):
        # the manifest's names are never followed out of the source directory
        p = packed_source_file(src, fname)
        if p is None:
            stale.append(
                f"{fname[:60]} (gone)"
                if Path(fname).name == fname and not (src / fname).exists()
                else f"{fname[:60]!r} (not a grasp file of the source; not opened)"
            )
            continue
        try:
            with open(p, "rb") as fh:
                digest = hashlib.file_digest(fh, "sha256").hexdigest()
        except OSError:
            digest = ""
        if digest != sha:
            stale.append(f"{fname} (changed)")
    current = {p.name for p in DatasetStore(src, create=False).grasp_paths()}
    new = sorted(current - set(files))
    if stale:
        c.add(
            "warn",
            "pack.stale",
            f"{len(stale)} grasp file(s) of the source {src} differ from the pack: "
            f"{', '.join(stale[:5])}",
            name,
            "pack the dataset again",
        )
    if new:
        c.add("info", "pack.behind", f"{len(new)} grasp file(s) in {src} are not in the pack", name)


def validate(
    path: str | os.PathLike,
    *,
    resample: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> ValidationReport:
    """Validate a dataset directory or a packed file."""
    p = Path(path)
    if p.is_dir():
        return validate_directory(p, resample=resample, progress=progress)
    if p.is_file():
        return validate_packed(p)
    from ..errors import DatasetError

    raise DatasetError(
        f"dataset {p} does not exist", hint="give a dataset directory or a packed .h5 file"
    )
