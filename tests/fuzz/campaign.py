"""A campaign: seeds, the intact inputs' outputs, then cases until a count or a deadline.

Every command of a case runs in a forked child (``forkserver``) and is held to the
invariants of ``check``; a broken invariant is a :class:`Finding`, and its case's input is
kept under the findings directory with a shell script that reproduces it.
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from . import forkserver as F
from .cases import Case, Command, make_case
from .hostile_text import check_output

#: the limits the project sets for any input (issue: every reading command, any file)
MAX_RSS_BYTES = 2**30
CPU_BUDGET_S = 30.0
#: a child still running after this many wall seconds is killed and reported as a hang;
#: generous, since the machine is shared and wall time is not the budget (CPU time is)
DEFAULT_HANG_S = 120.0
#: keys of a JSON output that differ between an intact and a mutated copy of one meaning
VOLATILE_KEYS = frozenset({"seconds", "file", "size_bytes", "wall_s", "source_path"})
BASELINES = {
    "pack_predict": lambda s: ["predict", str(s.bundle), str(s.pack), "--json"],
    "pack_evaluate": lambda s: [
        "evaluate",
        str(s.pack),
        "--repeats",
        "1",
        "--threads",
        "1",
        "--json",
    ],
    "model_info": lambda s: ["model", "info", str(s.bundle), "--json"],
    "bundle_predict": lambda s: ["predict", str(s.bundle), str(s.grasp_dir), "--json"],
}


@dataclass
class Finding:
    seed: int
    case_id: str
    kind: str
    command: str
    args: list[str]
    mutation: str
    invariant: str
    first_stderr_line: str
    last_stderr_line: str
    exit_code: int | None
    peak_rss_mb: int
    cpu_s: float

    def key(self) -> str:
        """The class of a finding: command, invariant and the error's first words."""
        tail = (
            self.last_stderr_line.split(":", 1)[0] if "Traceback" in self.first_stderr_line else ""
        )
        what = self.invariant.split(" (")[0]  # without the figures of this one run
        return f"{self.command} | {what}" + (f" | {tail}" if tail else "")


def _normalise(text: str) -> str | None:
    """A JSON output without the keys that name the file rather than what it means."""
    try:
        doc = json.loads(text)
    except ValueError:
        return None

    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if k not in VOLATILE_KEYS}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    return json.dumps(strip(doc), sort_keys=True)


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def check(cmd: Command, r: F.ChildResult, case: Case, baselines: dict, hang_s: float) -> list[str]:
    """The invariants this run broke (empty when it kept all)."""
    broken = []
    if r.killed_after_hang:
        broken.append(f"hang: still running after {hang_s:.0f} s (killed)")
    elif r.signal == signal.SIGXCPU or r.cpu_s > CPU_BUDGET_S:
        broken.append(f"over the {CPU_BUDGET_S:.0f} s CPU budget ({r.cpu_s:.0f} s)")
    elif r.signal is not None:
        broken.append(f"killed by signal {signal.Signals(r.signal).name}")
    elif r.exit_code not in (0, 1, 2):
        broken.append(f"exit code {r.exit_code}")
    text = r.stdout + r.stderr
    if "Traceback" in text:
        broken.append("traceback")
    elif r.exit_code in (1, 2):
        lines = _lines(r.stderr)
        if cmd.reports and r.exit_code == 1 and not lines and r.stdout.strip():
            pass  # its report on stdout is the answer
        elif len(lines) != 1 or not lines[0].startswith("error:"):
            broken.append(f"not one 'error:' line on stderr ({len(lines)} lines)")
    if r.peak_rss_bytes > MAX_RSS_BYTES:
        broken.append(f"peak RSS over {MAX_RSS_BYTES >> 20} MB ({r.peak_rss_bytes >> 20} MB)")
    if case.hostile is not None:
        why = check_output(case.hostile, text)
        if why:
            broken.append(why)
    if cmd.loads and case.payload_changed and r.exit_code == 0:
        broken.append("changed payload accepted (exit 0)")
    elif cmd.meaning and r.exit_code == 0 and case.changed and case.compare_meaning:
        want = baselines.get(cmd.meaning)
        if want is not None and _normalise(r.stdout) != want:
            broken.append("changed container accepted with a changed meaning")
    return broken


class Campaign:
    def __init__(self, work: Path, seed: int, *, hang_s: float = DEFAULT_HANG_S, log=None):
        self.work, self.seed, self.hang_s = work, seed, hang_s
        self.cases_dir = work / "cases"
        self.findings_dir = work / "findings"
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.findings: list[Finding] = []
        self.commands_run = 0
        self.cases_run = 0
        self.peak_rss_bytes = 0
        self.child_cpu_s = 0.0
        self.baselines: dict[str, str] = {}
        self.unstable_baselines: list[str] = []

    # -- set-up -----------------------------------------------------------------------
    def prepare(self) -> None:
        F.preimport()
        # train and evaluate read like the real thing but learn for one epoch: the fuzzer
        # tests reading, and the full recipe would cost a minute per case
        import haptic.classify.presets as presets

        from .seeds import _tiny_preset, build_seeds

        presets.PRESETS["default"] = _tiny_preset()
        self.work.mkdir(parents=True, exist_ok=True)
        box = self.work / "seeds.json"
        res = F.run_child(
            lambda: _build_seeds_child(self.work, box),
            cwd=self.work,
            out_path=self.work / "seeds.out",
            err_path=self.work / "seeds.err",
            hang_s=600,
        )
        if res.exit_code != 0:
            raise SystemExit(f"error: building the fuzz seeds failed: {res.stderr[-2000:]}")
        self.seeds = build_seeds(self.work)  # reads the finished build; runs no torch
        for name, args in BASELINES.items():
            outs = [self._run(args(self.seeds), self.work).stdout for _ in range(2)]
            a, b = (_normalise(o) for o in outs)
            if a is None or a != b:
                self.unstable_baselines.append(name)
                self.log(f"fuzz: baseline {name} is not reproducible; not compared")
                continue
            self.baselines[name] = a

    def _run(self, args: list[str], cwd: Path) -> F.ChildResult:
        cwd.mkdir(parents=True, exist_ok=True)
        return F.run_cli(
            args,
            cwd=cwd,
            out_path=cwd / ".stdout",
            err_path=cwd / ".stderr",
            hang_s=self.hang_s,
            cpu_limit_s=CPU_BUDGET_S + 1,
        )

    def _bundle_state_mutant(self, src: Path, dst: Path, edit) -> None:
        res = F.run_child(
            lambda: _bundle_edit_child(src, dst, edit),
            cwd=dst.parent,
            out_path=dst.parent / ".mutate.out",
            err_path=dst.parent / ".mutate.err",
            hang_s=self.hang_s,
        )
        if res.exit_code != 0:
            raise RuntimeError(f"bundle edit {edit[0]} failed: {res.stderr[-1500:]}")

    # -- cases ------------------------------------------------------------------------
    def make(self, index: int) -> Case:
        return make_case(self.seeds, self.seed, index, self.cases_dir, self._bundle_state_mutant)

    def run_case(self, index: int, *, keep: bool = False) -> tuple[Case, list[dict]]:
        case = self.make(index)
        ran, exit_of = [], {}
        found = []
        for cmd in case.commands:
            if cmd.after and exit_of.get(cmd.after) != 0:
                continue
            r = self._run(cmd.args, case.dir / "cwd")
            self.commands_run += 1
            self.peak_rss_bytes = max(self.peak_rss_bytes, r.peak_rss_bytes)
            self.child_cpu_s += r.cpu_s
            exit_of[cmd.name] = r.exit_code
            broken = check(cmd, r, case, self.baselines, self.hang_s)
            err = _lines(r.stderr)
            ran.append(
                {
                    "command": cmd.name,
                    "args": cmd.args,
                    "exit_code": r.exit_code,
                    "signal": r.signal,
                    "cpu_s": round(r.cpu_s, 2),
                    "peak_rss_mb": r.peak_rss_bytes >> 20,
                    "broken": broken,
                    "stderr_tail": err[-3:],
                }
            )
            for inv in broken:
                found.append(
                    Finding(
                        seed=self.seed,
                        case_id=case.case_id,
                        kind=case.kind,
                        command=cmd.name,
                        args=cmd.args,
                        mutation=case.what,
                        invariant=inv,
                        first_stderr_line=(err[0] if err else "")[:300],
                        last_stderr_line=(err[-1] if err else "")[:300],
                        exit_code=r.exit_code,
                        peak_rss_mb=r.peak_rss_bytes >> 20,
                        cpu_s=round(r.cpu_s, 2),
                    )
                )
        self.cases_run += 1
        with open(self.work / "cases.jsonl", "a") as fh:
            row = {"case": case.case_id, "kind": case.kind, "mutation": case.what[:300]}
            row["commands"] = {x["command"]: [x["exit_code"], x["signal"]] for x in ran}
            row["cpu_s"] = round(sum(x["cpu_s"] for x in ran), 2)
            row["peak_rss_mb"] = max((x["peak_rss_mb"] for x in ran), default=0)
            fh.write(json.dumps(row) + "\n")
        if found:
            self.findings += found
            self._keep(case, found)
        if not keep:
            shutil.rmtree(case.dir, ignore_errors=True)
        return case, ran

    def _keep(self, case: Case, found: list[Finding]) -> None:
        d = self.findings_dir / case.case_id
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        for p in case.inputs:
            if p.is_dir():
                shutil.copytree(p, d / p.name)
            else:
                shutil.copyfile(p, d / p.name)
        (d / "finding.json").write_text(json.dumps([asdict(f) for f in found], indent=1))
        script = _repro_script(case, found, self.seeds, d)
        (d / "repro.sh").write_text(script)

    def run(self, *, cases: int | None, minutes: float | None, start: int = 0) -> dict:
        t0 = time.monotonic()
        i = start
        deadline = t0 + 60 * minutes if minutes else None
        while True:
            if cases is not None and i - start >= cases:
                break
            if deadline is not None and time.monotonic() >= deadline:
                break
            self.run_case(i)
            i += 1
            if (i - start) % 25 == 0:
                self.log(
                    f"fuzz: {i - start} cases, {self.commands_run} commands, "
                    f"{len(self.findings)} findings"
                )
        wall = time.monotonic() - t0
        return self.summary(wall, start, i)

    def summary(self, wall_s: float, start: int, stop: int) -> dict:
        by_class: dict[str, int] = {}
        for f in self.findings:
            by_class[f.key()] = by_class.get(f.key(), 0) + 1
        return {
            "seed": self.seed,
            "cases": self.cases_run,
            "case_ids": f"{self.seed}-{start}..{self.seed}-{stop - 1}",
            "commands": self.commands_run,
            "findings": len(self.findings),
            "cases_with_findings": len({f.case_id for f in self.findings}),
            "by_class": dict(sorted(by_class.items(), key=lambda kv: -kv[1])),
            "wall_s": round(wall_s, 1),
            "cases_per_minute": round(60 * self.cases_run / wall_s, 1) if wall_s else None,
            "commands_cpu_s": round(self.child_cpu_s, 1),
            "max_child_peak_rss_mb": self.peak_rss_bytes >> 20,
            "unstable_baselines": self.unstable_baselines,
            "findings_dir": str(self.findings_dir),
            "work": str(self.work),
        }


def _repro_script(case: Case, found: list[Finding], seeds, d: Path) -> str:
    lines = [
        "#!/bin/sh",
        f"# case {case.case_id} ({case.kind}): {case.what}",
        "# broke: " + "; ".join(sorted({f"{f.command}: {f.invariant}" for f in found})),
        f"# or: python -m tests.fuzz --work {seeds.root.parent} --replay {case.case_id}",
        "set -x",
        'cd "$(dirname "$0")"',
    ]
    if case.kind == "grasp":
        lines.append(
            f"mkdir -p data && cp {seeds.grasp_dir}/*.h5 data/ && cp {case.inputs[0].name} data/"
        )
    seen = set()
    for f in found:
        if f.command in seen:
            continue
        seen.add(f.command)
        args = [_rebase(a, case, d) for a in f.args]
        lines.append("haptic " + " ".join(_quote(a) for a in args))
    return "\n".join(lines) + "\n"


def _rebase(arg: str, case: Case, d: Path) -> str:
    s = str(case.dir)
    if arg.startswith(s):
        rest = arg[len(s) :].lstrip("/")
        return rest or "."
    return arg


def _quote(a: str) -> str:
    import shlex

    return shlex.quote(a)


def _build_seeds_child(work: Path, box: Path) -> int:
    from .seeds import build_seeds

    s = build_seeds(work)
    box.write_text(json.dumps({"root": str(s.root)}))
    return 0


def _bundle_edit_child(src: Path, dst: Path, edit) -> int:
    import random

    import torch

    target, value, rseed = edit
    rng = random.Random(rseed)
    st = torch.load(src, weights_only=True)
    if target == "classes":
        key = rng.choice(sorted(st["base"]))
        classes = list(st["base"][key]["classes"])
        classes[rng.randrange(len(classes))] = value
        st["base"][key]["classes"] = classes
    elif target == "tensor":
        tensors = []

        def walk(o):
            if isinstance(o, torch.Tensor):
                if o.is_floating_point() and o.numel():
                    tensors.append(o)
            elif isinstance(o, dict):
                for k in sorted(o, key=str):
                    walk(o[k])
            elif isinstance(o, list | tuple):
                for v in o:
                    walk(v)

        walk(st)
        t = rng.choice(tensors)
        t.view(-1)[rng.randrange(t.numel())] += value
    elif target in ("preset", "haptic_version"):
        st[target] = value
    elif target == "train_grasp_ids":
        ids = list(st.get("train_grasp_ids") or [""])
        ids[rng.randrange(len(ids))] = value
        st["train_grasp_ids"] = ids
    torch.save(st, dst)
    return 0
