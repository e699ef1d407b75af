"""Running an evaluation's repetitions in parallel: a local process pool or a Ray cluster.

Every repetition is :func:`~.evaluate.run_repetition` of (arrays, preset, split plan, seed),
nothing else, so where it runs does not change what it computes: the same seed
draws the same split and initialises the same networks. What does change a result is torch's
thread count: a parallel reduction sums in another order, and the posteriors of a repetition
trained on 2 threads differ from 1 thread's by up to 2e-5 (measured), enough to flip a grasp
near a tie. So every repetition, serial ones included, runs on the same number of threads,
:data:`DEFAULT_THREADS` unless ``--threads`` says otherwise, and ``--jobs`` never changes it:
``--jobs 1`` and ``--jobs 2`` agree bit for bit. One thread per repetition is also the fast
choice for these small networks: on the shared 2-core VM one repetition of a toy set took
4.9 s on 1 thread and 48 s on 2 (threads spinning against other users' work).

The dataset goes to each worker once (the pool's initializer, Ray's object store), not with
every task. Epoch progress comes back through a queue, labelled with its repetition.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import sys
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from ..dataset.arrays import GraspArrays
from ..errors import HapticError
from .presets import Preset
from .train import Progress

BACKENDS = ("local", "ray")


class ParallelError(HapticError):
    """The parallel backend could not run (Ray missing, cluster unreachable, a worker died)."""


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


#: torch threads per repetition unless told otherwise (see the module's docstring)
DEFAULT_THREADS = 1


def oversubscribed(jobs: int, threads: int, cores: int | None = None) -> str | None:
    """A one-line note when ``jobs`` x ``threads`` exceeds the cores, else None."""
    cores = available_cores() if cores is None else cores
    if jobs * threads > cores:
        return (
            f"note: {jobs} job(s) x {threads} thread(s) on {cores} core(s): the repetitions "
            "will compete for the cores; --jobs at most the core count is fastest"
        )
    return None


def rep_label(index: int, total: int, stage: str) -> str:
    """The label of one repetition's epoch progress (the CLI keys one bar per repetition on it)."""
    return f"repetition {index + 1}/{total} · {stage}"


# --- local process pool ----------------------------------------------------------------------

_WORKER: dict = {}


def _stdout_to_stderr() -> None:
    """A worker's fd 1 is the parent's stdout, where ``--json`` prints its one object: a line
    that a worker, torch or any library in it prints there lands in that output. The
    worker's stdout, Python's and the file descriptor's, goes to stderr instead."""
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        pass
    os.dup2(2, 1)
    sys.stdout = sys.stderr


def _init_worker(arrays: GraspArrays, threads: int, device: str, events) -> None:
    _stdout_to_stderr()
    import torch

    from .train import set_device

    torch.set_num_threads(threads)
    set_device(device)
    _WORKER.update(arrays=arrays, events=events)


def _pool_task(index: int, total: int, preset: Preset, plan, seed: int, anytime: bool = False):
    from .evaluate import run_repetition

    events = _WORKER["events"]

    def progress(stage: str, done: int, n: int) -> None:
        events.put((rep_label(index, total, stage), done, n))

    return index, run_repetition(_WORKER["arrays"], preset, plan, seed, progress, anytime)


def _drain(events, progress: Progress | None, stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            item = events.get(timeout=0.2)
        except queue_mod.Empty:
            continue
        except (EOFError, OSError):
            return
        if progress is not None:
            progress(*item)


def run_local(
    arrays: GraspArrays,
    preset: Preset,
    plan,
    seeds: list[int],
    *,
    jobs: int,
    threads: int,
    device: str = "cpu",
    progress: Progress | None = None,
    on_repetition: Callable | None = None,
    anytime: bool = False,
) -> list:
    # spawn, not fork: a forked child inherits torch's thread pool in whatever state the
    # parent left it, which can deadlock; spawn costs one torch import per worker
    ctx = mp.get_context("spawn")
    # nothing the parent has buffered may be written twice or after a worker's output
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    events = ctx.Queue()
    stop = threading.Event()
    drainer = threading.Thread(target=_drain, args=(events, progress, stop), daemon=True)
    drainer.start()
    out: dict[int, object] = {}
    try:
        with ProcessPoolExecutor(
            max_workers=min(jobs, len(seeds)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(arrays, threads, device, events),
        ) as pool:
            pending = {
                pool.submit(_pool_task, i, len(seeds), preset, plan, s, anytime)
                for i, s in enumerate(seeds)
            }
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    try:
                        i, rep = fut.result()
                    except HapticError:
                        for p in pending:
                            p.cancel()
                        raise
                    except Exception as exc:  # a worker killed (out of memory) or crashed
                        for p in pending:
                            p.cancel()
                        raise ParallelError(
                            f"a repetition's worker process failed: {type(exc).__name__}: {exc}",
                            hint="rerun with --jobs 1 to see the error in place",
                        ) from None
                    out[i] = rep
                    if on_repetition is not None:
                        on_repetition(len(out) - 1, rep)
    finally:
        stop.set()
        drainer.join(timeout=2)
    return [out[i] for i in range(len(seeds))]


# --- Ray ---------------------------------------------------------------------------------------


def _ray_task(
    arrays: GraspArrays,
    preset: Preset,
    plan,
    seed: int,
    threads: int,
    device: str,
    anytime: bool = False,
):
    import torch

    from .evaluate import run_repetition
    from .train import set_device

    torch.set_num_threads(threads)
    set_device(device)
    return run_repetition(arrays, preset, plan, seed, anytime=anytime)


def run_ray(
    arrays: GraspArrays,
    preset: Preset,
    plan,
    seeds: list[int],
    *,
    jobs: int,
    threads: int,
    device: str = "cpu",
    address: str | None = None,
    on_repetition: Callable | None = None,
    anytime: bool = False,
) -> list:
    try:
        import ray
    except ImportError:
        raise ParallelError(
            "--backend ray needs Ray, which is not installed",
            hint="pip install 'haptic-toolkit[ray]', or use --backend local",
        ) from None
    started = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                # a private local cluster sized to --jobs: repetitions take a CPU each
                ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)
        except Exception as exc:  # ConnectionError, RuntimeError, ...: Ray's own kinds
            raise ParallelError(
                f"cannot start or reach the Ray cluster"
                f"{' at ' + address if address else ''}: {exc}",
                hint="check --address (ray status on the head node)",
            ) from None
        started = True
    try:
        # a GPU run asks Ray for a GPU per task: Ray then places tasks on GPU nodes only
        gpus = 1 if device == "cuda" else 0
        task = ray.remote(num_cpus=threads, num_gpus=gpus)(_ray_task)
        ref = ray.put(arrays)  # once, to the object store; every task reads the same copy
        refs = [task.remote(ref, preset, plan, s, threads, device, anytime) for s in seeds]
        index = {r: i for i, r in enumerate(refs)}
        out: dict[int, object] = {}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                try:
                    out[index[r]] = ray.get(r)
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.as_instanceof_cause()
                    if isinstance(cause, HapticError):
                        raise cause from None
                    raise ParallelError(
                        f"a repetition failed on the Ray cluster: {cause}"
                    ) from None
                if on_repetition is not None:
                    on_repetition(len(out) - 1, out[index[r]])
        return [out[i] for i in range(len(seeds))]
    finally:
        if started:
            ray.shutdown()


def run_parallel(
    arrays: GraspArrays,
    preset: Preset,
    plan,
    seeds: list[int],
    *,
    jobs: int,
    backend: str = "local",
    address: str | None = None,
    threads: int | None = None,
    device: str | None = None,
    progress: Progress | None = None,
    on_repetition: Callable | None = None,
    anytime: bool = False,
) -> list:
    if backend not in BACKENDS:
        raise ParallelError(
            f"unknown backend {backend!r}", hint=f"use one of {', '.join(BACKENDS)}"
        )
    from .train import current_device

    threads = threads or DEFAULT_THREADS
    # auto resolves here, once: every worker then trains where the first one would
    device = device if device in ("cpu", "cuda") else current_device().type
    if backend == "ray":
        return run_ray(
            arrays,
            preset,
            plan,
            seeds,
            jobs=jobs,
            threads=threads,
            device=device,
            address=address,
            on_repetition=on_repetition,
            anytime=anytime,
        )
    return run_local(
        arrays,
        preset,
        plan,
        seeds,
        jobs=jobs,
        threads=threads,
        device=device,
        progress=progress,
        on_repetition=on_repetition,
        anytime=anytime,
    )
