"""The machine-readable mistake contract: a failed check names its likely mistake by a
stable id (``checks[].mistake``) and a label (``checks[].mistake_label``); an accepted
variant passes with a ``note``. The ids are in ``day4.exercises.mistakes.LABELS``."""
from __future__ import annotations

import json

import numpy as np
import pytest

from day4 import exercises
from day4.exercises import mistakes, public
from grader import judge
from grader.checks import registry
from grader.evidence import ProbeResult

ACCEPTED = {("gc_torque", "gravity_only")}   # a second reference, not a mistake


def test_ids_are_snake_case_and_labels_short():
    for k, v in mistakes.LABELS.items():
        assert k.isidentifier() and k == k.lower(), k
        assert 0 < len(v) <= 90, k
    with pytest.raises(KeyError, match="unknown mistake id"):
        mistakes.label("no_such_mistake")


@pytest.mark.parametrize("rt", exercises.all_checks(), ids=lambda rt: rt.id)
def test_every_stored_mistake_is_named_with_a_known_id(rt):
    """Each public case's stored mistake arrays, returned as the answer, fail with an id."""
    for pc in public.cases(rt.id):
        for key, arr in pc.alt.items():
            if (rt.id, key) in ACCEPTED or len(pc.expected) != 1:
                continue   # several outputs: a mistake changes one of them (tested elsewhere)
            if arr.shape != pc.expected[0].shape:   # trajectories are stored at ::THIN
                continue
            if np.allclose(arr, pc.expected[0], rtol=1e-6, atol=1e-8):
                continue   # the mistake makes no difference on this case
            v = rt.compare(pc.case, pc.expected, (arr,), pc.alt)
            assert not v.passed, (rt.id, key)
            assert v.mistake in mistakes.LABELS, (rt.id, key, v.mistake, v.message)
            assert v.mistake_label == mistakes.LABELS[v.mistake]


def _verdict(check_id: str, fn) -> judge.CheckResult:
    c = registry.find(check_id)
    cases = c.cases(np.random.default_rng(3), True)
    expected = [c.expect(case) for case in cases]
    results = [c.call(fn, case) for case in cases]
    return judge.function_verdict(c, cases, expected, ProbeResult(c.id, "done", results=results), {})


def test_check_result_carries_mistake_and_label_into_the_json():
    import mujoco

    def no_armature(m, d, qacc):   # mj_rne(flg_acc=1): armature excluded
        mujoco.mj_forward(m, d)
        d.qacc[:] = qacc
        out = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 1, out)
        return out

    r = _verdict("inverse_dynamics", no_armature)
    assert not r.passed and r.mistake == "armature_forgotten"
    assert r.mistake_label == "armature forgotten" and r.note is None
    row = json.loads(json.dumps(r.__dict__))
    assert {"mistake", "mistake_label", "note"} <= set(row)


def test_accepted_variant_passes_with_a_note_and_no_mistake():
    import mujoco

    def textbook(m, d):
        s = mujoco.MjData(m)
        s.qpos[:] = d.qpos
        mujoco.mj_forward(m, s)
        return s.qfrc_bias[:7].copy()

    r = _verdict("gc_torque", textbook)
    assert r.passed and r.mistake is None and r.mistake_label is None
    assert r.note and "g(q)" in r.note


def test_unmatched_failure_has_no_mistake():
    r = _verdict("pd_torque", lambda q, qd, q_des, kp, kd: kp * (q_des - q) - kd * qd + 1.0)
    assert not r.passed and r.mistake is None and r.mistake_label is None
