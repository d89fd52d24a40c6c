"""`shapesense commission --jig` end to end: a twin patch pressed onto the formers, through the running daemon."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from daemon_helpers import DaemonThread, shipped_base_copy
from shapesense.calibration.jig.formers import JIG_FILE, Jig
from shapesense.host.daemon import DaemonConfig
from shapesense.models.evaluate import OnnxModel
from shapesense.sim import dataset_gen
from shapesense.sim.devices.virtual_device import VirtualPatch
from shapesense.sim.physics.jig import JigTechnician, Placement, press_schedule
from shapesense.sim.physics.sensor_array import random_array

INSTALLED_MM = 0.35  # the installed model's error on the twin's truth, at most (calibration/JIG.md)
INSTALLED_OVER_TARED = 0.85  # ... and against the base tared with the session's flat press
SEVERITY = 1.2  # the never-seen random patch's
TRUTH_SAMPLES = 600  # twin samples of every family it is judged on


@pytest.mark.slow
def test_jig_commissioning_through_the_daemon_rejects_mistakes_and_installs_an_accurate_model(tmp_path, capsys):
    from shapesense.main import main

    doc = json.loads(JIG_FILE.read_text())
    doc.update(hold_s=1.2, move_s=0.6, presses=2)  # the shipped jig's formers at a test's pace, two rounds
    (tmp_path / "jig.json").write_text(json.dumps(doc))
    jig = Jig.load(tmp_path / "jig.json")
    rng = np.random.default_rng(3)
    schedule = press_schedule(jig, 2, rng)  # round by round, each starting flat, as the guide asks
    schedule.insert(1, (jig.former(2), Placement.draw(rng, jig.tolerance, upside_down=True)))  # then the right way
    schedule.insert(5, (jig.former(5), Placement(conformity=0.3)))  # laid on, not pressed; then pressed
    technician = JigTechnician(schedule, jig.hold_s, jig.move_s, start_s=1.5)
    array = random_array(7, SEVERITY)  # a patch the project never tuned to
    base, sock, registry = shipped_base_copy(tmp_path / "base"), tmp_path / "s.sock", tmp_path / "registry"
    with (
        VirtualPatch(tmp_path / "tty", array=array, seed=4, patch_id="JIG7", motion=technician),
        DaemonThread(DaemonConfig(str(tmp_path / "tty"), sock, base, registry, tmp_path)) as daemon,
    ):
        args = ["commission", "--jig", str(tmp_path / "jig.json"), "--session", str(tmp_path / "session")]
        code = main([*args, "--socket", str(sock), "--base", str(base), "--registry", str(registry)])
        installed_id = json.loads((registry / "JIG7" / "card.json").read_text())["model_id"] if code == 0 else None
        deadline = time.monotonic() + 10
        while daemon.channel.registry.model.model_id != installed_id and time.monotonic() < deadline:
            time.sleep(0.1)
        served_id = daemon.channel.registry.model.model_id  # the running daemon switched to the installed model
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "place the patch on former 12" in err and "hold 1.2 s" in err  # the guidance
    report = json.loads((tmp_path / "session" / "report" / "report.json").read_text())
    reasons = [r["reason"] for r in report["rejected"]]
    assert len(reasons) == 2 and reasons[0].startswith("upside down?") and reasons[1].startswith("not pressed")
    assert report["verdict"] == "PASS" and report["presses"] == 2 * len(jig.formers) and report["flow"] == "jig"
    assert served_id == installed_id == report["model_id"]
    page = (tmp_path / "session" / "report" / "report.html").read_text()
    assert "verdict PASS" in page and "upside down?" in page and "edge +long R80" in page
    kinds = report["after_by_kind"]  # the bends and the edges each have their figure, said where it holds
    assert set(kinds) == {"bends", "edges"} and report["bends_range"].startswith("bends of R 80–140 mm")
    assert f"{kinds['bends']:.2f} mm on bends of R 80–140 mm" in " ".join(out.split())  # the verdict line
    assert f"{kinds['bends']:.3f} mm on bends of R 80–140 mm" in page
    installed = OnnxModel(registry / "JIG7")  # what the daemon now runs, with the session's flat press as tare
    data = dataset_gen.generate(array, TRUTH_SAMPLES, seed=77)  # every family, with the twin's truth
    after = np.linalg.norm(installed.predict(data.strain_counts) - data.points_mm, axis=-1).mean()
    tared = OnnxModel(base).predict(data.strain_counts, installed.model.card_tare)
    before = np.linalg.norm(tared - data.points_mm, axis=-1).mean()
    assert after < INSTALLED_OVER_TARED * before and after < INSTALLED_MM, (after, before)
