"""trackagent.timing: nested self-time sections, a no-op while no recorder is active."""

from __future__ import annotations

import time

from trackagent.timing import Sections, active, record, section


def test_sections_record_self_time_by_path():
    with record() as rec:
        t0 = time.perf_counter()
        with section("a"):
            time.sleep(0.002)
            with section("b"):
                time.sleep(0.004)
        outer_ms = (time.perf_counter() - t0) * 1000
        with section("a"):
            pass
    assert set(rec.ms) == {"a", "a/b"} and rec.calls == {"a": 2, "a/b": 1}
    assert rec.ms["a/b"] >= 4.0 and rec.ms["a"] >= 2.0
    # a's self time leaves out b's: together they are the outer block's wall time, not more
    assert rec.ms["a"] + rec.ms["a/b"] <= outer_ms + 0.5
    assert active() is None


def test_section_is_a_no_op_without_recorder():
    rec = Sections()
    with section("x"):
        pass
    assert rec.ms == {} and active() is None
    with record(rec):
        assert active() is rec
    assert active() is None
