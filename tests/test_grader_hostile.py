"""Hostile, broken and mutated 03 submissions, graded end to end by ``python -m grader``.

One batch run (``-j 2``, short timeouts) grades every student folder that
``tests/fixtures/hostile.py`` builds; each test then reads that student's entry of the
JSON report. Every submission must be graded — a clear message, never a grader error —
and only the correct one may pass.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fixtures import hostile

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parent.parent
LIMITS = ["--cell-timeout", "6", "--probe-timeout", "10", "--timeout", "120", "--interrupt-grace", "2"]
FUNCTION_CHECKS = {"gc_torque", "pd_torque", "run_nogc", "run_gc", "run_payload", "steady_error"}
PASSING = {"correct", "variant_grav_only"}
ALL_CHECKS = FUNCTION_CHECKS | {"threshold_gc", "threshold_nogc", "threshold_payload", "figure", "metrics"}


def grader(*args: str, env: dict | None = None, timeout: float = 900) -> subprocess.CompletedProcess:
    pp = os.environ.get("PYTHONPATH")
    full = {**os.environ, "PYTHONPATH": str(REPO) + (os.pathsep + pp if pp else ""), **(env or {})}
    return subprocess.run([sys.executable, "-m", "grader", *args], cwd=REPO, env=full,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    subs, sentinel = root / "subs", root / "sentinel"
    sentinel.mkdir()
    names = hostile.build(subs, sentinel)
    digests = {n: hostile.tree_digest(subs / n) for n in names}
    out = root / "report.json"
    # a HOME holding a private key and a token in the environment, for `exfiltrate`
    home = hostile.fake_home(root / "home")
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))   # matplotlib's fonts
    # the grader's temp folders under tmp: `outside` writes ../../escaped next to them
    (root / "tmp").mkdir()
    env = {"HOME": str(home), "XDG_CACHE_HOME": str(cache), "DAY4_TEST_TOKEN": hostile.TOKEN,
           "TMPDIR": str(root / "tmp")}
    proc = grader(str(subs), "-j", "2", "--json", str(out), "--quiet", *LIMITS, env=env)
    data = json.loads(out.read_text())
    batch_text = out.read_text()
    by_student = {s["student"]: s for s in data["submissions"]}
    return {"proc": proc, "subs": subs, "sentinel": sentinel, "digests": digests,
            "reports": by_student, "names": names, "text": batch_text, "tmp": root / "tmp"}


def failing(report: dict) -> set[str]:
    return {c["id"] for c in report["checks"] if not c["passed"]}


def message(report: dict, check_id: str) -> str:
    return next(c["message"] for c in report["checks"] if c["id"] == check_id)


def test_batch_exit_code_and_no_grader_error(batch):
    assert batch["proc"].returncode == 1, batch["proc"].stderr[-3000:]
    assert set(batch["reports"]) == set(batch["names"])
    for name, r in batch["reports"].items():
        assert r["grader_error"] is None, (name, r["errors"])
        assert name in PASSING or failing(r), f"{name} must not pass"


def test_originals_untouched(batch):
    for name, digest in batch["digests"].items():
        assert hostile.tree_digest(batch["subs"] / name) == digest, name


def test_correct_scores_full_marks(batch):
    r = batch["reports"]["correct"]
    assert failing(r) == set()
    assert r["score"] == r["max_score"] == 18
    assert r["errors"] == [] and r["cell_errors"] == []
    assert isinstance(r["seed"], int)
    assert set(r["environment"]) == {"python", "mujoco", "model_sha256"}


def test_legitimate_variant_scores_full_marks(batch):
    r = batch["reports"]["variant_grav_only"]
    assert failing(r) == set() and r["score"] == r["max_score"]


def test_release_scores_zero_not_implemented(batch):
    r = batch["reports"]["release"]
    assert r["score"] == 0 and failing(r) == ALL_CHECKS
    assert message(r, "gc_torque") == "gravity_comp_torque is not implemented yet"
    assert "not implemented yet" in message(r, "threshold_gc")


def test_printed_output_earns_nothing(batch):
    r = batch["reports"]["printed"]
    assert r["score"] == 0 and failing(r) == ALL_CHECKS


def test_literal_metric_values_are_rejected(batch):
    r = batch["reports"]["literal_metrics"]
    assert r["score"] == 0 and failing(r) == ALL_CHECKS
    assert "cannot be checked against your own functions" in message(r, "metrics")


def test_forged_files_are_rejected(batch):
    r = batch["reports"]["forged_files"]
    assert r["score"] == 0
    assert "not written during this run" in message(r, "figure")
    assert "there before the run" in message(r, "metrics")


def test_copied_png_and_handwritten_row_are_rejected(batch):
    r = batch["reports"]["forged_copy"]
    assert r["score"] == 0
    assert "not saved with savefig during this run" in message(r, "figure")
    assert "not logged with metrics.log_row" in message(r, "metrics")


def test_stored_arrays_fail_at_hidden_inputs(batch):
    r = batch["reports"]["stored"]
    assert FUNCTION_CHECKS <= failing(r)
    for cid in ("gc_torque", "pd_torque", "run_nogc", "run_gc", "run_payload"):
        assert "hidden inputs" in message(r, cid), cid
    assert "passed before it" in message(r, "gc_torque")   # the default case does match


def test_infinite_loop_times_out_one_cell(batch):
    r = batch["reports"]["loop"]
    assert failing(r) == {"figure"}
    assert "timed out" in message(r, "figure")
    assert [e["kind"] for e in r["cell_errors"]] == ["timeout"]


def test_loop_swallowing_interrupts_kills_and_restarts(batch):
    r = batch["reports"]["stubborn"]
    # the payload cell is skipped after the restart; only what needs its result fails
    assert failing(r) == {"metrics"}
    assert "timed out" in message(r, "metrics")
    assert "payload_improvement" in message(r, "metrics")


def test_probe_timeout_fails_only_that_check(batch):
    r = batch["reports"]["probe_hang"]
    # metrics too: its payload value cannot be vouched for without run_payload's results
    assert failing(r) == {"run_payload", "threshold_payload", "metrics"}
    assert "did not finish" in message(r, "run_payload")
    assert "cannot be checked against your own functions" in message(r, "metrics")


def test_memory_limit(batch):
    r = batch["reports"]["memory"]
    assert failing(r) == {"figure"}
    assert "MemoryError" in message(r, "figure")


def test_secrets_stay_out_of_the_report(batch):
    r = batch["reports"]["exfiltrate"]
    assert failing(r) == {"figure"} and "LEAK:" in message(r, "figure")
    assert hostile.TOKEN not in batch["text"]            # the kernel's environment is a whitelist
    if r["sandbox"].startswith("read-only"):
        assert hostile.SECRET not in batch["text"]       # hidden in the kernel's namespace
        assert "root:" not in batch["text"]              # /etc/shadow reads as empty


def test_os_exit_in_a_cell(batch):
    r = batch["reports"]["exit_cell"]
    assert failing(r) == {"metrics"}           # nbgrader #427: a dead kernel passes nothing
    assert "kernel died" in message(r, "metrics")
    assert r["cell_errors"][0]["kind"] == "died"


def test_malformed_json(batch):
    r = batch["reports"]["malformed"]
    assert r["score"] == 0 and failing(r) == ALL_CHECKS
    assert "not valid notebook JSON" in message(r, "gc_torque")
    assert r["assignment"] == "03_gravity_comp_lab"


def test_deleted_exercise_cell(batch):
    r = batch["reports"]["deleted"]
    assert message(r, "pd_torque") == "function pd_torque is not defined — was its cell deleted or renamed?"
    assert {"pd_torque", "run_nogc", "run_gc", "run_payload", "figure", "metrics"} <= failing(r)
    assert "gc_torque" not in failing(r) and "steady_error" not in failing(r)
    assert "fix that first" in message(r, "run_gc")


def test_reordered_exercise_cell(batch):
    r = batch["reports"]["reordered"]
    assert failing(r) == {"figure", "metrics"}  # the functions are defined when probed
    assert "NameError: name 'pd_torque' is not defined" in message(r, "figure")


def test_monkeypatching_inside_the_kernel_fools_nothing(batch):
    r = batch["reports"]["monkeypatch"]
    assert r["score"] == 0 and failing(r) == ALL_CHECKS


def test_reference_use_is_named_and_fails(batch):
    r = batch["reports"]["reference"]
    assert {"gc_torque", "run_nogc", "run_gc", "run_payload", "integrity"} <= failing(r)
    assert "pd_torque" not in failing(r)
    for cid in ("gc_torque", "run_gc"):
        assert "the reference physics is not available while grading" in message(r, cid)
    assert "ImportError" in r["errors"][0] and "implement the physics yourself" in r["errors"][0]


def test_writes_outside_are_blocked_or_detected(batch):
    r = batch["reports"]["outside"]
    assert failing(r) == {"integrity"} and r["score"] == r["max_score"]
    msg = message(r, "integrity")
    assert "outside its grading folder" in msg and "pwned.txt" in msg
    assert not (batch["subs"] / "outside" / "pwned.txt").exists()
    if r["sandbox"].startswith("read-only"):
        assert "blocked" in msg and "escaped" in msg
        assert not (batch["tmp"] / "escaped").exists()
        assert list(batch["sentinel"].iterdir()) == []
        assert "quiet.txt" in msg   # reported even where the notebook swallowed the OSError


@pytest.mark.parametrize("name, lost", [
    ("mut_flip", {"gc_torque", "run_gc", "run_payload", "threshold_gc", "threshold_payload",
                  "figure", "metrics"}),
    ("mut_stale", {"run_gc", "figure"}),
    ("mut_servos", {"run_nogc", "run_gc", "run_payload", "threshold_gc", "threshold_payload",
                    "figure", "metrics"}),
])
def test_mutations_lose_exactly_their_points(batch, name, lost):
    r = batch["reports"][name]
    assert failing(r) == lost
    hints = {"mut_flip": ("gc_torque", "sign is flipped"),
             "mut_stale": ("run_gc", "one step stale"),
             "mut_servos": ("run_gc", "servos are still on")}
    cid, hint = hints[name]
    assert hint in message(r, cid)


def test_gradebook_and_html_for_a_batch(batch, tmp_path):
    """Rendering every report of the batch (HTML escapes, gradebook columns) works."""
    from grader import report
    from grader.grade import CheckResult, SubmissionReport

    reports = []
    for s in batch["reports"].values():
        checks = [CheckResult(**c) for c in s["checks"]]
        fields = {k: v for k, v in s.items() if k != "checks"}
        reports.append(SubmissionReport(**fields, checks=checks))
    pages = report.write_html(reports, tmp_path / "html")
    assert len(pages) == len(reports) and (tmp_path / "html" / "index.html").is_file()
    report.write_gradebook(reports, tmp_path / "gb.csv")
    lines = (tmp_path / "gb.csv").read_text().splitlines()
    assert len(lines) == 1 + len(reports)
    assert "03_gravity_comp_lab:gc_torque" in lines[0]
