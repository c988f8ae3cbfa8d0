"""A new stage is one declaration: registered, it runs in ``process``, shows in the staleness
report and in the application's Pipeline menu and status bar."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import main
from pipeline.core.atomic import atomic_write_text
from pipeline.data.results import file_fingerprint
from pipeline.stages import (
    STAGES,
    Freshness,
    Outcome,
    Stage,
    StageContext,
    StageReport,
    require_result,
)


def _toy_inputs(capture) -> dict[str, str]:
    return {"fit": file_fingerprint(STAGES["fit"].result_path(capture.session.root))}


def _count_frames(context: StageContext, progress) -> StageReport:
    """Counts the fitted frames with both hands, into ``results/toy.json``."""
    with np.load(require_result(context, "fit")) as fit:
        both = int(np.isfinite(fit["joints"]).all(axis=(1, 2, 3)).sum())
    progress(1.0, "counted")
    target = STAGES["toy"].result_path(context.root)
    atomic_write_text(target, json.dumps({"frames_with_both_hands": both}))
    return StageReport(Outcome.RAN, (f"{both} frames with both hands",))


TOY = Stage(
    "toy",
    "toy.json",
    _toy_inputs,
    _count_frames,
    lambda _capture: {"threshold": 1},
    needs="fit",
    menu="Count Frames",
    summary="frames in which both hands were fitted",
)


@pytest.fixture
def toy_stage():
    STAGES.register(TOY)
    yield TOY
    STAGES.unregister(TOY.name)


def test_a_registered_stage_runs_in_process_and_shows_in_the_report(
    toy_stage, processed_copy, capsys
):
    session = str(processed_copy)
    assert main.main(["process", session, "--status"]) == 0
    assert "toy: missing" in capsys.readouterr().out.splitlines()

    assert main.main(["process", session, "--stages", "toy"]) == 0
    err = capsys.readouterr().err
    assert "process: toy: ran" in err and "frames with both hands" in err
    counted = json.loads(TOY.result_path(processed_copy).read_text())
    assert counted["frames_with_both_hands"] > 0

    assert main.main(["process", session, "--stages", "toy"]) == 0
    assert "process: toy: up to date" in capsys.readouterr().err
    assert main.main(["process", session, "--status"]) == 0
    report = capsys.readouterr().out.splitlines()
    assert "toy: fresh" in report and "ik: fresh" in report

    fit = STAGES["fit"].result_path(processed_copy)
    os.utime(fit, ns=(fit.stat().st_atime_ns, fit.stat().st_mtime_ns + 10**9))
    assert main.main(["process", session, "--status"]) == 0
    assert "toy: stale" in capsys.readouterr().out.splitlines()


def test_an_unregistered_stage_is_refused_in_one_line(processed_copy, capsys):
    assert main.main(["process", str(processed_copy), "--stages", "toy"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "unknown stage toy" in lines[0] and "ik" in lines[0]


def test_a_stage_needing_a_missing_result_is_refused(toy_stage, processed_copy, capsys):
    STAGES["fit"].result_path(processed_copy).unlink()
    assert main.main(["process", str(processed_copy), "--stages", "toy"]) == 2
    assert "fit.npz: missing: run the fit stage first" in capsys.readouterr().err


def test_a_registered_stage_is_in_the_pipeline_menu_and_the_status_bar(
    toy_stage, window_on, processed_copy
):
    window = window_on(processed_copy)
    pipeline_menu = next(
        action.menu() for action in window.menuBar().actions() if action.text() == "&Pipeline"
    )
    assert "&Count Frames" in [action.text() for action in pipeline_menu.actions()]
    assert window.data.statuses()["toy"] == Freshness.MISSING
    assert "toy –" in window.stage_label.text()


def test_the_registry_refuses_a_stage_twice_or_before_what_it_needs():
    with pytest.raises(ValueError, match="registered already"):
        STAGES.register(Stage("fit", "x.npz", _toy_inputs, _count_frames))
    with pytest.raises(ValueError, match="needs 'nothing'"):
        STAGES.register(Stage("later", "x.npz", _toy_inputs, _count_frames, needs="nothing"))
    assert STAGES.names == ("sync", "register", "triangulate", "filter", "fit", "ik")
