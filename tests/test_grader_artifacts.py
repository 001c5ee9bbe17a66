"""The artifact evaluators (figure, metrics, threshold, ratio) on synthetic contexts, and a
static validation of every registered assignment's artifact checks."""
from __future__ import annotations

import hashlib
import os
import time
import types
from pathlib import Path

import numpy as np
import pytest

from day4 import manifest, metrics
from grader import artifacts
from grader import evidence as ev
from grader.run import collect_files
from grader.checks import registry
from grader.checks.base import ArtifactCheck, Assignment, FunctionCheck, Verdict

N = 50
T = np.arange(N) * 0.002
ERR = np.outer(np.linspace(0, 1, N), np.arange(1, 8) * 1e-3)


def _fc(cid: str) -> FunctionCheck:
    return FunctionCheck(cid, cid, 1, "f", lambda rng, h: [{}], lambda fn, c: (), lambda c: (),
                         lambda c, e, g: Verdict(True, ""))


FIG = ArtifactCheck("figure", "fig", 2, "figure", {"file": "f.png", "x_output": 0, "series": {
    "a": {"check": "run", "case": 0, "output": 1, "column": 1, "transform": "abs"},
    "b": {"check": "run", "case": 0, "output": 1, "column": 3, "transform": "raw"}}})
MET = ArtifactCheck("metrics", "met", 2, "metrics", {"n_steps": N, "rows": {
    "r1": {"experiment": "e", "controller": "c", "metric": "m", "value": "thing"}}})
TH_MAX = ArtifactCheck("th", "th", 1, "threshold", {"from": "run", "case": 0, "stat": "last", "max": "lim"})
TH_MIN = ArtifactCheck("th2", "th2", 1, "threshold", {"from": "run", "case": 0, "stat": "last", "min": "lim"})
RATIO = ArtifactCheck("ra", "ra", 1, "ratio", {"from": "run", "num_case": 1, "den_case": 0,
                                               "stat": "last", "min": "lim"})
ASSIGNMENT = Assignment("99_fake", "fake", (), (_fc("run"), FIG, MET, TH_MAX, TH_MIN, RATIO))


def _module(student_value: bool = False) -> types.ModuleType:
    mod = types.ModuleType("fake_checks")
    mod.stat_last = lambda result: float(np.abs(result[1][-1, 0]))
    mod.recompute_thing = lambda: 16.0
    mod.traj_tolerance = lambda ref: 1e-6
    if student_value:
        mod.student_thing = lambda results: 8.0
    return mod


@pytest.fixture
def ctx(tmp_path: Path):
    def make(**kw) -> artifacts.Context:
        base = dict(assignment=ASSIGNMENT, module=_module(), cases={"run": [{}, {}]},
                    expected={"run": [(T, ERR), (T, ERR)]},
                    student={"run": [(T, ERR), (T, 2 * ERR)]}, student_errors={"run": {}},
                    work=tmp_path, started=time.time() - 5,
                    thresholds={"lim": 1e-3, "metric_rtol": 0.02, "atol": 1e-8, "traj_rtol": 5e-4})
        base.update(kw)
        # what the runner hands the judge: files read without symlinks, validated records
        base["files"] = collect_files(tmp_path)
        base["savefig"] = [r for r in (ev.savefig_record(x) for x in base.get("savefig", [])) if r]
        return artifacts.Context(**base)
    return make


# -- figure --------------------------------------------------------------------

def _save_png(path: Path, blank: bool = False) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(2, 2))
    if not blank:
        ax.plot(T, ERR[:, 1])
    else:
        ax.set_axis_off()
    fig.savefig(path, dpi=40)
    plt.close(fig)
    return _capture(path)


def _capture(path: Path, **lines) -> dict:
    """A savefig record as the kernel sends it (``day4.kernel_boot.figure_record``)."""
    from day4.evidence import encode_arrays, series_key

    data = lines or {"a": (T, np.abs(ERR[:, 1])), "b": (T, ERR[:, 3])}
    arrays = {}
    for j, (x, y) in enumerate(data.values()):
        arrays[series_key(0, j, "x")], arrays[series_key(0, j, "y")] = x, y
    return {"path": str(path), "time": time.time(), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "axes": [{"xscale": "linear", "yscale": "log", "lines": [{"gid": g, "label": g} for g in data]}],
            "npz": encode_arrays(arrays)}


def test_figure_passes_with_the_right_series(ctx, tmp_path):
    cap = _save_png(tmp_path / "figures" / "f.png")
    v = artifacts.evaluate(FIG, ctx(savefig=[cap]))
    assert v.passed, v.message
    assert "series a, b match" in v.message


def test_figure_missing_names_the_cell_errors(ctx):
    v = artifacts.evaluate(FIG, ctx(hint=" — cell 3 (`x`): NameError: boom"))
    assert not v.passed and "was not written — cell 3" in v.message


def test_figure_not_a_png(ctx, tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "f.png").write_text("print('hello')")
    v = artifacts.evaluate(FIG, ctx())
    assert not v.passed and "does not decode" in v.message


def test_figure_blank(ctx, tmp_path):
    cap = _save_png(tmp_path / "figures" / "f.png", blank=True)
    v = artifacts.evaluate(FIG, ctx(savefig=[cap]))
    assert not v.passed and "blank" in v.message


def test_figure_older_than_the_run(ctx, tmp_path):
    p = tmp_path / "figures" / "f.png"
    cap = _save_png(p)
    os.utime(p, (time.time() - 3600,) * 2)
    v = artifacts.evaluate(FIG, ctx(savefig=[cap]))
    assert not v.passed and "not written during this run" in v.message


def test_figure_without_savefig_capture(ctx, tmp_path):
    _save_png(tmp_path / "figures" / "f.png")
    v = artifacts.evaluate(FIG, ctx(savefig=[]))
    assert not v.passed and "not saved with savefig" in v.message


def test_figure_overwritten_after_savefig(ctx, tmp_path):
    p = tmp_path / "figures" / "f.png"
    cap = _save_png(p)
    _save_png(p.with_name("g.png"))
    p.write_bytes(p.with_name("g.png").read_bytes() + b"\0")
    v = artifacts.evaluate(FIG, ctx(savefig=[cap]))
    assert not v.passed and "changed after it was saved" in v.message


@pytest.mark.parametrize("lines, words", [
    ({"a": (T, np.abs(ERR[:, 1]))}, "series b is missing"),
    ({"a": (T[::2], np.abs(ERR[::2, 1])), "b": (T, ERR[:, 3])}, "has 25 points, expected 50"),
    ({"a": (T, ERR[:, 1] + 1e-3), "b": (T, ERR[:, 3])}, "series a: y differs"),
    ({"a": (T + 1, np.abs(ERR[:, 1])), "b": (T, ERR[:, 3])}, "x is not t"),
    ({"a": (T, np.full(N, np.nan)), "b": (T, ERR[:, 3])}, "NaN"),
])
def test_figure_wrong_series_is_named(ctx, tmp_path, lines, words):
    p = tmp_path / "figures" / "f.png"
    _save_png(p)
    v = artifacts.evaluate(FIG, ctx(savefig=[_capture(p, **lines)]))
    assert not v.passed and words in v.message, v.message


def test_figure_with_a_forged_capture_of_junk(ctx, tmp_path):
    p = tmp_path / "figures" / "f.png"
    cap = _save_png(p)
    cap["axes"] = [{"lines": [{"gid": "a", "x": "no", "y": {"x": 1}}, "junk", 3]}, None]
    v = artifacts.evaluate(FIG, ctx(savefig=[cap]))
    assert not v.passed


# -- metrics -------------------------------------------------------------------

def _log(tmp_path: Path, **over) -> dict:
    kw = dict(run_id="r1", experiment="e", controller="c", n_steps=N, metric="m", value=16.1,
              notes="n", git_sha="nogit", path=tmp_path / "metrics" / "metrics.csv")
    kw.update(over)
    return {"row": metrics.log_row(**kw), "time": time.time()}


def test_metrics_pass(ctx, tmp_path):
    rec = _log(tmp_path)
    v = artifacts.evaluate(MET, ctx(metrics_log=[rec]))
    assert v.passed, v.message


def test_metrics_missing_file(ctx):
    v = artifacts.evaluate(MET, ctx())
    assert not v.passed and "was not written" in v.message


def test_metrics_row_not_logged_this_run(ctx, tmp_path):
    _log(tmp_path)
    v = artifacts.evaluate(MET, ctx(metrics_log=[]))
    assert not v.passed and "there before the run" in v.message


def test_metrics_bad_header(ctx, tmp_path):
    rec = _log(tmp_path)
    p = tmp_path / "metrics" / "metrics.csv"
    p.write_text(p.read_text().replace("run_id,", "id,", 1))
    v = artifacts.evaluate(MET, ctx(metrics_log=[rec]))
    assert not v.passed and "header" in v.message


def test_metrics_edited_after_logging(ctx, tmp_path):
    rec = _log(tmp_path)
    p = tmp_path / "metrics" / "metrics.csv"
    p.write_text(p.read_text().replace("16.1", "16.0"))
    v = artifacts.evaluate(MET, ctx(metrics_log=[rec]))
    assert not v.passed and "differs from the one log_row wrote" in v.message


def test_metrics_duplicate_rows(ctx, tmp_path):
    rec = _log(tmp_path)
    p = tmp_path / "metrics" / "metrics.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines + lines[1:]) + "\n")
    v = artifacts.evaluate(MET, ctx(metrics_log=[rec]))
    assert not v.passed and "expected exactly one" in v.message


@pytest.mark.parametrize("over, words", [
    ({"value": 20.0}, "differs from the recomputed 16"),
    ({"n_steps": 7}, "n_steps is 7"),
    ({"robot": "UR5"}, "robot is 'UR5'"),
    ({"day": 3}, "day is '3'"),
    ({"experiment": "x"}, "experiment is 'x'"),
    ({"git_sha": "abc1234"}, "not in a git repository"),
    ({"value": float("nan")}, "differs from the recomputed"),
])
def test_metrics_bad_fields(ctx, tmp_path, over, words):
    rec = _log(tmp_path, **over)
    v = artifacts.evaluate(MET, ctx(metrics_log=[rec]))
    assert not v.passed and words in v.message, v.message


def test_metrics_git_sha_in_a_repository(ctx, tmp_path):
    import subprocess

    repo = tmp_path / "repo"
    repo.mkdir()
    git = lambda *a: subprocess.run(["git", *a], cwd=repo, check=True, capture_output=True, text=True)
    git("init", "-q")
    git("-c", "user.email=a@b", "-c", "user.name=a", "commit", "-q", "--allow-empty", "-m", "one")
    head = git("rev-parse", "--short", "HEAD").stdout.strip()
    ok = artifacts.evaluate(MET, ctx(metrics_log=[_log(tmp_path, git_sha=head)], git_repo=repo))
    assert ok.passed, ok.message
    bad = artifacts.evaluate(MET, ctx(metrics_log=[_log(tmp_path, git_sha="deadbee")], git_repo=repo))
    assert not bad.passed and "not HEAD or an ancestor" in bad.message


def test_metrics_value_must_be_the_students_own(ctx, tmp_path):
    """With student_<value>(results), a hard-coded right number fails."""
    rec = _log(tmp_path)
    v = artifacts.evaluate(MET, ctx(metrics_log=[rec], module=_module(student_value=True)))
    assert not v.passed and "not what your own functions give" in v.message


# -- threshold, ratio ------------------------------------------------------------

def test_thresholds(ctx):
    c = ctx()  # stat_last of case 0 = |ERR[-1, 0]| = 1e-3
    assert artifacts.evaluate(TH_MAX, c).passed
    assert artifacts.evaluate(TH_MIN, c).passed
    c = ctx(thresholds={"lim": 5e-4})
    assert not artifacts.evaluate(TH_MAX, c).passed
    v = artifacts.evaluate(RATIO, ctx(thresholds={"lim": 1.5}))
    assert v.passed and "2×" in v.message
    assert not artifacts.evaluate(RATIO, ctx(thresholds={"lim": 3.0})).passed


def test_threshold_without_a_result_or_with_junk(ctx):
    v = artifacts.evaluate(TH_MAX, ctx(student={"run": [None, None]},
                                       student_errors={"run": {0: "raised ValueError: x"}}))
    assert not v.passed and "raised ValueError" in v.message
    v = artifacts.evaluate(TH_MAX, ctx(student={"run": [(T, np.zeros(3)), None]}))
    assert not v.passed and "could not compute" in v.message
    v = artifacts.evaluate(TH_MIN, ctx(student={"run": [(T, np.full((N, 7), np.nan)), None]}))
    assert not v.passed


# -- framework ---------------------------------------------------------------------

def test_unknown_kind_is_a_grader_bug(ctx):
    with pytest.raises(artifacts.GraderBug, match="unknown kind"):
        artifacts.evaluate(ArtifactCheck("x", "x", 1, "tracking_figure", {}), ctx())


def test_validate_catches_broken_params():
    bad = Assignment("98_bad", "bad", (), (_fc("run"),
        ArtifactCheck("t", "t", 1, "threshold", {"from": "nope", "stat": "zzz", "max": "missing"}),
        ArtifactCheck("k", "k", 1, "improvement", {})))
    errs = artifacts.validate(bad, _module(), {"lim": 1.0})
    assert any("'from'" in e for e in errs) and any("stat_zzz" in e for e in errs)
    assert any("unknown kind" in e for e in errs) and any("'missing'" in e for e in errs)


@pytest.mark.parametrize("name", sorted(registry.assignments()))
def test_every_registered_assignment_is_evaluable(name):
    """Every artifact check of every assignment has a known kind and valid params."""
    from grader import grade

    a = registry.get(name)
    mod = grade.check_module(a)
    assert artifacts.validate(a, mod, manifest.thresholds()) == []
