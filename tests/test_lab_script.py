"""`make lab`'s first step: the plain-script lab prints the measured lines and writes its outputs."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from day4 import manifest, metrics
from grader import reference as R

ROOT = Path(__file__).resolve().parent.parent
LINE = re.compile(r"Mean tracking error reduced from ([0-9.e+-]+) rad to ([0-9.e+-]+) rad "
                  r"\(([0-9.e+-]+)× improvement\)")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab")
    env = {**os.environ, "DAY4_OUTPUT_DIR": str(out), "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "src/day4_grav_comp.py"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    return proc, out


def test_script_succeeds_and_prints_both_lines(run):
    proc, _ = run
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = LINE.findall(proc.stdout)
    assert len(found) == 2, proc.stdout            # exact model, then the payload reality check
    exact = R.compare()
    payload = R.compare(payload_mass=manifest.lab().payload_mass)
    for (a, b, z), ref in zip(found, (exact, payload)):
        assert float(a) == pytest.approx(ref.mean_no_gc, rel=5e-3)
        assert float(b) == pytest.approx(ref.mean_gc, rel=0.05)     # printed with 2 digits
        assert float(z) == pytest.approx(ref.improvement, rel=0.01)


def test_script_writes_the_figure(run):
    _, out = run
    png = out / "figures" / "day4_tracking_error.png"
    img = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert img.shape[0] > 400 and img.shape[1] > 800
    assert img.std() > 10                          # not blank


def test_script_writes_the_three_metrics_rows(run):
    """The lab's physical results: the PD-only sag, the payload residual and their ratio —
    not the exact-model ratio (~1e5, how far the push transient has decayed)."""
    _, out = run
    rows = metrics.read_rows(out / "metrics" / "metrics.csv")
    by_id = {r["run_id"]: r for r in rows}
    assert set(by_id) == {"day4_pd_sag", "day4_gc_payload_residual", "day4_gc_pd_payload"}
    row = by_id["day4_pd_sag"]
    assert (row["day"], row["experiment"], row["seed"], row["robot"], row["controller"],
            row["n_steps"], row["n_runs"], row["metric"], row["notes"]) == (
        "4", "grav_comp_vs_no", "0", "Panda", "pd", "2500", "1", "steady_error_rad", "kp200_kd20")
    exact, payload = R.compare(), R.compare(payload_mass=manifest.lab().payload_mass)
    assert float(row["value"]) == pytest.approx(exact.mean_no_gc, rel=1e-6)
    assert float(by_id["day4_gc_payload_residual"]["value"]) == pytest.approx(payload.mean_gc, rel=1e-6)
    assert float(by_id["day4_gc_pd_payload"]["value"]) == pytest.approx(payload.improvement, rel=1e-6)
    assert all(float(r["value"]) < 1e3 for r in rows)


def test_script_is_generated_from_the_notebook():
    text = (ROOT / "src" / "day4_grav_comp.py").read_text()
    assert "GENERATED FILE" in text.splitlines()[1]
    assert "def run_controller(" in text and "check(" not in text  # self-checks are notebook-only


def R_model():
    from day4 import model

    return model.load_model()


HEADLINE = re.compile(r"^PD alone sags ([0-9.e+-]+) rad \(mean \|e\| of joints 2 and 4.*joint 4 ([0-9.e+-]+) rad, "
                      r"predicted ([0-9.e+-]+)\)")


def test_the_results_lead_with_the_sag_not_the_transient_ratio(run):
    """The first result line is the meaningful number (the sag, with its hand prediction);
    the seed's 'Mean tracking error reduced …' line, whose 1.44e5× is a decaying push tail,
    comes after it."""
    proc, _ = run
    out = proc.stdout.splitlines()
    k = next(i for i, ln in enumerate(out) if ln.startswith("PD alone sags"))
    assert not any(LINE.match(ln) for ln in out[:k]), "the seed's ratio line comes before the sag"
    first = out[k]
    mt = HEADLINE.match(first)
    assert mt, first
    ref = R.compare()
    assert float(mt.group(1)) == pytest.approx(ref.mean_no_gc, rel=5e-3)
    lab = manifest.lab()
    sag4 = abs(R.run_controller(False)[1][-1, 3])                      # joint 4 at the end
    g4 = R.gravity(R_model(), np.r_[lab.q_home, 0.0, 0.0])[3]
    assert float(mt.group(2)) == pytest.approx(sag4, rel=5e-3)
    assert float(mt.group(3)) == pytest.approx(g4 / lab.kp[3], rel=5e-3)  # K_p⁻¹ g, joint 4
    assert LINE.match(out[k + 1]), out[k + 1]


def test_the_figure_title_leads_with_the_sag_and_the_payload_ratio():
    """The title's numbers are the run's (format fields, no literal), and it says what the
    sag number is: the mean |e| of joints 2 and 4 over the last second, as the console does."""
    text = (ROOT / "src" / "day4_grav_comp.py").read_text()
    title = text[text.index("title = ("): text.index("fig_path = ")]
    assert title.split('f"', 1)[1].startswith("PD alone sags {1e3 * a:"), title
    assert "} mrad (mean |e|, joints 2 and 4, t ∈ (4, 5] s)" in title, title
    assert "{payload_improvement:" in title and "{improvement" not in title, title
    # every other digit is a label (joints 2 and 4, the window), none a result
    literal = re.sub(r"\{[^}]*\}", "", title.split("=", 1)[1])
    assert re.findall(r"\d+(?:\.\d+)?", literal) == ["2", "4", "4", "5"], literal


def test_payload_residual_matches_the_hand_prediction(run):
    proc, _ = run
    mt = re.search(r"residual with gravity comp: predicted ([0-9.e+-]+) rad, measured ([0-9.e+-]+) rad",
                   proc.stdout)
    assert mt, proc.stdout[-2000:]
    pred, meas = float(mt.group(1)), float(mt.group(2))
    assert meas == pytest.approx(R.compare(payload_mass=manifest.lab().payload_mass).mean_gc, rel=5e-3)
    assert pred == pytest.approx(meas, rel=0.02)       # K_p⁻¹ J_pᵀ m g: 0.00574 vs 0.00572


def test_no_lock_file_is_left_next_to_the_metrics(run):
    _, out = run
    assert sorted(p.name for p in (out / "metrics").iterdir()) == ["metrics.csv"]
