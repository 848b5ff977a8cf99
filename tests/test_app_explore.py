"""Live exploration in the app (no browser): a scenario, a click far outside what is known,
cycles drawn as they come, pause and resume, refused goals, replay as a recording."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app_helpers import quiet_app


def test_explore_run_checks_goals_and_pauses():
    from app.explore import ExploreRun
    from pipeline.errors import InputError
    run = ExploreRun("hidden_goal", 0, perception="truth")
    x0, x1, y0, y1 = run.extent
    with pytest.raises(InputError, match="outside the simulated world"):
        run.check_goal((x1 + 5.0, y0))
    with pytest.raises(InputError, match="finite"):
        run.check_goal((np.nan, 0.0))
    assert run.cycle() is None and not run.running            # no goal yet: nothing runs
    assert "click a goal" in run.summary_md()
    with pytest.raises(InputError):
        ExploreRun("no_such_world")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    a = quiet_app(tmp_path_factory.mktemp("rec") / "field3", n_frames=3)
    yield a
    a.stop()


def wait_for(pred, timeout=120.0, what="condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_scenario_goal_click_cycles_pause_resume_replay(app, tmp_path):
    app.open_scenario("hidden_goal", 0, perception="truth")
    assert app.worker.wait_idle(60)
    assert app.mode == "explore" and app.view is None
    run = app.explore_run
    x0, x1, y0, y1 = run.extent
    assert "/bounds/outline" in app.scene._sent
    # the rover stands at the world's start before any goal (a user sees where it will start from)
    body = app.server.scene.get_handle_by_name("/robot/body")
    assert body is not None
    np.testing.assert_allclose(np.asarray(body.position)[:2], run.world.start_pose[:2], atol=1e-6)
    # the timeline is the recording's: disabled while exploring, its keys do nothing
    assert app.panel.frame.disabled and not app.panel.buttons.visible
    app.panel._toggle()
    app.panel._step(1)
    assert not app.timeline.playing

    app.notes.clear()
    assert not app.explore_goal((x1 + 3.0, 0.0))                 # outside the world: refused, said why
    assert app.notes and "outside" in app.notes[-1][1]
    # a first goal is checked with the radius the new run will have: raised to 0.6 m after the world was
    # loaded, a goal 0.4 m from the edge was accepted and then failed in the worker
    assert app.edit_param("planning", "robot_radius_m", 0.6)
    assert not app.explore_goal((0.5 * (x0 + x1), y0 + 0.4))
    assert "cannot stand there" in app.notes[-1][1] and run.explorer is None
    assert app.edit_param("planning", "robot_radius_m", 0.25)

    goal = run.world.goal_xy                                       # far outside what is known at the start
    assert app.explore_goal(goal)
    wait_for(lambda: run.state is not None and run.state.cycle >= 2 and app.view is not None, what="two cycles")
    v = app.view
    assert v.emap is not None and v.analysis is not None and v.analysis.decomposition is not None
    assert v.goal == pytest.approx(tuple(goal))
    assert v.plan is not None and v.plan.status in ("reached", "auxiliary", "no_path")
    assert "/chessboard/free_good" in app.scene._sent or "/chessboard/free_poor" in app.scene._sent
    assert app.scene.last_stats["tiles_total"] > 0

    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    c = run.state.cycle
    time.sleep(0.5)
    assert app.worker.wait_idle(60) and run.state.cycle == c      # paused: no cycle runs
    assert "paused" in run.summary_md()
    app.explore_pause(False)
    wait_for(lambda: run.state.cycle > c, what="a cycle after resuming")
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    assert not app.worker.errors, app.worker.errors

    n = len(run.explorer.captures)
    app.runs_dir = tmp_path
    app.replay_explore()                                          # the captured frames, opened as a recording
    assert app.worker.wait_idle(120)
    assert app.mode == "recording" and app.session.n_frames == n
    assert not app.panel.frame.disabled and app.panel.buttons.visible
    saved = list(tmp_path.glob("hidden_goal-seed0-*/summary.json"))       # one folder per saved run
    assert len(saved) == 1
    assert not app.worker.errors, app.worker.errors


def running(app, cycles: int):
    """The hidden_goal world's run (ground-truth perception) toward its goal, after ``cycles`` cycles."""
    app.open_scenario("hidden_goal", 0, perception="truth")
    assert app.worker.wait_idle(60)
    run = app.explore_run
    assert app.explore_goal(run.world.goal_xy)
    wait_for(lambda: run.state is not None and run.state.cycle >= cycles, what=f"{cycles} cycle(s)")
    return run


def paused_after(app, cycles: int):
    """:func:`running`, then paused with no job left."""
    run = running(app, cycles)
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    return run


def resume_for_a_cycle(app, run):
    """Resume ``run`` until it has a state, pause it again; no worker error on the way."""
    app.explore_pause(False)
    wait_for(lambda: run.state is not None, what="a cycle after resuming")
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    assert not app.worker.errors, app.worker.errors


def test_before_any_run_the_world_goal_button_starts_the_first_run_and_says_so(app):
    from types import SimpleNamespace
    app.open_scenario("hidden_goal", 0, perception="truth")
    assert app.worker.wait_idle(60)
    run = app.explore_run
    assert run.explorer is None
    # enabled, and labelled for what it does now: there is no run to start over yet
    assert not app.panel.ex_start.disabled
    assert app.panel.ex_start.label == "Start with the world's goal"
    assert "*Start with the world's goal*" in run.summary_md()
    # an export before the first run says how to get something to export (it said only "nothing yet")
    from pipeline.errors import InputError
    with pytest.raises(InputError, match=r"export: elevation: nothing to export yet: click a goal in the world"):
        app.export_bytes("elevation")
    app.panel._on_ex_start(SimpleNamespace(client=None))
    wait_for(lambda: run.state is not None, what="the first run's first cycle")
    assert run.explorer.goal == pytest.approx(tuple(run.world.goal_xy)) and run.explorer.legs == []
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    assert app.panel.ex_start.label == "Start over with the world's goal" and not app.panel.ex_start.disabled
    assert not app.worker.errors, app.worker.errors


def test_a_new_goal_mid_run_keeps_the_map_and_start_over_does_not(app):
    run = running(app, 3)
    ex = run.explorer
    n0 = len(ex.captures)
    x, y = run.state.pose[:2]
    new_goal = (x + 0.8, y)                       # a goal near where the rover is
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    # a click and, before the worker gets to it, a resume (its job takes the same worker slot):
    # the new goal must not be lost
    assert app.explore_goal(new_goal)
    app.explore_pause(False)
    wait_for(lambda: ex.legs and run.state.cycle >= ex.legs[0]["cycles"] + 2, what="cycles toward the new goal")
    assert run.explorer is ex and len(ex.captures) > n0            # same run, same map, more frames
    assert ex.goal == pytest.approx(new_goal) and app.view.goal == pytest.approx(new_goal)
    leg = ex.legs[0]
    assert leg["status"] == "retargeted" and leg["goal"] == pytest.approx(list(run.world.goal_xy))
    assert "leg 2" in run.summary_md()
    wait_for(lambda: run.finished, what="the near goal reached")
    assert ex.status == "reached", ex.reason
    # after arriving, another click sends it on again (the run had ended)
    assert app.explore_goal((x, y))
    wait_for(lambda: len(ex.legs) == 2 and run.state.cycle > ex.legs[1]["cycles"] + ex.legs[0]["cycles"],
             what="a cycle toward the third goal")
    assert ex.legs[1]["status"] == "reached"
    # start over: a new run from the world's start pose
    assert app.explore_goal(run.world.goal_xy, restart=True)
    wait_for(lambda: run.explorer is not ex and run.state is not None, what="a new run's first cycle")
    assert run.explorer.legs == [] and run.state.cycle <= 2
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    assert not app.worker.errors, app.worker.errors


def test_a_goal_clicked_on_a_paused_run_is_applied_and_the_run_stays_paused(app):
    run = paused_after(app, 2)
    ex, c = run.explorer, run.state.cycle
    x, y = run.state.pose[:2]
    new_goal = (x + 1.0, y)
    # a click, then P pressed again before the worker applied the click: the goal is applied, the pause holds
    assert app.explore_goal(new_goal)
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    time.sleep(1.0)
    assert app.worker.wait_idle(60)
    assert run.paused and run.state.cycle == c                     # no cycle ran
    assert run.explorer is ex and ex.goal == pytest.approx(new_goal) and run.goal == pytest.approx(new_goal)
    assert app.view.goal == pytest.approx(new_goal)
    assert "paused" in run.summary_md() and "new goal" in run.summary_md()
    assert "paused" in app.panel.status.content and "new goal" in app.panel.status.content
    assert app.panel.ex_pause.label == "Resume" and not app.panel.ex_pause.disabled
    # a click alone on the paused run does not resume it either
    assert app.explore_goal((x + 0.8, y))
    assert app.worker.wait_idle(120)
    time.sleep(0.5)
    assert app.worker.wait_idle(60) and run.paused and run.state.cycle == c
    assert ex.goal == pytest.approx((x + 0.8, y))
    # Resume plans for the new goal from where the rover stands
    app.explore_pause(False)
    wait_for(lambda: run.state.cycle > c, what="a cycle after resuming")
    assert ex.legs and run.state.plan is not None and tuple(run.state.plan.goal) == pytest.approx((x + 0.8, y))
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    # Start over on the paused run: a new run, waiting before its first cycle
    assert app.explore_goal(run.world.goal_xy, restart=True)
    assert app.worker.wait_idle(120)
    time.sleep(0.5)
    assert app.worker.wait_idle(60)
    assert run.explorer is not ex and run.state is None and run.paused
    assert "paused" in run.summary_md() and "before the first cycle" in run.summary_md()
    resume_for_a_cycle(app, run)


def test_a_pause_pressed_before_the_first_goal_is_applied_holds(app):
    app.open_scenario("hidden_goal", 0, perception="truth")
    assert app.worker.wait_idle(60)
    run = app.explore_run
    assert app.explore_goal(run.world.goal_xy)
    app.explore_pause(True)                 # the worker is still building the run's explorer
    assert app.worker.wait_idle(120)
    time.sleep(0.5)
    assert app.worker.wait_idle(60)
    assert run.explorer is not None and run.paused and run.state is None      # built, and no cycle ran
    assert "paused" in run.summary_md()
    assert app.panel.ex_pause.label == "Resume" and not app.panel.ex_pause.disabled
    resume_for_a_cycle(app, run)


def test_parameters_the_explore_camera_cannot_match_with_are_refused_and_the_edit_undone(app):
    from pipeline.errors import InputError
    app.open_scenario("hidden_goal", 0, perception="truth")   # (the explore camera binds in explore mode only)
    assert app.worker.wait_idle(60) and app.mode == "explore"
    before = app.tuning.params
    assert before.stereo.num_disparities == 128
    app.notes.clear()
    # 0.2 x 640 = 128 px wide images: the 128 px search range does not fit them (every cycle would fail)
    assert app.edit_param("explore", "camera_scale", 0.2) is False
    assert app.tuning.params == before
    assert app.notes and app.notes[-1][0] == "Parameter refused"
    assert "stereo.num_disparities" in app.notes[-1][1] and "explore.camera_scale = 0.2" in app.notes[-1][1]
    with pytest.raises(InputError, match=r"^small_cam.toml: stereo.num_disparities: .*explore camera") as ei:
        app.load_params_bytes("small_cam.toml", b"[explore]\ncamera_scale = 0.2\n")
    assert str(ei.value).count("\n") == 0
    assert app.tuning.params == before
    try:
        assert app.edit_param("explore", "camera_scale", 0.5) is True          # 320 px: fits
        assert app.edit_param("stereo", "num_disparities", 336) is False       # does not fit 320 px
        assert app.tuning.params.stereo.num_disparities == 128
        assert "explore camera" in app.notes[-1][1]
    finally:
        app.tuning.replace(before)
    assert app.worker.wait_idle(60)


def test_a_cycle_that_raises_ends_the_run_with_status_error_and_start_over_works(app):
    from pipeline.params import Params
    before = app.tuning.params
    n_err = len(app.worker.errors)
    bad = Params().set("explore", "camera_scale", 0.2)
    try:
        # opening a world with parameters its camera cannot match with is refused ...
        app.tuning.replace(bad)
        app.notes.clear()
        app.open_scenario("kerb", 0, perception="stereo")
        assert app.worker.wait_idle(60)
        assert app.notes and app.notes[-1][0] == "Cannot open the scenario" and "explore camera" in app.notes[-1][1]
        # ... but parameters that got past the app's checks (set directly): every stereo cycle raises
        app.tuning.replace(before)
        app.open_scenario("hidden_goal", 0, perception="stereo")
        assert app.worker.wait_idle(60)
        app.tuning.replace(bad)
        run = app.explore_run
        app.notes.clear()
        assert app.explore_goal(run.world.goal_xy)
        wait_for(lambda: run.finished, what="the run to end")
        assert app.worker.wait_idle(60)
        ex = run.explorer
        assert ex.status == "error" and not run.running and run.state is None
        assert "stereo.num_disparities" in ex.reason and "\n" not in ex.reason
        assert len(app.notes) == 1 and "stereo.num_disparities" in app.notes[0][1]      # one notification
        assert len(app.worker.errors) == n_err + 1
        md = app.panel.ex_md.content
        assert "**error**" in md and ex.reason in md and "starting" not in md
        assert app.panel.ex_pause.disabled and app.panel.ex_pause.label == "Pause"
        app.explore_pause(False)                  # Resume (P) does nothing more: nothing to resume
        assert app.worker.wait_idle(60)
        assert ex.status == "error" and len(app.notes) == 1 and len(app.worker.errors) == n_err + 1
        # Start over with parameters that fit: a new run that cycles
        app.tuning.replace(Params().set("explore", "camera_scale", 0.5))
        assert app.explore_goal(run.world.goal_xy, restart=True)
        wait_for(lambda: run.state is not None, what="the new run's first cycle")
        app.explore_pause(True)
        assert app.worker.wait_idle(120)
        assert run.explorer is not ex and run.explorer.status == "running" and not run.finished
        assert "**paused**" in app.panel.ex_md.content and not app.panel.ex_pause.disabled
        assert len(app.worker.errors) == n_err + 1
    finally:
        app.tuning.replace(before)
        del app.worker.errors[n_err:]           # (the app is shared by this module's tests)


def test_any_exception_in_a_cycle_ends_the_run_with_its_message(app):
    run = paused_after(app, 1)
    ex, c = run.explorer, run.state.cycle
    n_err = len(app.worker.errors)

    def broken_capture(*args, **kwargs):     # (a look-around scan calls it with analyse=False)
        raise RuntimeError("renderer\nlost")
    ex._capture = broken_capture
    app.notes.clear()
    app.explore_pause(False)
    wait_for(lambda: run.finished, what="the run to end")
    assert app.worker.wait_idle(60)
    assert ex.status == "error" and ex.reason == f"cycle {c + 1} failed: RuntimeError: renderer lost"
    assert run.state.cycle == c and not run.running                        # the last good state stays shown
    assert len(app.notes) == 1 and len(app.worker.errors) == n_err + 1
    assert "**error**" in app.panel.ex_md.content and ex.reason in app.panel.ex_md.content
    assert app.panel.ex_pause.disabled
    assert ex.summary()["status"] == "budget" and ex.summary()["ended_by"] == "error"   # (the contract's statuses)
    # a new goal runs the rover on from where it stands (the failing capture is still there: it fails again)
    assert app.explore_goal(run.world.goal_xy)
    wait_for(lambda: run.finished, what="the retargeted run to end")
    assert app.worker.wait_idle(60)
    assert ex.legs[-1]["status"] == "error" and ex.status == "error" and len(app.notes) == 2
    del ex._capture
    assert app.explore_goal(run.world.goal_xy, restart=True)       # Start over
    wait_for(lambda: run.explorer is not ex and run.state is not None, what="the new run's first cycle")
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    assert run.explorer.status == "running" and len(app.worker.errors) == n_err + 2
    del app.worker.errors[n_err:]               # (the app is shared by this module's tests)


def test_after_arriving_the_plan_that_led_there_is_shown_and_exported(app):
    import json
    from pipeline.errors import InputError
    app.open_scenario("hidden_goal", 0, perception="truth")
    assert app.worker.wait_idle(60)
    run = app.explore_run
    x0, y0, _ = run.world.start_pose
    goal = (x0 + 1.0, y0)
    assert app.explore_goal(goal)
    wait_for(lambda: run.finished, what="the near goal reached")
    assert app.worker.wait_idle(60)
    assert run.explorer.status == "reached" and run.state.plan is None        # the arrival makes no plan
    assert app.view.plan is not None and app.view.plan.status == "reached"
    assert "path to the goal" in app.panel.plan_md.content
    doc = json.loads(dict(app.export_bytes("plan"))["plan.json"])
    assert doc["status"] == "reached" and doc["goal"][:2] == pytest.approx(list(goal))
    # the exported plan is the one followed, whole: its path starts at its start and is as long as it says
    # (the route followed was paired with the newest plan's start and reason: a start 2.9 m from path[0])
    path = np.asarray(doc["path"])
    assert path[0] == pytest.approx(doc["start"]) and np.hypot(*np.diff(path[:, :2], axis=0).T).sum() == \
        pytest.approx(doc["length_m"], abs=1e-6)
    assert f"{doc['length_m']:.2f} m" in doc["reason"]
    # a new goal on the paused run: no plan for it yet, and the export says so (not the old goal's plan)
    app.explore_pause(True)
    assert app.explore_goal((x0, y0 + 0.5))
    assert app.worker.wait_idle(60)
    with pytest.raises(InputError, match=r"no plan yet.*Resume"):
        app.export_bytes("plan")
    app.explore_pause(False)
    wait_for(lambda: not run.goal_unplanned, what="a cycle toward the new goal")
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    doc = json.loads(dict(app.export_bytes("plan"))["plan.json"])
    assert doc["goal"][:2] == pytest.approx([x0, y0 + 0.5])
    assert not app.worker.errors, app.worker.errors


def test_the_status_line_and_the_panel_say_where_the_run_is(app):
    from pipeline.params import Params
    app.open_scenario("hidden_goal", 0, perception="truth")
    assert app.worker.wait_idle(60)
    run = app.explore_run
    x0, y0, _ = run.world.start_pose
    assert app.explore_goal((x0 + 1.0, y0))
    wait_for(lambda: run.state is not None, what="a cycle")
    app.explore_pause(True)
    assert app.worker.wait_idle(120)
    assert "paused" in app.panel.status.content and "**paused**" in app.panel.ex_md.content
    app.explore_pause(False)                    # at once, not only after the next cycle
    assert "paused" not in app.panel.status.content and "running" in app.panel.status.content
    wait_for(lambda: run.finished, what="the near goal reached")
    assert app.worker.wait_idle(60)
    assert run.explorer.status == "reached"
    assert "reached" in app.panel.status.content and "**reached**" in app.panel.ex_md.content
    assert run.explorer.reason in app.panel.ex_md.content and app.panel.ex_pause.disabled
    # P after arriving: the next goal waits for Resume, and the panel says so
    app.explore_pause(True)
    assert "**reached**" in app.panel.ex_md.content and "a new goal waits" in app.panel.ex_md.content
    assert app.panel.ex_pause.label == "Resume" and not app.panel.ex_pause.disabled
    c = run.state.cycle
    assert app.explore_goal((x0, y0 + 0.5))
    assert app.worker.wait_idle(60)
    assert run.paused and run.state.cycle == c and "paused" in app.panel.status.content
    app.explore_pause(False)
    # a budget used up: Start over with a two-cycle budget
    before = app.tuning.params
    app.tuning.replace(Params().set("explore", "max_cycles", 2))
    try:
        ex = run.explorer
        assert app.explore_goal(run.world.goal_xy, restart=True)
        wait_for(lambda: run.explorer is not ex and run.finished, what="the budget used up")
        assert app.worker.wait_idle(60)
    finally:
        app.tuning.replace(before)
    assert run.explorer.status == "budget"
    assert "budget" in app.panel.status.content and "**budget**" in app.panel.ex_md.content
    assert run.explorer.reason in app.panel.ex_md.content and app.panel.ex_pause.disabled
    assert not app.worker.errors, app.worker.errors


def test_in_recording_mode_the_explore_camera_does_not_limit_the_search_range(app, tmp_path):
    before = app.tuning.params
    try:
        app.load_recording(str(app.recording.root), block=True)
        assert app.worker.wait_idle(60) and app.mode == "recording"
        app.notes.clear()
        # a 320 px explore camera, and a range its images cannot take but the recording's 640 px ones can
        assert app.edit_param("explore", "camera_scale", 0.5) is True
        assert app.edit_param("stereo", "num_disparities", 336) is True
        assert app.worker.wait_idle(60)
        app.open_scenario("kerb", 0, perception="truth")          # the world's camera cannot: refused
        assert app.worker.wait_idle(60)
        assert app.mode == "recording" and app.notes[-1][0] == "Cannot open the scenario"
    finally:
        app.tuning.replace(before)
    assert app.worker.wait_idle(60)


def test_the_seed_box_takes_any_seed_the_command_line_does(app, monkeypatch):
    """The box stopped at 10**6 (the browser clamped 1500000 to 1000000 without a word), while
    `pipeline explore --seed` takes any whole number >= 0: a run above it could not be reproduced here."""
    from types import SimpleNamespace
    opened = []
    monkeypatch.setattr(app, "open_scenario", lambda scen, seed, perception, client=None: opened.append(seed))
    assert app.panel.ex_seed.max >= 2 ** 53 - 1
    app.panel.ex_seed.value = 98765432109
    app.panel._on_ex_open(SimpleNamespace(client=None))
    assert opened == [98765432109]
