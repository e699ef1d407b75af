"""The project's own fuzzer (tests/fuzz): a short seeded campaign, and its own parts.

``test_short_campaign`` runs a fixed number of cases with a fixed seed, every reading
command as a real child process, and fails on any finding (docs/fuzzing.md lists what each
invariant means and how to replay a case).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.fuzz import bytemut, h5mut, othermut  # noqa: E402
from tests.fuzz.campaign import check  # noqa: E402
from tests.fuzz.cases import Case, Command  # noqa: E402
from tests.fuzz.forkserver import ChildResult  # noqa: E402
from tests.fuzz.hostile_text import Hostile  # noqa: E402
from tests.fuzz.seeds import tekscan_export  # noqa: E402

#: about two minutes on the project's 2-core VM (docs/fuzzing.md); a count, not a time
SHORT_SEED, SHORT_CASES = 20261216, 40


@pytest.mark.slow
def test_short_campaign(tmp_path):
    work = tmp_path / "fuzz"
    found = tmp_path / "findings.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tests.fuzz",
            "--seed",
            str(SHORT_SEED),
            "--cases",
            str(SHORT_CASES),
            "--work",
            str(work),
            "--findings-json",
            str(found),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=3600,  # a hang detector only: each command has its own limit
        env={**os.environ, "COLUMNS": "200"},
    )
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["cases"] == SHORT_CASES
    findings = json.loads(found.read_text())
    lines = [
        f"{f['case_id']} {f['command']}: {f['invariant']} ({f['mutation'][:80]}) "
        f"{f['last_stderr_line'][:120]}"
        for f in findings
    ]
    assert not findings, (
        f"{len(findings)} findings (replay: python -m tests.fuzz --replay CASE):\n"
        + "\n".join(lines[:40])
    )


# -- the fuzzer's own parts ----------------------------------------------------------------


def _grasp_bytes() -> bytes:
    from haptic.dataset.hdf5io import encode_grasp
    from haptic.dataset.synthetic import synthetic_grasp

    return encode_grasp(synthetic_grasp("cube", seed=3, ep_s=1.0))


def test_mutants_are_a_function_of_the_seed():
    data = _grasp_bytes()

    def mutants(seed):
        out = []
        for i in range(12):
            rng = random.Random(f"{seed}/{i}")
            out.append(bytemut.mutate_bytes(data, rng, kind="hdf5"))
            m = h5mut.pick(h5mut.GRASP_MUTATORS, rng)(data, rng)
            out.append((m.data, m.what))
        return out

    a, b, c = mutants(5), mutants(5), mutants(6)
    assert a == b
    assert a != c
    assert sum(m != data for m, _ in a) >= len(a) - 2  # a truncation may keep every byte


def test_tekscan_mutants_of_a_seed_export():
    good = tekscan_export()
    rng = random.Random("0/0")
    seen = set()
    for _ in range(30):
        fn = h5mut.pick(othermut.TEKSCAN_MUTATORS, rng)
        m = fn(good, rng)
        assert m.data != good, m.what
        seen.add(fn.__name__)
    assert len(seen) >= 4


def _result(**kw) -> ChildResult:
    base = dict(
        exit_code=0,
        signal=None,
        killed_after_hang=False,
        peak_rss_bytes=200 << 20,
        cpu_s=1.0,
        wall_s=1.0,
        stdout="",
        stderr="",
    )
    return ChildResult(**{**base, **kw})


def _case(**kw) -> Case:
    return Case("0-0", "grasp", "test", Path("."), [], [], **kw)


@pytest.mark.parametrize(
    "result, invariant",
    [
        (
            _result(exit_code=1, stderr="Traceback (most recent call last):\nOSError: x\n"),
            "traceback",
        ),
        (_result(exit_code=1, stderr="error: a\nerror: b\n"), "not one 'error:' line"),
        (_result(exit_code=1, stderr="oops\n"), "not one 'error:' line"),
        (_result(exit_code=3, stderr="error: a\n"), "exit code 3"),
        (_result(exit_code=None, signal=signal.SIGSEGV), "signal SIGSEGV"),
        (_result(exit_code=None, signal=signal.SIGXCPU, cpu_s=31.0), "CPU budget"),
        (_result(exit_code=None, signal=signal.SIGKILL, killed_after_hang=True), "hang"),
        (_result(peak_rss_bytes=3 << 30), "peak RSS"),
    ],
)
def test_check_names_the_broken_invariant(result, invariant):
    broken = check(Command("x", []), result, _case(), {}, 120.0)
    assert any(invariant in b for b in broken), broken


def test_check_passes_a_good_run_and_a_one_line_error():
    assert check(Command("x", []), _result(stdout="ok\n"), _case(), {}, 120.0) == []
    one = _result(exit_code=1, stderr="error: f.h5: not a grasp file\n")
    assert check(Command("x", []), one, _case(), {}, 120.0) == []
    report = _result(exit_code=1, stdout="error f.h5: [x] bad\n")
    assert check(Command("v", [], reports=True), report, _case(), {}, 120.0) == []


def test_check_markup_control_and_meaning():
    h = Hostile("[red]FZ0001[/red]", "FZ0001", "markup")
    rendered = _result(stdout="label FZ0001\n")
    assert "markup interpreted" in check(Command("x", []), rendered, _case(hostile=h), {}, 120)
    literal = _result(stdout="label [red]FZ0001[/red]\n")
    assert check(Command("x", []), literal, _case(hostile=h), {}, 120) == []
    # a table column or a shortened id may cut the literal text, not swallow it
    cut = _result(stdout="| [red]FZ0001[/r |\n")
    assert check(Command("x", []), cut, _case(hostile=h), {}, 120) == []
    c = Hostile("FZ0002\x1b[2J", "FZ0002", "control")
    raw = _result(stdout="FZ0002\x1b[2J\n")
    assert "control characters printed raw" in check(
        Command("x", []), raw, _case(hostile=c), {}, 120
    )
    cmd = Command("p", [], meaning="m")
    base = {"m": json.dumps({"a": 1}, sort_keys=True)}
    same = _result(stdout=json.dumps({"a": 1, "seconds": 3.0}))
    assert check(cmd, same, _case(), base, 120) == []
    other = _result(stdout=json.dumps({"a": 2}))
    assert any("changed meaning" in b for b in check(cmd, other, _case(), base, 120))


def test_check_a_changed_payload_must_be_refused():
    cmd = Command("predict --json", [], loads=True)
    case = _case(payload_changed=True)
    accepted = _result(stdout="{}")
    assert "changed payload accepted (exit 0)" in check(cmd, accepted, case, {}, 120)
    refused = _result(exit_code=1, stderr="error: p.h5: row 3's SHA-256 does not match\n")
    assert check(cmd, refused, case, {}, 120) == []
    # info describes a pack without hashing it: it is not a loading command
    assert check(Command("info", []), accepted, case, {}, 120) == []


def test_pack_column_rewrite_that_changes_nothing_is_not_a_payload_change():
    import io

    import h5py
    import numpy as np

    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        for name in ("labels", "groups", "sources", "grasp_ids"):
            f.create_dataset(
                name, data=np.array(["virtual"] * 3, dtype=object), dtype=h5py.string_dtype()
            )
        f.create_group("manifest").create_dataset(
            "file_name", data=np.array(["a", "b", "c"], dtype=object), dtype=h5py.string_dtype()
        )
    data = buf.getvalue()
    for i in range(40):
        m = h5mut.p_column(data, random.Random(f"1/{i}"))
        if m.hostile is None and "manifest" not in m.what:
            assert m.touches == set(), m.what  # every value is "virtual": nothing changed
