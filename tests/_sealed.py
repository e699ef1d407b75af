"""Forged bundles that carry a valid integrity seal, for tests of the checks after it.

The seal guards against damage, not against someone who recomputes it, so a forged state
with a fresh seal must still be refused by the checks that follow (types, sizes, dry run).
"""

from __future__ import annotations

import io

import torch

from haptic.classify.bundle_integrity import seal


def torch_save_sealed(obj, path) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    with open(path, "wb") as fh:
        fh.write(seal(buf.getvalue()))
