"""Every name of the on-disk dataset, and the schema version, in one place.

A dataset is a directory of grasp files (one HDF5 file per grasp), or one packed file
made from such a directory by ``haptic pack``. Readers and writers both use these names;
docs/dataset.md describes the layout for people using plain h5py or HDFView.

Grasp file (``<label>--<uuid>.h5``)::

    /                       attrs: format, schema_version, label, uuid, source, started_utc,
                                   session_id, operator, software_version, modalities,
                                   rig_json, ep_json, resample_json, provenance_json, notes_json,
                                   stop_json (a grasp stopped early only, schema version 2)
    /resampled/kinesthetic  (41, 4) float32 deg, attrs channels, units
    /resampled/tactile      (21, 28, 50) float32 raw sensor units 0..255, attrs axes, units
    /raw/commands/...       t_s, pwm_frac
    /raw/servos/...         t_s, seq, position_deg, pwm_frac, load_frac
    /raw/potentiometers/... t_s, t_device_us, seq, counts, angle_deg
    /raw/tactile/...        t_s, t_device_s, seq, frames (uint8)

A modality that was not recorded has no node at all (never zeros).

A grasp whose squeeze was stopped once its object was known (``collect --stop-when-sure``)
keeps the full shapes: its first ``kinesthetic_steps`` / ``tactile_steps`` rows are the
recorded grid steps and the rows after them are NaN (never resampled from samples that do
not exist); ``stop_json`` says how many, the share of the squeeze reached and the posterior
that stopped it. Such a file is written as schema version 2, so that a reader of version 1
refuses it instead of calling its NaN rows a sensor dropout; a full grasp is still written
as version 1, which every reader takes.
"""

from __future__ import annotations

import re

import numpy as np

from ..grasp import (  # noqa: F401 (the shapes are part of this module's names)
    KINESTHETIC_CHANNELS,
    KINESTHETIC_SHAPE,
    KINESTHETIC_STEPS,
    TACTILE_COLS,
    TACTILE_ROWS,
    TACTILE_SHAPE,
    TACTILE_STEPS,
)

#: bump on any change a reader of the previous version cannot read correctly
SCHEMA_VERSION = 2
KNOWN_SCHEMA_VERSIONS = (1, 2)
#: the version a full grasp (no ``stop_json``) is written as: version 1 readers take it
SCHEMA_VERSION_FULL = 1
#: the first version that holds grasps stopped early
SCHEMA_VERSION_STOPPED = 2
#: packed files have their own version: 2 added ``manifest/field_sha256`` and row hashes over
#: every stored field; a version 1 pack (whose hashes left out groups, sources, the manifest
#: and the raw streams) is refused with a hint to pack it again
PACKED_SCHEMA_VERSION = 2
KNOWN_PACKED_SCHEMA_VERSIONS = (2,)

FORMAT_GRASP = "haptic-grasp"
FORMAT_PACKED = "haptic-packed"

GRASP_SUFFIX = ".h5"
#: the separator between label and uuid in a grasp file name
NAME_SEP = "--"
#: temporary files of a write in progress: ``.tmp-<uuid>.<pid>.<random>.part``
TEMP_PREFIX = ".tmp-"
TEMP_SUFFIX = ".part"

# --- root attributes of a grasp file
ATTR_FORMAT = "format"
ATTR_SCHEMA_VERSION = "schema_version"
ATTR_LABEL = "label"
ATTR_UUID = "uuid"
ATTR_SOURCE = "source"
ATTR_STARTED_UTC = "started_utc"
ATTR_SESSION_ID = "session_id"
ATTR_OPERATOR = "operator"
ATTR_SOFTWARE_VERSION = "software_version"
ATTR_MODALITIES = "modalities"  #: comma-separated, e.g. "kinesthetic,tactile"
#: Grasp field -> root attribute holding it as a JSON string
JSON_ATTRS = {
    "rig": "rig_json",
    "ep": "ep_json",
    "resample": "resample_json",
    "provenance": "provenance_json",
    "notes": "notes_json",
}
#: a grasp stopped early: JSON of haptic.grasp.EarlyStop (these keys, all required)
ATTR_STOP = "stop_json"
STOP_KEYS = ("fraction", "kinesthetic_steps", "tactile_steps", "classes", "posterior", "threshold")
#: at most this many classes in a stored posterior (the published set has 36)
MAX_STOP_CLASSES = 1000
REQUIRED_ATTRS = (
    ATTR_FORMAT,
    ATTR_SCHEMA_VERSION,
    ATTR_LABEL,
    ATTR_UUID,
    ATTR_SOURCE,
    ATTR_STARTED_UTC,
    ATTR_MODALITIES,
)

# --- resampled arrays
GROUP_RESAMPLED = "resampled"
DS_KINESTHETIC = "kinesthetic"
DS_TACTILE = "tactile"
RESAMPLED_DTYPE = np.dtype("float32")
ATTR_CHANNELS = "channels"
ATTR_UNITS = "units"
ATTR_AXES = "axes"
KINESTHETIC_UNITS = "deg"
TACTILE_UNITS = "raw sensor units 0..255"
TACTILE_AXES = "time,row,col"
TACTILE_MAX = 255.0
MODALITIES = (DS_KINESTHETIC, DS_TACTILE)

# --- raw streams: group name -> (field, dtype, trailing shape or None for per-stream)
GROUP_RAW = "raw"
RAW_STREAMS: dict[str, tuple[tuple[str, str], ...]] = {
    "commands": (("t_s", "float64"), ("pwm_frac", "float32")),
    "servos": (
        ("t_s", "float64"),
        ("seq", "int64"),
        ("position_deg", "float32"),
        ("pwm_frac", "float32"),
        ("load_frac", "float32"),
    ),
    "potentiometers": (
        ("t_s", "float64"),
        ("t_device_us", "int64"),
        ("seq", "int64"),
        ("counts", "uint16"),
        ("angle_deg", "float32"),
    ),
    "tactile": (
        ("t_s", "float64"),
        ("t_device_s", "float64"),
        ("seq", "int64"),
        ("frames", "uint8"),
    ),
}
#: raw group name -> Grasp attribute
RAW_GRASP_FIELD = {
    "commands": "commands",
    "servos": "servos",
    "potentiometers": "potentiometers",
    "tactile": "tactile_raw",
}

# --- packed file (``haptic pack``): one row per grasp, sorted by grasp id
PACKED_GRASP_IDS = "grasp_ids"
PACKED_LABELS = "labels"
PACKED_SOURCES = "sources"
PACKED_GROUPS = "groups"
PACKED_KINESTHETIC = "kinesthetic"  #: (n, 41, 4) float32
PACKED_HAS_KINESTHETIC = "has_kinesthetic"
PACKED_TACTILE = "tactile"  #: (n, 21, 28, 50) float32
PACKED_HAS_TACTILE = "has_tactile"
GROUP_MANIFEST = "manifest"
#: ``pack --raw``: raw/<grasp id>/<stream> copied from each grasp file's raw group (absent
#: without --raw, and for grasps that have no raw streams, e.g. imported ones)
PACKED_RAW = "raw"
ATTR_PACKED_RAW = "raw_streams_included"
MANIFEST_FILES = "file_name"  #: the grasp file each row came from
MANIFEST_FILE_SHA256 = "file_sha256"  #: SHA-256 of that file's bytes when packed
MANIFEST_ROW_SHA256 = "row_sha256"  #: SHA-256 of the row's field digests (packcheck)
#: (rows, len(PACKED_ROW_FIELDS)) hex SHA-256 of each stored field of each row, in that order
MANIFEST_FIELD_SHA256 = "field_sha256"
#: the fields of a row that the dataset fingerprint covers (a directory has them too)
PACKED_DATA_FIELDS = (
    PACKED_GRASP_IDS,
    PACKED_LABELS,
    PACKED_SOURCES,
    PACKED_GROUPS,
    PACKED_HAS_KINESTHETIC,
    PACKED_KINESTHETIC,
    PACKED_HAS_TACTILE,
    PACKED_TACTILE,
)
#: every stored field of a packed row: the data, then what only the pack holds
PACKED_ROW_FIELDS = (*PACKED_DATA_FIELDS, MANIFEST_FILES, MANIFEST_FILE_SHA256, PACKED_RAW)
ATTR_FINGERPRINT = "fingerprint"
ATTR_CREATED_UTC = "created_utc"
ATTR_SOURCE_PATH = "source_path"
ATTR_GRASPS = "grasps"
#: SHA-256 over the root attributes above and the arrays' units and axes (packcheck)
ATTR_HEADER_SHA256 = "header_sha256"

_SAFE = re.compile(r"[^A-Za-z0-9_.+-]+")


def grasp_file_name(label: str, uuid: str) -> str:
    """``<label>--<uuid>.h5``, the label made safe for every file system."""
    safe = _SAFE.sub("_", label).strip("._") or "unlabelled"
    return f"{safe}{NAME_SEP}{uuid}{GRASP_SUFFIX}"


def uuid_from_file_name(name: str) -> str | None:
    if not name.endswith(GRASP_SUFFIX) or NAME_SEP not in name:
        return None
    return name[: -len(GRASP_SUFFIX)].rsplit(NAME_SEP, 1)[1]


def is_temp_name(name: str) -> bool:
    return name.startswith(TEMP_PREFIX) and name.endswith(TEMP_SUFFIX)
