"""The SHA-256 digests of a dataset's rows: one per field, one per row, one per dataset.

Below both the training arrays (:mod:`.arrays`, which fingerprint what they stack) and the
pack's checks (:mod:`.packcheck`, which recompute a pack's manifest), so that neither
imports the other.
"""

from __future__ import annotations

import hashlib

import numpy as np

from . import schema as S


def text_digest(text: str) -> bytes:
    return hashlib.sha256(str(text).encode("utf-8", "surrogatepass")).digest()


def flag_digest(flag: bool) -> bytes:
    return hashlib.sha256(b"\x01" if flag else b"\x00").digest()


def array_digest(arr: np.ndarray, shape: tuple[int, ...]) -> bytes:
    return hashlib.sha256(np.ascontiguousarray(arr, dtype="<f4").reshape(shape).tobytes()).digest()


_ZERO_DIGESTS = {}


def _zeros_digest(shape: tuple[int, ...]) -> bytes:
    if shape not in _ZERO_DIGESTS:
        _ZERO_DIGESTS[shape] = array_digest(np.zeros(shape, dtype="<f4"), shape)
    return _ZERO_DIGESTS[shape]


def data_field_digests(
    grasp_id: str,
    label: str,
    source: str,
    group: str,
    kinesthetic: np.ndarray | None,
    tactile: np.ndarray | None,
) -> list[bytes]:
    """The SHA-256 of each field of schema.PACKED_DATA_FIELDS, in that order. An absent
    modality is a False flag and an array of zeros, as the training arrays store it."""
    out = [text_digest(x) for x in (grasp_id, label, source, group)]
    for arr, shape in ((kinesthetic, S.KINESTHETIC_SHAPE), (tactile, S.TACTILE_SHAPE)):
        out.append(flag_digest(arr is not None))
        out.append(_zeros_digest(shape) if arr is None else array_digest(arr, shape))
    return out


def row_sha256_of(digests: list[bytes], kind: bytes = b"haptic-row-v2") -> str:
    return hashlib.sha256(kind + b"".join(digests)).hexdigest()


def row_sha256(
    grasp_id: str,
    label: str,
    source: str,
    group: str,
    kinesthetic: np.ndarray | None,
    tactile: np.ndarray | None,
) -> str:
    """The hash of one row's data: every field that changes a result (id, label, source,
    group -- which decides the grouped and paper splits -- the modality flags and the
    float32 arrays). A dataset directory and the file packed from it hash alike."""
    return row_sha256_of(data_field_digests(grasp_id, label, source, group, kinesthetic, tactile))


def fingerprint_of(row_hashes: list[str] | np.ndarray) -> str:
    h = hashlib.sha256(b"haptic-arrays-v2")
    for r in row_hashes:
        h.update(bytes.fromhex(str(r)))
    return h.hexdigest()
