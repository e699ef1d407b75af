"""``haptic twin generate``: grasps of catalog objects, simulated in simulated time and
written into a dataset as ``haptic collect --virtual`` writes them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..acquisition.profile import EpProfile
from ..config import RigConfig
from ..errors import UsageError
from .catalog import active_catalog
from .objects import PUBLISHED_NAMES
from .simtime import SimOptions, SimulatedRig

#: a 10 ms plant step: the resampled grasp moves by < 0.1 deg against the rig's 4 ms
GENERATE_OPTIONS = SimOptions(substep_s=0.01)


@dataclass
class GenerateSummary:
    out: str
    seed: int
    catalog: str
    objects: list[str]
    written: list[str] = field(default_factory=list)
    simulated_s: float = 0.0

    def to_dict(self) -> dict:
        return {
            "out": self.out,
            "seed": self.seed,
            "catalog": self.catalog,
            "objects": self.objects,
            "grasps_written": len(self.written),
            "simulated_s": round(self.simulated_s, 1),
        }


def object_names(spec: str, catalog: str | None = None) -> list[str]:
    """``all`` (the 36 published objects), or a comma-separated list of catalog names."""
    if spec == "all":
        return list(PUBLISHED_NAMES)
    names = [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise UsageError("--object must name a catalog object, or 'all'")
    from .catalog import get_object

    for n in names:
        get_object(n, catalog)  # an unknown one lists the catalog
    return names


def generate(
    names: list[str],
    grasps: int,
    seed: int,
    out: str | Path,
    cfg: RigConfig,
    *,
    catalog: str | None = None,
    options: SimOptions | None = None,
    on_grasp: Callable[[str, int], None] | None = None,
) -> GenerateSummary:
    """``grasps`` grasps of each of ``names``; each object's plant is seeded with ``seed``,
    as ``collect --virtual --seed`` seeds the rig's, so its poses come in the same order."""
    from ..dataset.store import DatasetStore

    if grasps < 1:
        raise UsageError(f"--grasps must be at least 1, not {grasps}")
    cat = active_catalog(catalog)
    options = options or GENERATE_OPTIONS
    profile = EpProfile.from_config(cfg.ep)
    store = DatasetStore(out)
    summary = GenerateSummary(str(out), seed, cat.version, list(names))
    for name in names:
        rig = SimulatedRig(cat.objects[name], cfg, profile, seed, options)
        notes = {
            "virtual_object": name,
            "virtual_seed": seed,
            "faults": [],
            "virtual_adc": "simulated",
            "simulated_time": True,
            "catalog_version": cat.version,
        }
        for i in range(grasps):
            g = rig.grasp(name, {**notes, "virtual_grasp": i})
            summary.written.append(str(store.write(g)))
            summary.simulated_s += profile.duration_s
            if on_grasp is not None:
                on_grasp(name, i)
    return summary
