"""day4.metrics (metrics.csv: upsert, atomic, concurrent, corrupt-safe) and day4.gitinfo."""
from __future__ import annotations

import multiprocessing as mp
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from day4 import gitinfo, metrics, outputs

REPO = Path(__file__).resolve().parent.parent
HEADER = "run_id,date,day,experiment,git_sha,seed,robot,controller,n_steps,n_runs,metric,value,notes"


def _row(path: Path, run_id: str = "day4_gc_pd", metric: str = "improvement_x",
         value: float = 16.2, git_sha: str | None = "abc1234", notes: str = "kp200_kd20",
         **kw) -> dict:
    kw.setdefault("date", "2026-01-01")
    return metrics.log_row(run_id=run_id, experiment="grav_comp_vs_no", controller="pd_grav",
                           n_steps=2500, metric=metric, value=value, notes=notes,
                           git_sha=git_sha, path=path, **kw)


@pytest.fixture
def csv_path(tmp_path: Path) -> Path:
    return tmp_path / "metrics" / "metrics.csv"


def test_header_and_columns(csv_path):
    assert ",".join(metrics.COLUMNS) == HEADER
    row = _row(csv_path)
    lines = csv_path.read_text().splitlines()
    assert lines[0] == HEADER
    assert lines[1] == "day4_gc_pd,2026-01-01,4,grav_comp_vs_no,abc1234,0,Panda,pd_grav,2500,1,improvement_x,16.2,kp200_kd20"
    assert list(row) == list(metrics.COLUMNS)


def test_every_column_is_documented():
    for col in metrics.COLUMNS:
        assert re.search(rf"^{col}\s+\S", metrics.__doc__, re.M), f"{col} missing from the docstring table"


def test_default_path_and_date(monkeypatch, tmp_path, no_repo):
    monkeypatch.setenv(gitinfo.GIT_DIR_ENV, str(no_repo))    # not a repository
    row = metrics.log_row(run_id="r", experiment="e", controller="c", n_steps=1, metric="m",
                          value=1.0, notes="")
    rows = metrics.read_rows(outputs.metrics_path())           # conftest: DAY4_OUTPUT_DIR=tmp_path
    assert outputs.metrics_path() == tmp_path / "metrics" / "metrics.csv"
    assert rows == [row]
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2}", row["date"]) and row["git_sha"] == "nogit"


def test_upsert_replaces_same_key_and_keeps_others(csv_path):
    _row(csv_path, run_id="a", metric="m1", value=1.0)
    _row(csv_path, run_id="a", metric="m2", value=2.0)
    _row(csv_path, run_id="b", metric="m1", value=3.0)
    _row(csv_path, run_id="a", metric="m1", value=1.0, git_sha="def5678")   # another commit
    _row(csv_path, run_id="a", metric="m1", value=10.0)                     # re-run: replace
    rows = metrics.read_rows(csv_path)
    got = [(r["run_id"], r["git_sha"], r["metric"], r["value"]) for r in rows]
    assert got == [("a", "abc1234", "m1", "10.0"), ("a", "abc1234", "m2", "2.0"),
                   ("b", "abc1234", "m1", "3.0"), ("a", "def5678", "m1", "1.0")]


@pytest.mark.parametrize("value", [16.154097633556482, 144008.68757567366, 6.0123456789e-07, 0.0868, 3])
def test_value_round_trips_exactly(csv_path, value):
    _row(csv_path, value=value)
    assert float(metrics.read_rows(csv_path)[0]["value"]) == float(value)


def test_rejects_multiline_fields_and_empty_keys(csv_path):
    with pytest.raises(ValueError, match="one line"):
        _row(csv_path, notes="a\nb")
    with pytest.raises(ValueError, match="run_id"):
        _row(csv_path, run_id=" ")
    assert not csv_path.exists()


def test_interrupted_write_leaves_the_old_file(csv_path, monkeypatch):
    _row(csv_path, run_id="a", value=1.0)
    _row(csv_path, run_id="b", value=2.0)
    before = csv_path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("simulated crash before the rename")

    monkeypatch.setattr(metrics.os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        _row(csv_path, run_id="a", value=99.0)
    monkeypatch.undo()
    assert csv_path.read_bytes() == before
    assert [r["value"] for r in metrics.read_rows(csv_path)] == ["1.0", "2.0"]
    assert [p.name for p in csv_path.parent.iterdir() if p.suffix == ".tmp"] == []


def _writer(path: str, worker: int, start) -> None:
    start.wait()   # all processes race for the lock at once
    for k in range(10):
        metrics.log_row(run_id=f"w{worker}", experiment="concurrency", controller="none",
                        n_steps=k, metric=f"m{k}", value=worker * 100 + k, notes="",
                        git_sha="abc1234", date="2026-01-01", path=path)


@pytest.mark.slow
def test_concurrent_writers_lose_nothing(csv_path):
    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    start = ctx.Event()
    procs = [ctx.Process(target=_writer, args=(str(csv_path), w, start)) for w in range(8)]
    for p in procs:
        p.start()
    start.set()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0] * 8
    rows = metrics.read_rows(csv_path)
    assert len(rows) == 80
    assert {(r["run_id"], r["metric"]) for r in rows} == {(f"w{w}", f"m{k}") for w in range(8) for k in range(10)}
    assert all(float(r["value"]) == int(r["run_id"][1:]) * 100 + int(r["metric"][1:]) for r in rows)
    assert csv_path.read_text().count("\n") == 81


@pytest.mark.parametrize("garbage", [
    b"this is not,a metrics file\n1,2\n",                      # wrong header
    (HEADER + "\nday4,2026-01-01,4\n").encode(),                # a truncated row
    b"\xff\xfe\x00garbage",                                      # not UTF-8 text
])
def test_corrupt_file_is_moved_aside_not_destroyed(csv_path, garbage):
    csv_path.parent.mkdir(parents=True)
    csv_path.write_bytes(garbage)
    with pytest.raises(metrics.MetricsFormatError):
        metrics.read_rows(csv_path)                             # reading never moves it
    assert csv_path.read_bytes() == garbage
    with pytest.warns(metrics.MetricsWarning, match="moved aside"):
        _row(csv_path)
    aside = sorted(csv_path.parent.glob("metrics.csv.corrupt-*"))
    assert len(aside) == 1 and re.fullmatch(r"metrics\.csv\.corrupt-\d{8}T\d{6}", aside[0].name)
    assert aside[0].read_bytes() == garbage
    assert [r["run_id"] for r in metrics.read_rows(csv_path)] == ["day4_gc_pd"]


def test_missing_and_empty_files_read_as_no_rows(csv_path):
    assert metrics.read_rows(csv_path) == []
    csv_path.parent.mkdir(parents=True)
    csv_path.write_text("")
    assert metrics.read_rows(csv_path) == []
    _row(csv_path)                                              # an empty file is not corrupt
    assert not list(csv_path.parent.glob("*.corrupt-*"))


# --- gitinfo -------------------------------------------------------------------------

@pytest.fixture
def no_repo(tmp_path, monkeypatch) -> Path:
    """A folder git cannot see a repository from (even if TMPDIR sits inside one)."""
    d = tmp_path / "plain"
    d.mkdir()
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    monkeypatch.delenv(gitinfo.GIT_DIR_ENV, raising=False)
    return d


def test_nogit_outside_a_repository(no_repo, monkeypatch):
    assert gitinfo.short_sha(no_repo) == "nogit"
    monkeypatch.chdir(no_repo)
    assert gitinfo.short_sha() == "nogit"
    assert _row(no_repo / "metrics.csv", git_sha=None)["git_sha"] == "nogit"


def test_nogit_when_git_is_missing_or_cwd_is_gone(monkeypatch, tmp_path):
    monkeypatch.delenv(gitinfo.GIT_DIR_ENV, raising=False)
    assert gitinfo.short_sha(tmp_path / "does-not-exist") == "nogit"
    monkeypatch.setenv("PATH", str(tmp_path))                  # no git executable on PATH
    assert gitinfo.short_sha(REPO) == "nogit"
    assert gitinfo.is_ancestor_or_head(REPO, "abc1234") is False


def _repo_sha() -> str | None:
    if shutil.which("git") is None:
        return None
    p = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
    return p.stdout.strip() if p.returncode == 0 else None


def test_short_sha_and_ancestry_in_this_repository(monkeypatch, no_repo):
    sha = _repo_sha()
    if sha is None:
        pytest.skip("not a git checkout (or no git): nothing to compare with")
    assert gitinfo.short_sha(REPO) == sha
    assert gitinfo.is_ancestor_or_head(REPO, sha)
    first = subprocess.run(["git", "rev-list", "--max-parents=0", "HEAD"], cwd=REPO,
                           capture_output=True, text=True).stdout.split()[0]
    assert gitinfo.is_ancestor_or_head(REPO, first[:7])
    for bad in ("nogit", "0000000", "", "HEAD; rm -rf /"):
        assert gitinfo.is_ancestor_or_head(REPO, bad) is False
    monkeypatch.setenv(gitinfo.GIT_DIR_ENV, str(no_repo))      # the env var wins over cwd
    assert gitinfo.short_sha(REPO) == "nogit"
