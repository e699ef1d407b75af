"""``python -m tests.fuzz``: run a seeded campaign, or replay one case."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

from .campaign import DEFAULT_HANG_S, Campaign


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__)
    ap.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    ap.add_argument("--cases", type=int, help="run this many cases")
    ap.add_argument("--minutes", type=float, help="run cases until this many minutes passed")
    ap.add_argument("--start", type=int, default=0, help="index of the first case (default 0)")
    ap.add_argument("--replay", metavar="CASE", help="run case SEED-INDEX only and show it")
    ap.add_argument(
        "--work",
        type=Path,
        help="seeds, cases and findings go here (default: a new temporary directory); "
        "seeds made once are reused",
    )
    ap.add_argument(
        "--hang-s",
        type=float,
        default=DEFAULT_HANG_S,
        help="kill a command after this many wall seconds",
    )
    ap.add_argument("--findings-json", type=Path, help="also write every finding to this file")
    a = ap.parse_args(argv)
    # a stopped runner ends its running child too (forkserver.run_child kills it on exit)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if a.replay is None and a.cases is None and a.minutes is None:
        ap.error("give --cases N, --minutes M or --replay CASE")
    work = a.work or Path(tempfile.mkdtemp(prefix="haptic-fuzz-"))
    work = work.resolve()
    if a.replay:
        try:
            seed_s, index_s = a.replay.rsplit("-", 1)
            seed, index = int(seed_s), int(index_s)
        except ValueError:
            ap.error(f"--replay {a.replay!r}: expected SEED-INDEX, e.g. 0-17")
        c = Campaign(work, seed, hang_s=a.hang_s)
        c.prepare()
        case, ran = c.run_case(index, keep=True)
        out = {
            "case": case.case_id,
            "kind": case.kind,
            "mutation": case.what,
            "dir": str(case.dir),
            "commands": [
                {"args": cmd.args, **r} for cmd, r in zip(case.commands, ran, strict=False)
            ],
            "findings": [asdict(f) for f in c.findings],
        }
        print(json.dumps(out, indent=1))
        return 1 if c.findings else 0
    c = Campaign(work, a.seed, hang_s=a.hang_s)
    c.prepare()
    summary = c.run(cases=a.cases, minutes=a.minutes, start=a.start)
    if a.findings_json:
        a.findings_json.write_text(json.dumps([asdict(f) for f in c.findings], indent=1))
    print(json.dumps(summary, indent=1))
    return 1 if c.findings else 0


if __name__ == "__main__":
    sys.exit(main())
