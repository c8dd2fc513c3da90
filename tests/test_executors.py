"""trackagent.eval.executors: parsing, and the same results, retries and failure reports from
serial, local processes and a local Ray instance (toy jobs)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from trackagent.eval.executors import (
    ExecutorError,
    ExecutorSpec,
    check_executor,
    executor_option,
    parse_executor,
    run_jobs,
)


def square(x: int) -> int:
    return x * x


def flaky(marker: str, x: int) -> int:
    """Fails on its first attempt (leaves a marker file), succeeds on the second."""
    if not Path(marker).exists():
        Path(marker).write_text("")
        raise RuntimeError("first attempt fails")
    return x


def broken(x: int) -> int:
    raise ValueError(f"bad job {x}")


def dies(x: int) -> int:
    os._exit(3)


@pytest.mark.parametrize("text,spec", [
    ("serial", ExecutorSpec()),
    ("processes:3", ExecutorSpec("processes", 3)),
    ("ray", ExecutorSpec("ray", 0, None)),
    ("ray:10.0.0.5:6379", ExecutorSpec("ray", 0, "10.0.0.5:6379")),
    ("RAY:auto", ExecutorSpec("ray", 0, "auto")),
])
def test_parse_executor(text, spec):
    assert parse_executor(text) == spec
    assert parse_executor(spec.label) == spec


@pytest.mark.parametrize("bad,match", [
    ("proceses:2", "unknown executor 'proceses:2': use serial | processes:N | ray"),
    ("processes", "give the number of processes, e.g. processes:2"),
    ("processes:0", "give the number of processes"),
    ("ray:", "use ray"),
    ("", "unknown executor"),
])
def test_parse_executor_bad(bad, match):
    with pytest.raises(ExecutorError, match=match) as info:
        parse_executor(bad)
    assert "\n" not in str(info.value)


def test_workers_is_shorthand_for_processes():
    assert executor_option(None, None) == ExecutorSpec()
    assert executor_option(None, 1) == ExecutorSpec()
    assert executor_option(None, 2) == ExecutorSpec("processes", 2)
    assert executor_option("processes:2", 2) == ExecutorSpec("processes", 2)
    with pytest.raises(ExecutorError, match="give one of --workers / --executor"):
        executor_option("ray", 2)


def test_unreachable_ray_and_missing_ray(monkeypatch):
    pytest.importorskip("ray")
    with pytest.raises(ExecutorError, match=r"cannot reach a Ray cluster at 127.0.0.1:1 .*ray start --head"):
        check_executor(parse_executor("ray:127.0.0.1:1"))
    with pytest.raises(ExecutorError, match="use ray:HOST:PORT"):
        check_executor(parse_executor("ray:nohost"))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with pytest.raises(ExecutorError, match="RAY_ADDRESS is not set"):
        check_executor(parse_executor("ray:auto"))
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    called = []
    with pytest.raises(ExecutorError, match=r'needs Ray, which is not installed: pip install -e "\.\[cluster\]"'):
        run_jobs(parse_executor("ray"), square, [("a", (1,))], lambda i, r: called.append(i))
    assert called == []


def _run(spec, fn, args_list, **kw):
    got, ticks = {}, []
    failures = run_jobs(spec, fn, [(f"job{i}", a) for i, a in enumerate(args_list)],
                        lambda i, r: got.__setitem__(i, r), progress=lambda d, t: ticks.append((d, t)), **kw)
    return got, failures, ticks


SPECS = [ExecutorSpec(), ExecutorSpec("processes", 2)]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.label)
def test_same_results_and_progress(spec):
    got, failures, ticks = _run(spec, square, [(i,) for i in range(5)])
    assert got == {i: i * i for i in range(5)} and failures == []
    assert ticks[0] == (0, 5) and ticks[-1] == (5, 5) and len(ticks) == 6


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.label)
def test_a_failing_job_is_retried_once_then_reported(spec, tmp_path):
    got, failures, _ = _run(spec, flaky, [(str(tmp_path / "m"), 7)])
    assert got == {0: 7} and failures == []
    got, failures, ticks = _run(spec, broken, [(1,), (2,)])
    assert got == {} and [(f.name, f.attempts) for f in failures] == [("job0", 2), ("job1", 2)]
    assert failures[0].error == "ValueError: bad job 1" and ticks[-1] == (2, 2)


def test_a_dead_worker_is_retried_then_reported_and_the_others_kept():
    spec = ExecutorSpec("processes", 2)
    jobs = [("ok0", (0,)), ("dies", (0,)), ("ok2", (2,)), ("ok3", (3,))]
    got = {}


    failures = run_jobs(spec, _dispatch, [(n, (i, a[0])) for i, (n, a) in enumerate(jobs)],
                        lambda i, r: got.__setitem__(i, r))
    assert got == {0: 0, 2: 4, 3: 9}
    assert [(f.name, f.error, f.attempts) for f in failures] == [("dies", "worker process died", 2)]


def _dispatch(i: int, x: int) -> int:
    return dies(x) if i == 1 else square(x)


@pytest.mark.slow  # starts processes or trains
def test_ray_same_results_retries_and_failures(ray_local, tmp_path):
    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
    spec = parse_executor("ray")
    got, failures, ticks = _run(spec, square, [(i,) for i in range(4)])
    assert got == {i: i * i for i in range(4)} and failures == [] and ticks[-1] == (4, 4)
    got, failures, _ = _run(spec, flaky, [(str(tmp_path / "m"), 5)])
    assert got == {0: 5} and failures == []
    got, failures, _ = _run(spec, _dispatch, [(0, 3), (1, 0)])
    assert got == {0: 9} and [(f.name, f.attempts) for f in failures] == [("job1", 2)]
    got, failures, _ = _run(spec, broken, [(4,)])
    assert failures[0].error == "ValueError: bad job 4"
