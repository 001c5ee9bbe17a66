"""bench/gradescope_overhead.py (part of ``make bench``): its goals and how it reads a
results.json. No timing is asserted; the benchmark itself never runs in ``make test``."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("day4_bench_gs", REPO / "bench" / "gradescope_overhead.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def test_goals_are_the_issues(bench):
    assert [(g.text, g.limit) for g in bench.GOALS] == [
        ("run_autograder on one lab at most 1 s slower than the CLI", 1.0),
        ("the container tier adds ≤ 0.1 s per submission", 0.1)]


def test_only_slower_is_a_miss(bench):
    # run_autograder faster than the CLI, by any margin, is no miss; a cheaper tier neither.
    rows = bench.evaluate({"autograder_minus_cli_s": -3.5, "container_minus_none_s": -0.05})
    assert [r.status for r in rows] == ["PASS", "PASS"] and bench.exit_code(rows) == 0
    rows = bench.evaluate({"autograder_minus_cli_s": 1.0, "container_minus_none_s": 0.1})
    assert [r.status for r in rows] == ["PASS", "PASS"]
    rows = bench.evaluate({"autograder_minus_cli_s": 1.2, "container_minus_none_s": 0.11})
    assert [r.status for r in rows] == ["MISS", "MISS"] and bench.exit_code(rows) == 1


def test_unmeasured_is_na_and_a_wrong_grade_is_invalid(bench):
    rows = bench.evaluate({"autograder_minus_cli_s": 0.2}, {"container_minus_none_s": "needs root"},
                          invalid={"autograder_minus_cli_s"})
    assert [r.status for r in rows] == ["INVALID", "n/a"] and bench.exit_code(rows) == 1
    table = bench.goal_table(rows)
    assert "needs root" in table and "+0.200 s" in table
    assert bench.exit_code(bench.evaluate({})) == 0      # nothing measured: nothing missed


def test_results_json_gives_duration_tier_and_marks(bench):
    res = {"tests": [{"status": "passed", "visibility": "visible"}, {"status": "failed", "visibility": "hidden"}],
           "extra_data": {"notebooks": [{"duration_s": 11.5, "sandbox_tier": "container"}]}}
    assert bench.graded_in(res) == (11.5, "container", True)
    res["tests"][0]["status"] = "failed"
    assert bench.graded_in(res)[2] is False
    assert bench.graded_in({}) == (None, None, False)
    assert bench.median_difference([3.0, 1.0, 2.0], [1.5]) == 0.5 and bench.median_difference([], [1.0]) is None


def test_the_tier_difference_is_paired_by_round(bench):
    # round 2 ran on a slower machine for both kinds: the pairs cancel it, medians would not
    container, none = [5.0, 9.0, 5.1], [4.95, 8.9, 5.05]
    med, lo, hi = bench.paired_difference(container, none)
    assert abs(med - 0.05) < 1e-9 and abs(lo - 0.05) < 1e-9 and abs(hi - 0.1) < 1e-9
    assert bench.paired_difference([], [1.0]) is None
    assert bench.median_coverage(5) == 1 - 2 / 32 and bench.median_coverage(1) == 0.0


def test_phase_medians_come_from_results_timings(bench):
    res = {"extra_data": {"notebooks": [{"timings": {"kernel_start": 1.0, "cells": 2.0, "x": "n/a"}}]}}
    assert bench.timings_of(res) == {"kernel_start": 1.0, "cells": 2.0}
    runs = [{"timings": {"kernel_start": 1.0}}, {"timings": {"kernel_start": 3.0, "cells": 2.0}}, {"timings": {}}]
    assert bench.phase_medians(runs) == {"kernel_start": 2.0, "cells": 2.0}


@pytest.mark.skipif(__import__("os").geteuid() != 0, reason="the container tier needs root")
def test_the_tier_cost_pieces_run_a_real_sandbox_and_leave_nothing(bench):
    # what bench/tier_cost.py times: a container sandbox around /bin/sleep, told to end like a
    # kernel; nothing of its uid is left, its grading folder is gone (no timing asserted)
    import tier_cost

    from grader.sandbox import box

    seen = []
    real = tier_cost._sandbox

    def spy(tier):
        b, layout = real(tier)
        seen.append((b, layout))
        return b, layout

    tier_cost._sandbox = spy
    try:
        for tier in ("container", "none"):
            start, end = tier_cost.one_lifecycle(tier)
            assert start > 0 and end > 0
        poll, read = tier_cost.watch_round_s(rounds=2)
        assert poll > 0 and read > 0
    finally:
        tier_cost._sandbox = real
    for b, layout in seen:
        assert not layout.root.exists()
        if b.tier == "container":
            assert not box.uid_processes(layout.uid)
            assert b.current.ended is not None and b.ended()
