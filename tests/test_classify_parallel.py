"""Parallel evaluation: ``--jobs 2`` (a spawned process pool) and Ray give exactly the
repetitions that the serial loop gives: the same seeds, splits, rates and confusion matrices."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from _classify_toy import toy_arrays, write_dataset
from click.testing import CliRunner

from haptic.classify.evaluate import evaluate
from haptic.classify.presets import get_preset
from haptic.cli import cli


def _small_preset():
    """The default preset with few epochs: the test checks identity, not accuracy."""
    p = get_preset("default")

    def short(cfg, n):
        return dataclasses.replace(cfg, epochs=n, min_steps_per_class=0)

    return dataclasses.replace(
        p,
        tactile=dataclasses.replace(p.tactile, config=short(p.tactile.config, 3)),
        kinesthetic=dataclasses.replace(p.kinesthetic, config=short(p.kinesthetic.config, 4)),
        fusion=short(p.fusion, 5),
        neural_arm_min_steps=None,
    )


def _same(a, b) -> None:
    assert [r.seed for r in a.repetitions] == [r.seed for r in b.repetitions]
    for ra, rb in zip(a.repetitions, b.repetitions, strict=True):
        assert set(ra.results) == set(rb.results)
        for name, x in ra.results.items():
            y = rb.results[name]
            assert x.classes == y.classes and x.n == y.n
            assert x.accuracy == y.accuracy, name
            np.testing.assert_array_equal(x.confusion, y.confusion)


@pytest.fixture(scope="module")
def toy():
    # noisy enough that the classifiers are not all perfect: a differing posterior would show
    return toy_arrays(3, 6, seed=3)


@pytest.fixture(scope="module")
def serial(toy):
    import torch

    torch.set_num_threads(1)
    return evaluate(toy, _small_preset(), repeats=2, train_per_class=4, seed=5)


def test_process_pool_matches_serial(toy, serial):
    stages = []
    par = evaluate(
        toy,
        _small_preset(),
        repeats=2,
        train_per_class=4,
        seed=5,
        jobs=2,
        progress=lambda s, d, t: stages.append(s),
    )
    _same(serial, par)
    # epoch progress comes back from the workers, labelled with its repetition
    assert any(s.startswith("repetition 2/2 · ") for s in stages)
    assert any("neural arm" in s for s in stages)


def test_ray_matches_serial(toy, serial):
    import os

    if os.environ.get("HAPTIC_REQUIRE_RAY"):  # CI installs the ray extra: a skip would hide it
        import ray
    else:
        ray = pytest.importorskip(
            "ray", reason="Ray is not installed (pip install 'haptic-toolkit[ray]')"
        )
    assert not ray.is_initialized()
    par = evaluate(
        toy, _small_preset(), repeats=2, train_per_class=4, seed=5, jobs=2, backend="ray"
    )
    _same(serial, par)
    assert not ray.is_initialized()  # the local cluster it started is shut down


def test_cli_jobs_gives_the_same_json(tmp_path):
    write_dataset(toy_arrays(3, 5, seed=1), tmp_path / "d")
    runner = CliRunner()
    out = {}
    for jobs in ("1", "2"):
        res = runner.invoke(
            cli,
            [
                "evaluate",
                str(tmp_path / "d"),
                "--repeats",
                "2",
                "--train-per-class",
                "3",
                "--jobs",
                jobs,
                "--json",
            ],
        )
        assert res.exit_code == 0, res.output
        out[jobs] = json.loads(res.stdout)
    assert out["1"]["jobs"] == 1 and out["2"]["jobs"] == 2
    assert out["1"]["threads_per_job"] == out["2"]["threads_per_job"] == 1
    for key in ("summary", "dataset_fingerprint"):
        assert out["1"][key] == out["2"][key]
    assert [r["accuracy"] for r in out["1"]["repetitions"]] == [
        r["accuracy"] for r in out["2"]["repetitions"]
    ]


def test_cli_errors(tmp_path):
    write_dataset(toy_arrays(2, 4), tmp_path / "d")
    runner = CliRunner()
    res = runner.invoke(cli, ["evaluate", str(tmp_path / "d"), "--address", "auto"])
    assert res.exit_code == 2 and "--backend ray" in res.output
    import torch

    if not torch.cuda.is_available():
        res = runner.invoke(cli, ["evaluate", str(tmp_path / "d"), "--device", "cuda"])
        assert res.exit_code == 1 and "no CUDA GPU" in res.output
        assert "Traceback" not in res.output


def test_a_repetition_error_comes_back_as_itself(toy):
    from haptic.errors import DatasetError

    with pytest.raises(DatasetError, match="too few grasps") as exc:
        evaluate(toy, _small_preset(), repeats=2, train_per_class=6, seed=0, jobs=2)
    assert exc.value.hint == "lower --train-per-class"


def test_ray_missing_is_one_line(toy, monkeypatch):
    import sys

    from haptic.classify.parallel import ParallelError

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ParallelError, match="needs Ray") as exc:
        evaluate(toy, _small_preset(), repeats=1, train_per_class=4, backend="ray")
    assert "haptic-toolkit[ray]" in exc.value.hint
