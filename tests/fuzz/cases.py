"""From (seed, index) to one case: a mutant written under a fresh directory and the
reading commands that take it. Everything is drawn from ``random.Random(f"{seed}/{index}")``
so a case id (``SEED-INDEX``) names the same mutant and commands on every run."""

from __future__ import annotations

import os
import random
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from . import bytemut, h5mut, othermut
from .h5mut import Mutant
from .hostile_text import Hostile, hostile_text
from .seeds import Seeds

#: how often each kind of input is drawn
KINDS = (("grasp", 4), ("pack", 3), ("bundle", 2), ("tekscan", 2), ("mat", 2))
#: share of cases mutated at the structure level (the rest byte level)
STRUCTURE_SHARE = 0.5
#: the packed columns a result depends on (the manifest's file names do not change one)
PACK_PAYLOAD = frozenset(
    {"labels", "groups", "sources", "grasp_ids", "has_tactile", "has_kinesthetic"}
    | {"kinesthetic", "tactile", "rows"}
)
#: the commands that cost seconds each run in this share of the cases they apply to
P_SHOW, P_TRAIN, P_EVALUATE, P_TABLE = 0.35, 0.1, 0.15, 0.3
QUICK = ["--repeats", "1", "--threads", "1"]


@dataclass
class Command:
    name: str  #: e.g. "predict" or "predict(file)"
    args: list[str]
    #: the intact input's normalised output this one must equal when it exits 0 (None: any)
    meaning: str | None = None
    #: run only when this earlier command exited 0
    after: str | None = None
    #: exit 1 with a report on stdout and nothing on stderr is an answer (validate's
    #: "the dataset has errors"), not a failure
    reports: bool = False
    #: reads the container's payload: must refuse one whose payload changed
    loads: bool = False


@dataclass
class Case:
    case_id: str
    kind: str
    what: str
    dir: Path
    inputs: list[Path]  #: what a reproducer must keep (the mutant file or tree)
    commands: list[Command]
    hostile: Hostile | None = None
    changed: bool = True  #: the mutant's bytes differ from the seed's
    #: whether a changed meaning is a finding: not for a bundle whose saved state was edited
    #: and saved again (a forgery with a good container, not damage) unless its weights changed
    compare_meaning: bool = True
    #: a stored field of a checksummed container that changes a result was changed for
    #: sure (not a byte mutation, which may hit unused bytes): every loading command refuses
    payload_changed: bool = False
    notes: dict = field(default_factory=dict)


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _hdf5_mutant(data: bytes, rng: random.Random, mutators) -> Mutant:
    if rng.random() < STRUCTURE_SHARE:
        fn = h5mut.pick(mutators, rng)
        try:
            m = fn(data, rng)
            m.what = f"{fn.__name__}: {m.what}"
            return m
        except (KeyError, ValueError, TypeError, OSError, RuntimeError) as exc:
            # an edit that does not apply to this file (a path it lacks): a byte mutation
            out, what = bytemut.mutate_bytes(data, rng, kind="hdf5")
            return Mutant(out, f"{what} ({fn.__name__} did not apply: {type(exc).__name__})")
    out, what = bytemut.mutate_bytes(data, rng, kind="hdf5")
    return Mutant(out, what)


def make_case(seeds: Seeds, seed: int, index: int, root: Path, bundle_state_mutant) -> Case:
    """The case's files under ``root/<case id>`` (made afresh) and its commands.
    ``bundle_state_mutant(src, dst, edit)`` writes an edited bundle (torch, in a child)."""
    rng = random.Random(f"{seed}/{index}")
    case_id = f"{seed}-{index}"
    d = root / case_id
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    kinds, weights = zip(*KINDS, strict=True)
    kind = rng.choices(kinds, weights=weights)[0]
    make = {"grasp": _grasp, "pack": _pack, "bundle": _bundle, "tekscan": _tekscan, "mat": _mat}
    if kind == "bundle":
        return _bundle(seeds, rng, case_id, d, bundle_state_mutant)
    return make[kind](seeds, rng, case_id, d)


def _grasp(seeds: Seeds, rng, case_id, d) -> Case:
    data_dir = d / "data"
    data_dir.mkdir()
    for p in sorted(seeds.grasp_dir.glob("*.h5")):
        _link_or_copy(p, data_dir / p.name)
    good = seeds.base_grasp.read_bytes()
    m = _hdf5_mutant(good, rng, h5mut.GRASP_MUTATORS)
    name = seeds.base_grasp.name
    (data_dir / name).write_bytes(m.data)
    B = str(seeds.bundle)
    cmds = [
        Command("validate", ["validate", str(data_dir), "--all"], reports=True),
        Command("info", ["info", str(data_dir), "--grasps"]),
        Command("pack", ["pack", str(data_dir), "-o", str(d / "packed.h5")]),
        Command("export", ["export", str(data_dir), "-o", str(d / "export")]),
    ]
    if rng.random() < 0.5:
        cmds.append(Command("predict", ["predict", B, str(data_dir)]))
    else:
        cmds.append(Command("predict(file)", ["predict", B, str(data_dir / name)]))
    if rng.random() < P_SHOW:
        cmds.append(Command("show", ["show", str(data_dir), name, "-o", str(d / "grasp.png")]))
    if rng.random() < P_TRAIN:
        cmds.append(
            Command("train", ["train", str(data_dir), "-o", str(d / "m.pt"), "--threads", "1"])
        )
    if rng.random() < P_EVALUATE:
        cmds.append(Command("evaluate", ["evaluate", str(data_dir), *QUICK]))
    return Case(case_id, "grasp", m.what, d, [data_dir / name], cmds, m.hostile, m.data != good)


def _pack(seeds: Seeds, rng, case_id, d) -> Case:
    good = seeds.pack.read_bytes()
    m = _hdf5_mutant(good, rng, h5mut.PACK_MUTATORS)
    P = d / "pack.h5"
    P.write_bytes(m.data)
    B = str(seeds.bundle)
    cmds = [
        Command("validate", ["validate", str(P), "--all"], reports=True),
        Command("info", ["info", str(P), "--grasps"]),
        Command("predict --json", ["predict", B, str(P), "--json"], meaning="pack_predict"),
    ]
    if m.hostile is not None or rng.random() < P_TABLE:
        cmds.append(Command("predict", ["predict", B, str(P)]))
    if rng.random() < P_SHOW:
        cmds.append(
            Command("show", ["show", str(P), seeds.pack_first_id, "-o", str(d / "grasp.png")])
        )
    if rng.random() < P_TRAIN:
        cmds.append(Command("train", ["train", str(P), "-o", str(d / "m.pt"), "--threads", "1"]))
    if m.touches & {"groups", "sources", "rows"} or rng.random() < P_EVALUATE:
        cmds.append(
            Command(
                "evaluate --json", ["evaluate", str(P), *QUICK, "--json"], meaning="pack_evaluate"
            )
        )
    for c in cmds:
        c.loads = c.name != "info"  # info describes a pack without hashing it, by design
    case = Case(case_id, "pack", m.what, d, [P], cmds, m.hostile, m.data != good)
    case.payload_changed = bool(m.touches & PACK_PAYLOAD)
    return case


def _bundle(seeds: Seeds, rng, case_id, d, bundle_state_mutant) -> Case:
    good = seeds.bundle.read_bytes()
    M = d / "bundle.pt"
    hostile = None
    compare = True
    payload = False
    r = rng.random()
    if r < 0.35:
        target, value, what = othermut.bundle_state_edit(rng)
        compare = payload = target == "tensor"
        if isinstance(value, Hostile):
            hostile, value = value, value.value
        bundle_state_mutant(seeds.bundle, M, (target, value, rng.randrange(2**31)))
        what = f"state: {what}"
    elif r < 0.65:
        fn = h5mut.pick(othermut.ZIP_MUTATORS, rng)
        m = fn(good, rng)
        M.write_bytes(m.data)
        what = f"{fn.__name__}: {m.what}"
        payload = "payload" in m.touches
    else:
        out, what = bytemut.mutate_bytes(good, rng, kind="zip")
        M.write_bytes(out)
    G = str(seeds.grasp_dir)
    cmds = [
        Command("model info", ["model", "info", str(M)]),
        Command("model info --json", ["model", "info", str(M), "--json"], meaning="model_info"),
        Command("predict --json", ["predict", str(M), G, "--json"], meaning="bundle_predict"),
    ]
    if hostile is not None or rng.random() < P_TABLE:
        cmds.append(Command("predict", ["predict", str(M), G]))
    changed = M.read_bytes() != good
    for c in cmds:
        c.loads = True
    case = Case(case_id, "bundle", what, d, [M], cmds, hostile, changed, compare)
    case.payload_changed = payload
    return case


def _tekscan(seeds: Seeds, rng, case_id, d) -> Case:
    good = seeds.tekscan.read_bytes()
    F = d / "iscan.csv"
    if rng.random() < STRUCTURE_SHARE:
        fn = h5mut.pick(othermut.TEKSCAN_MUTATORS, rng)
        m = fn(good, rng)
        m.what = f"{fn.__name__}: {m.what}"
    else:
        out, what = bytemut.mutate_bytes(good, rng, kind="text")
        m = Mutant(out, what)
    F.write_bytes(m.data)
    cmds = [
        Command("tekscan inspect", ["tekscan", "inspect", str(F)]),
        Command("tekscan inspect --json", ["tekscan", "inspect", str(F), "--json"]),
    ]
    return Case(case_id, "tekscan", m.what, d, [F], cmds, m.hostile, m.data != good)


#: characters a folder name can hold on every file system, markup among them
_FOLDER_MARKUP = ("[red]{tok}", "[bold]{tok}", "[link=x]{tok}")


def _mat(seeds: Seeds, rng, case_id, d) -> Case:
    tree = d / "lhf"
    shutil.copytree(seeds.mat_tree, tree)
    rel = rng.choice(seeds.mat_files)
    target = tree / rel
    hostile = None
    r = rng.random()
    if r < 0.15:
        tok = f"FZ{rng.randrange(16**4):04x}"
        name = rng.choice(_FOLDER_MARKUP).format(tok=tok) + "_"
        hostile = Hostile(name[:-1], tok, "markup")
        for top in ("Kinesthetic-Data", "Tactile_Data_Norm"):
            src = tree / top / "cube_"
            if src.exists():
                src.rename(tree / top / name)
        what, changed = f"object folder cube_ renamed {name!r}", True
    elif r < 0.55:
        m = othermut.mat_variable(rel, rng)
        target.write_bytes(m.data)
        what, changed, hostile = f"{rel}: {m.what}", True, m.hostile
    else:
        good = target.read_bytes()
        out, what = bytemut.mutate_bytes(good, rng, kind="mat")
        target.write_bytes(out)
        what, changed = f"{rel}: {what}", out != good
    out_dir = d / "imported"
    cmds = [
        Command("import lhf", ["import", "lhf", str(tree), "-o", str(out_dir)]),
        Command(
            "validate(imported)",
            ["validate", str(out_dir), "--all"],
            after="import lhf",
            reports=True,
        ),
    ]
    return Case(case_id, "mat", what, d, [tree], cmds, hostile, changed)


__all__ = ["Case", "Command", "make_case", "hostile_text"]
