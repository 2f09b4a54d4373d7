"""fab.job.prepare.prepare does what fab.workflow.prepare does (same jobs; the same refusals, or the
check/estimate message where the two copies had drifted). Delete this file with fab/workflow.py."""

from __future__ import annotations

import pytest
from test_job_prepare import AEROTECH, LEVELS, SIM, _design, _program, _refusals

from fab import workflow
from fab.errors import BadInput
from fab.job.prepare import PreparedJob, prepare


def _same(new: PreparedJob, old: workflow.PreparedJob) -> None:
    assert new.lines == old.lines and new.header == old.header and new.profile == old.profile
    assert new.toolpath == old.toolpath and new.beams == old.beams and new.designs == old.designs
    assert new.findings == old.findings and new.program_path == old.program_path
    assert new.estimated_time_s == old.estimated_time_s
    assert (new.estimate is None) == (old.estimate is None)
    if new.estimate is not None:
        assert new.estimate.to_dict() == old.estimate.to_dict()


@pytest.mark.parametrize("profile", [SIM, AEROTECH], ids=lambda p: p.name)
def test_same_jobs_as_workflow_prepare(tmp_path, profile):
    a, pa = _design(tmp_path, "a")
    _, pb = _design(tmp_path, "b", levels=tuple(-v for v in LEVELS))
    suffix = ".pgm" if profile.dialect.name == "aerobasic" else ".gcode"
    prog, _ = _program(tmp_path, a, profile, "a" + suffix)
    for inputs in ([pa], [pa, pb], [prog]):
        for kw in ({}, {"run_checks": False}, {"policy": "cancel"}):
            _same(prepare(inputs, profile, **kw), workflow.prepare(inputs, profile, **kw))
    out_new, out_old = tmp_path / "new" / f"p{suffix}", tmp_path / "old" / f"p{suffix}"
    new = prepare([pa], profile, program_out=out_new)
    old = workflow.prepare([pa], profile, program_out=out_old)
    assert new.program_path == out_new and old.program_path == out_old
    assert out_new.read_bytes() == out_old.read_bytes() and new.lines == old.lines


SAME = ("empty", "missing", "too many voxels")
# where the copies had drifted, check/estimate's message is kept: workflow.prepare loaded a directory,
# a non-YAML file and bytes that are no text as designs (the design loader's message), said "not a
# mix" in other words, and let the compiler refuse a bad policy (ignored it for a program). FIFOs and
# devices hung workflow.prepare (it read their first line): not tried on it here.
DRIFTED = ("directory", "mix", "not a program", "not text", "policy")


@pytest.mark.parametrize("case", SAME + DRIFTED)
def test_same_refusals_as_workflow_prepare(tmp_path, case):
    inputs, kw, message = _refusals(tmp_path)[case]
    with pytest.raises(BadInput, match=message) as new:
        prepare(inputs, SIM, **kw)
    with pytest.raises(BadInput) as old:
        workflow.prepare(inputs, SIM, **kw)
    if case in SAME:
        assert str(new.value) == str(old.value)
    else:
        assert str(new.value) != str(old.value)


def test_a_bad_policy_for_a_program_is_refused_not_ignored(tmp_path):
    d, _ = _design(tmp_path)
    prog, _ = _program(tmp_path, d)
    workflow.prepare([prog], SIM, policy="fast")  # ignored it
    with pytest.raises(BadInput, match="--policy: must be one of"):
        prepare([prog], SIM, policy="fast")
