"""Commissioning on the twin: rendered video + the virtual patch's live strain stream -> labelled dataset
-> adapted model -> report -> installed, and a running daemon switches to it."""

from __future__ import annotations

import atexit
import dataclasses
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_helpers import DaemonThread, LineClient, shipped_base_copy, train_tiny_model
from shapesense.calibration import commission
from shapesense.calibration import ground_truth as gt
from shapesense.calibration.camera_sources import CameraFrame, side_by_side_video
from shapesense.calibration.collect import Session, collect
from shapesense.calibration.sample_rules import BLUR_SPEED_MM_S
from shapesense.calibration.strain_recorder import StrainRecorder
from shapesense.host.daemon import DaemonConfig
from shapesense.models.adapt import AdaptConfig, adapt_and_save
from shapesense.models.dataset import Dataset
from shapesense.sim.devices.virtual_device import VirtualPatch
from shapesense.sim.physics.sensor_array import builtin_array

SYNC_MEDIAN_S, SYNC_MAX_S = 0.002, 0.01  # the clock sync's error on the twin, median and worst (calibration/README.md)
LABEL_MAX_MM = 0.3  # a rendered video's labels against the twin's truth, per point
LABEL_ADAPT_RATIO = 0.1  # adapting on stereo labels against exact ones: this much worse at most (+ the labels' noise)

pytestmark = pytest.mark.slow  # trains models, renders or drives a browser: not in make test-fast

SEED = 7
SECONDS = 3.0
REST_S = 0.6  # held flat first, as the technician is told to (the rest capture)
LEAD_S = 4.0  # a live patch plays the recording's motion this much later: the tool is up before its rest frames
ANY_SPEED = BLUR_SPEED_MM_S  # the rendered motion never holds still: every unblurred frame is labelled


class RenderedVideo:
    """The session video, rendered by a background process into its own folder (removed at exit)."""

    def __init__(self):
        self.folder = Path(tempfile.mkdtemp(prefix="shapesense-video-"))
        atexit.register(shutil.rmtree, self.folder, True)
        code = (
            "import sys; from pathlib import Path; from shapesense.sim.render import stereo_capture; "
            f"stereo_capture.write_video(Path(sys.argv[1]), {SECONDS}, fps=30, motion_seed={SEED + 2}, rest_s={REST_S})"
        )
        self.process = subprocess.Popen(
            [sys.executable, "-c", code, str(self.folder / "session")], stderr=subprocess.PIPE, text=True
        )
        atexit.register(self.process.kill)

    def truth_path(self) -> Path:
        """Waits for the rendering; the truth file (its records and the video's name)."""
        _, err = self.process.communicate(timeout=900)
        assert self.process.returncode == 0, err
        return self.folder / "session.json"


def start_video() -> RenderedVideo:
    """Starts rendering the session video (tests/conftest.py calls this at collection)."""
    return RenderedVideo()


@pytest.fixture(scope="module")
def recording(tmp_path_factory, request):
    """A rendered session video and the virtual patch's strain stream over the same motion."""
    from conftest import VIDEO_KEY

    root = tmp_path_factory.mktemp("commission")
    video = request.config.stash.get(VIDEO_KEY, None) or start_video()
    truth_path = video.truth_path()
    for produced in video.folder.iterdir():
        shutil.copy(produced, root / produced.name)
    truth = json.loads((root / truth_path.name).read_text())
    patch = VirtualPatch(
        root / "tty", array=builtin_array("c"), seed=SEED, patch_id="NEWC", history=10000, rest_s=REST_S
    )
    patch.start()
    recorder = StrainRecorder(str(root / "tty")).start()
    time.sleep(max(0.0, SECONDS + 0.3 - (time.monotonic() - patch._t0)))
    log = recorder.stop()
    patch.stop()
    return {"root": root, "truth": truth, "video": root / truth["video"], "log": log, "t0": patch._t0, "patch": patch}


@pytest.fixture(scope="module")
def collected(recording):
    """The recording collected once (corner detection on every used frame is most of the time)."""
    rig = gt.RigGeometry.from_json(recording["truth"]["rig"])
    folder = recording["root"] / "session-shared"
    frames = side_by_side_video(recording["video"], recording["t0"])
    collect(frames, recording["log"], rig, Session.open(folder), max_speed_mm_s=ANY_SPEED)
    return folder


def _copy_of(collected, tmp_path) -> Session:
    """A test's own copy of the collected session folder."""
    shutil.copytree(collected, tmp_path / "session")
    return Session.open(tmp_path / "session")


def test_clock_sync_maps_firmware_time_to_host_time_within_a_millisecond(recording):
    log, t0 = recording["log"], recording["t0"]
    errors = np.abs(log.times_s - (t0 + log.mcu_s))  # the virtual patch's MCU clock is monotonic() - t0
    assert len(errors) > 150 and errors.max() < SYNC_MAX_S
    assert np.median(errors) < SYNC_MEDIAN_S
    arrival_lag = np.median(log.arrival_s - (t0 + log.mcu_s))
    assert errors.max() < SYNC_MAX_S and arrival_lag > 0  # arrival times lag; the sync removes the lag
    assert log.patch_id == "NEWC" and log.sync_uncertainty_s < 0.005


def test_collected_labels_match_the_twins_truth(recording, collected):
    session = Session.open(collected)
    data = session.dataset()
    assert len(data) >= 20  # every second of 90 frames; the rest (strain gaps under load) rejected and counted
    truth = {round(r["time_s"] + recording["t0"], 6): np.array(r["points_mm"]) for r in recording["truth"]["records"]}
    errors = [np.abs(p - truth[round(t, 6)]).max() for p, t in zip(data.points_mm, data.timestamps_s, strict=True)]
    assert max(errors) < LABEL_MAX_MM
    assert data.array_id == "NEWC" and sum(session.rejected.values()) + len(data) == 45
    assert session.rotation is not None and session.rest_counts is not None  # the rest capture, saved
    noise = builtin_array("c").noise_counts  # the strain stream's noise, measured for the daemon's gauge health
    assert session.noise_counts is not None and all(0.5 * noise < n < 3 * noise for n in session.noise_counts)


def test_adapt_verify_install_and_the_daemon_switches(recording, collected, tmp_path):
    base = train_tiny_model(tmp_path / "base")
    data = _copy_of(collected, tmp_path).dataset()
    stereo_report = commission.adapt_session(data, base, tmp_path / "adapted")
    exact = Dataset(
        data.strain_counts,
        np.array(
            [
                np.array(r["points_mm"])
                for t in data.timestamps_s
                for r in recording["truth"]["records"]
                if abs(r["time_s"] + recording["t0"] - t) < 1e-6
            ],
            np.float32,
        ),
        data.timestamps_s,
        data.array_id,
    )
    exact_report = adapt_and_save(base, exact, tmp_path / "exact", AdaptConfig(data_ratio=1.0))
    a, b = stereo_report["after"]["mean_distance_mm"], exact_report["after"]["mean_distance_mm"]
    # stereo labels adapt as well as exact ones: within 10 %, plus the labels' own noise (held-out samples of this
    # short recording neighbour adapted ones, so an exact-label fit is near perfect and the gap is the label noise)
    assert abs(a - b) <= LABEL_ADAPT_RATIO * b + 0.03
    report = commission.verify(tmp_path / "adapted", tmp_path / "report")
    assert report["verdict"] == "PASS", report["verdict_reasons"]
    assert (tmp_path / "report" / "errors.png").stat().st_size > 1000
    registry = tmp_path / "registry"
    with (
        VirtualPatch(tmp_path / "tty", patch_id="NEWC"),
        DaemonThread(DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, registry, tmp_path)),
    ):
        client = LineClient(tmp_path / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        client.until(lambda m: m["class"] == "SHAPE")
        commission.install(tmp_path / "adapted", registry, "NEWC", report)
        event = client.until(lambda m: m["class"] == "MODEL" and m["event"] == "loaded", timeout=5)
        assert event["model_id"] == report["model_id"]
    failing = dict(report, verdict="FAIL")
    with pytest.raises(ValueError, match="not installed"):
        commission.install(tmp_path / "adapted", registry, "NEWC", failing)


def test_a_stuck_gauge_fails_the_verdict_and_names_the_gauge(collected, tmp_path):
    base = train_tiny_model(tmp_path / "base")
    data = _copy_of(collected, tmp_path).dataset()
    counts = data.strain_counts.copy()
    noise = np.random.default_rng(0).integers(-150, 150, len(counts))
    counts[:, 2] = counts[0, 2] + noise  # gauge 2 (0..5, as everywhere) stuck: its noise only
    stuck = Dataset(counts, data.points_mm, data.timestamps_s, data.array_id)
    commission.adapt_session(stuck, base, tmp_path / "adapted")
    report = commission.verify(tmp_path / "adapted", tmp_path / "report", stuck, base, min_cell_samples=0)
    assert report["verdict"] == "FAIL"
    assert [r for r in report["verdict_reasons"] if r.startswith("gauge")][0].startswith("gauge 2 barely moved")
    page = (tmp_path / "report" / "report.html").read_text()
    assert "gauge 2 barely moved" in page and "<td>2</td>" in page  # the report's gauge table: the same number


def test_the_report_names_the_cells_beyond_the_patchs_range_and_does_not_ask_for_them(collected, tmp_path):
    base = train_tiny_model(tmp_path / "base")
    data = _copy_of(collected, tmp_path).dataset()
    data.metadata["beyond_range"] = ["twist L5"]  # as a session whose twists at L5 all read saturated
    commission.adapt_session(data, base, tmp_path / "adapted")
    report = commission.verify(tmp_path / "adapted", tmp_path / "report", data, base)
    assert report["beyond_range"] == ["twist L5"]
    asked = re.compile(r"twist L[\d,]*5")  # "twist L1,2,5": L5 still wanted
    assert not asked.search(report["coverage_missing"]) and not asked.search(" ".join(report["verdict_reasons"]))
    assert "too few samples of" in " ".join(report["verdict_reasons"])  # a 3 s session: the other cells are thin
    page = (tmp_path / "report" / "report.html").read_text()
    assert "Verified for every family and level but twist L5" in page and "class='n beyond'" in page


def test_commission_steps_from_the_command_line(recording, collected, tmp_path, capsys):
    from shapesense.main import main

    base = train_tiny_model(tmp_path / "base")
    _copy_of(collected, tmp_path)
    common = ["--session", str(tmp_path / "session"), "--base", str(base), "--registry", str(tmp_path / "registry")]
    assert main(["commission", "adapt", *common]) == 0
    assert "whole stretches" in capsys.readouterr().out  # held out as time blocks, never neighbouring frames
    assert main(["commission", "verify", *common]) == 1  # 3 s of motion cannot cover every family
    out = capsys.readouterr().out
    assert out.startswith("FAIL") and "too few samples of" in out and "collect more" in out
    report = json.loads((tmp_path / "session" / "report" / "report.json").read_text())
    page = (tmp_path / "session" / "report" / "report.html").read_text()  # what the technician opens
    assert "verdict FAIL" in page and report["model_id"] in page and "Why it failed, and what to do" in page
    assert report["after_over_range"]["per_level"] and "every level L1–L5 weighted alike" in page
    assert "cross-validation by time blocks" in report["reported"]["from"] and "error when not fitted on" in page
    assert "every level L1–L5 weighted alike" in report["reported"]["from"] and report["reported"]["per_level"]
    assert "collect more" in page and "<h2>Coverage</h2>" in page and "class='low'" in page  # thin families marked
    assert page.count("data:image/png;base64,") == 4  # errors, shapes, point errors, gauges: one file to send
    assert len(report["gauges"]) == 6 and all(g["range_counts"] > 0 for g in report["gauges"])
    assert all({"index", "before_mm", "after_mm", "comment"} <= set(t) for t in report["typical"])
    worse = [t for t in report["typical"] if t["after_mm"] > t["before_mm"]]
    assert all("worse after adapting" in t["comment"] for t in worse)
    # before: what the daemon served (the base's own tare), beside the base tared with the rest reading
    assert report["before"]["mean_distance_mm"] != report["before_tared"]["mean_distance_mm"]
    assert main(["commission", "install", *common]) == 2  # a FAIL is not installed
    assert main(["commission", "verify", *common, "--min-cell-samples", "0"]) == 0  # a rehearsal's choice
    assert "PASS" in capsys.readouterr().out
    assert "verdict PASS" in (tmp_path / "session" / "report" / "report.html").read_text()
    assert main(["commission", "install", *common]) == 0
    assert (tmp_path / "registry" / "NEWC" / "model.onnx").exists()
    capsys.readouterr()
    assert main(["commission", "verify", *common, "--min-cell-samples", "0"]) == 0  # again, with NEWC's model served
    again = json.loads((tmp_path / "session" / "report" / "report.json").read_text())
    assert again["before_model"] == report["model_id"] != report["before_model"]  # "before": what was served
    assert again["before"]["mean_distance_mm"] == pytest.approx(again["after"]["mean_distance_mm"], abs=1e-4)
    assert main(["commission", "collect", "--session", str(tmp_path / "s2")]) == 2  # says what it needs
    assert "collect needs --rig" in capsys.readouterr().err


class _Watcher:
    """An app watching shapes in a thread: every (seq, model_id) it got, and the MODEL events."""

    def __init__(self, path):
        import threading

        self.client, self.shapes, self.models, self.stop = LineClient(path), [], [], threading.Event()
        self.client.send({"class": "WATCH", "enable": True})
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            m = self.client.until(lambda m: m["class"] in ("SHAPE", "MODEL"), timeout=5)
            (self.shapes if m["class"] == "SHAPE" else self.models).append(m)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=10)


def test_commission_all_through_the_running_daemon_while_an_app_watches(recording, tmp_path, capsys):
    from shapesense.main import main

    base = shipped_base_copy(tmp_path / "base")  # a base the patch gains from, as a technician has
    rig_file = tmp_path / "rig.json"
    rig_file.write_text(json.dumps(recording["truth"]["rig"]))
    session, registry, sock = tmp_path / "session", tmp_path / "registry", tmp_path / "s.sock"
    with (
        VirtualPatch(  # the recording's motion, LEAD_S later: its rest frames come after the tool is up, however slow
            tmp_path / "tty",
            array=builtin_array("c"),
            seed=SEED,
            patch_id="NEWC",
            rest_s=REST_S + LEAD_S,
            history=50_000,
        ) as patch,
        DaemonThread(DaemonConfig(str(tmp_path / "tty"), sock, base, registry, tmp_path)),
    ):
        app = _Watcher(sock)
        args = ["--socket", str(sock), "--video", str(recording["video"])]
        args += ["--video-start", str(patch._t0 + LEAD_S), "--rig", str(rig_file), "--session", str(session)]
        args += ["--base", str(base), "--min-cell-samples", "0", "--every", "1"]  # every frame: 20 or more samples
        args += ["--max-speed", str(ANY_SPEED)]
        code = main(["commission", *args])  # the daemon's own registry: no --registry
        collected = capsys.readouterr().err
        assert code == 3 and "not adapting" in collected, collected  # 3 s of motion: far from 500 distinct samples
        assert not (session / "model").exists()  # never adapted below --samples unless asked
        for step in ("adapt", "verify", "install"):  # asked: adapt on what there is
            assert main(["commission", step, *args]) == 0, capsys.readouterr()
        deadline = time.monotonic() + 5
        while not any(m["event"] == "loaded" for m in app.models) and time.monotonic() < deadline:
            time.sleep(0.05)
        app.close()
        delivered = {s.sequence for s in patch.sent if s.intact}  # what the line carried (a starved device drops)
    err = collected + capsys.readouterr().err
    assert "through the daemon" in err
    seqs = [m["seq"] for m in app.shapes]
    assert len(seqs) > 80 * SECONDS  # and no frame lost while commissioning ran: every frame the line delivered
    for a, b in zip(app.shapes, app.shapes[1:], strict=False):  # reached the app, or the daemon says it dropped it
        missing = [q % 65536 for q in range(a["seq"] + 1, a["seq"] + (b["seq"] - a["seq"]) % 65536)]
        assert sum(q in delivered for q in missing) <= b.get("drops", 0), (a["seq"], b["seq"], b.get("drops"))
    report = json.loads((session / "report" / "report.json").read_text())
    assert [m["model_id"] for m in app.models if m["event"] == "loaded"] == [report["model_id"]]  # live switch
    assert "rejected:" in err and ("still wanted" in err or "every family" in err)  # the live guidance
    report = json.loads((session / "report" / "report.json").read_text())
    assert report["verdict"] == "PASS" and report["samples_adapted"] + report["samples_held_out"] >= 10
    assert set(report["coverage"]) >= {"bend_long", "twist", "corner", "flat"}
    assert len(report["point_error_mm"]["after"]) == 20 and 1 <= len(set(report["typical_samples"])) <= 3
    for plot in ("errors.png", "shapes.png", "point_errors.png", "gauges.png", "report.html"):
        assert (session / "report" / plot).stat().st_size > 1000
    assert (registry / "NEWC" / "model.onnx").exists()
    card = json.loads((registry / "NEWC" / "card.json").read_text())  # tared with the rest capture's reading
    assert np.abs(np.array(card["tare_counts"]) - builtin_array("c").offset_counts).max() < 50_000
    assert len(card["noise_counts"]) == 6 and all(n > 0 for n in card["noise_counts"])  # for the gauge health
    assert all(g["noise_counts"] == round(n, 1) for g, n in zip(report["gauges"], card["noise_counts"], strict=True))


def test_a_patch_without_id_or_a_registry_the_daemon_does_not_serve_is_refused_before_any_sample(
    recording, tmp_path, capsys
):
    from shapesense.main import main

    base = train_tiny_model(tmp_path / "base")
    (tmp_path / "rig.json").write_text(json.dumps(recording["truth"]["rig"]))
    sock, session = tmp_path / "s.sock", tmp_path / "session"
    with (
        VirtualPatch(tmp_path / "tty", patch_id="") as patch,  # a new board: no id yet
        DaemonThread(DaemonConfig(str(tmp_path / "tty"), sock, base, tmp_path / "registry", tmp_path)),
    ):
        args = ["commission", "--socket", str(sock), "--video", str(recording["video"]), "--session", str(session)]
        args += ["--video-start", str(patch._t0), "--rig", str(tmp_path / "rig.json"), "--base", str(base)]
        assert main(args) == 2
        assert "the patch has no id: name it first (`shapesense patch-id NAME`" in capsys.readouterr().err
        assert main(["patch-id", "NEWC", "--socket", str(sock)]) == 0
        assert main([*args, "--registry", str(tmp_path / "elsewhere")]) == 2
        err = capsys.readouterr().err
        assert f"serves {(tmp_path / 'registry').resolve()}, not {tmp_path / 'elsewhere'}" in err
    assert not list(session.glob("chunk-*"))


def test_an_unplug_mid_collection_stops_it_keeps_every_sample_and_the_same_collection_resumes(recording, tmp_path):
    from shapesense.calibration.strain_recorder import DaemonStrainRecorder, StreamLostError

    rig = gt.RigGeometry.from_json(recording["truth"]["rig"])
    base, sock = train_tiny_model(tmp_path / "base"), tmp_path / "s.sock"
    with (
        VirtualPatch(tmp_path / "tty", array=builtin_array("c"), seed=SEED, patch_id="NEWC", rest_s=REST_S) as patch,
        DaemonThread(DaemonConfig(str(tmp_path / "tty"), sock, base, None, tmp_path)),
    ):
        recorder = DaemonStrainRecorder(sock).start()

        def unplugged_at(frames, k_unplug):  # the technician's cable comes out after this many camera frames
            for k, frame in enumerate(frames):
                if k == k_unplug:
                    patch.unplug()
                    break
                yield frame
            # the camera is live and goes on: frames stamped as they come, whether or not this machine kept up
            # with the video before (a loaded one labels behind it, and its frames would all predate the unplug)
            while time.monotonic() - started < 30:
                time.sleep(1 / 30)
                yield dataclasses.replace(frame, time_s=time.monotonic())

        session = Session.open(tmp_path / "s")
        frames = unplugged_at(side_by_side_video(recording["video"], patch._t0), 40)
        started = time.monotonic()
        with pytest.raises(StreamLostError, match="no strain frame from the patch for 2.") as raised:
            collect(frames, recorder.log, rig, session, target=10_000, fault=recorder.fault, max_speed_mm_s=ANY_SPEED)
        assert time.monotonic() - started < 60  # a hang guard: it stops, whatever the machine's speed
        assert "run the same command: it resumes" in str(raised.value)
        taken = len(session.counts)
        assert taken > 0 and len(Session.open(tmp_path / "s").counts) == taken  # every sample on disk
        recorder.stop()
        patch.plug()  # back in: the same collection resumes after its last sample, on frames from now on
        recorder = DaemonStrainRecorder(sock).start()  # as the same command, run again, records afresh
        resumed = Session.open(tmp_path / "s")
        after = side_by_side_video(recording["video"], time.monotonic(), after_s=resumed.times[-1])
        collect(after, recorder.log, rig, resumed, target=10_000, fault=recorder.fault, max_speed_mm_s=ANY_SPEED)
        recorder.stop()
    final = Session.open(tmp_path / "s")
    assert len(final.counts) > taken and final.times[:taken] == resumed.times[:taken]
    assert all(b > a for a, b in zip(final.times, final.times[1:], strict=False))  # nothing lost or repeated


def test_a_rig_in_the_wrong_units_stops_collection_before_any_sample(recording, tmp_path, capsys):
    from shapesense.main import main

    wrong = dict(recording["truth"]["rig"], T=[1.1 * v for v in recording["truth"]["rig"]["T"]])
    (tmp_path / "rig.json").write_text(json.dumps(wrong))
    with VirtualPatch(tmp_path / "tty", patch_id="NEWC") as patch:
        args = ["commission", "collect", "--port", str(tmp_path / "tty"), "--video", str(recording["video"])]
        args += ["--video-start", str(patch._t0), "--rig", str(tmp_path / "rig.json"), "--max-speed", str(ANY_SPEED)]
        assert main([*args, "--session", str(tmp_path / "s")]) == 2
    assert "--square" in capsys.readouterr().err
    assert not list((tmp_path / "s").glob("chunk-*"))


def test_a_corrupt_samples_file_is_set_aside_and_nothing_else_is_lost(tmp_path):
    session = Session.open(tmp_path / "s")
    rng = np.random.default_rng(0)
    for i in range(120):  # two full chunks and 20 samples in the third
        session.add(rng.normal(0, 1e6, 6), rng.normal(0, 3, (20, 3)), float(i))
    session.flush()
    chunks = sorted((tmp_path / "s").glob("chunk-*.npz"))
    assert len(chunks) == 3
    chunks[1].write_bytes(b"not a zip file")  # a disk error, an editor, a half-copied folder
    resumed = Session.open(tmp_path / "s")
    assert len(resumed.counts) == 70 and resumed.times[:2] == [0.0, 1.0] and resumed.times[50] == 100.0
    assert len(resumed.warnings) == 1 and "corrupt" in resumed.warnings[0]
    assert (tmp_path / "s" / (chunks[1].name + ".corrupt")).read_bytes() == b"not a zip file"
    for i in range(50):
        resumed.add(np.zeros(6), np.zeros((20, 3)), 1000.0 + i)
    again = Session.open(tmp_path / "s")  # the new chunk did not overwrite any file
    assert len(again.counts) == 120 and again.times[-1] == 1049.0 and not again.warnings


def test_an_empty_camera_or_a_missing_board_says_so_and_keeps_the_session(recording, tmp_path):
    rig = gt.RigGeometry.from_json(recording["truth"]["rig"])
    with pytest.raises(ValueError, match="gave no frames"):
        collect(iter([]), recording["log"], rig, Session.open(tmp_path / "a"))
    blank = np.full((720, 1280), 128, np.uint8)
    frames = (CameraFrame(recording["t0"] + k / 30, blank, blank, f"f{k}") for k in range(6))
    session = Session.open(tmp_path / "b")
    with pytest.raises(ValueError, match="checker was not found in any of the 3 frames"):
        collect(frames, recording["log"], rig, session, max_speed_mm_s=ANY_SPEED)
    assert session.rejected["detection"] == 3 and (tmp_path / "b" / "session.json").exists()


def test_a_patch_that_unplugs_mid_collection_loses_no_sample(recording, tmp_path):
    import threading

    rig = gt.RigGeometry.from_json(recording["truth"]["rig"])
    with VirtualPatch(tmp_path / "tty", array=builtin_array("c"), seed=SEED, patch_id="NEWC", rest_s=REST_S) as patch:
        recorder = StrainRecorder(str(tmp_path / "tty")).start()
        threading.Timer(0.8 - (time.monotonic() - patch._t0), patch.unplug).start()
        threading.Timer(1.4 - (time.monotonic() - patch._t0), patch.plug).start()
        try:
            frames = side_by_side_video(recording["video"], patch._t0)
            session = collect(frames, recorder.log, rig, Session.open(tmp_path / "s"), max_speed_mm_s=ANY_SPEED)
        finally:
            log = recorder.stop()
    times = np.array(session.times) - patch._t0
    assert session.rejected["gap"] >= 4  # the frames while the patch was away (0.6 s: about 9 used frames)
    # samples before the unplug (the flat rest hold gives one: its frames are duplicates) and after it
    assert (times < 0.8).sum() >= 1 and (times > 1.4).sum() >= 5
    assert len(Session.open(tmp_path / "s").counts) == len(session.counts)  # all saved
    assert log.patch_id == "NEWC"


def test_a_failing_gauge_stops_collection_before_any_sample_unless_it_is_left_out(recording, tmp_path, capsys):
    from shapesense.host.inference import load_model
    from shapesense.main import main
    from shapesense.sim.devices.virtual_device import Faults
    from shapesense.sim.physics.gauge_faults import GaugeFault

    (tmp_path / "rig.json").write_text(json.dumps(recording["truth"]["rig"]))
    open_gauge = Faults(gauges=[GaugeFault("open", 3, 0.0)])  # a broken lead from the start

    def collect_with(session, *extra):
        with VirtualPatch(
            tmp_path / "tty", array=builtin_array("c"), seed=SEED, patch_id="NEWC", rest_s=REST_S, faults=open_gauge
        ) as patch:
            args = ["commission", "collect", "--port", str(tmp_path / "tty"), "--video", str(recording["video"])]
            args += ["--video-start", str(patch._t0), "--rig", str(tmp_path / "rig.json"), "--session", str(session)]
            args += ["--max-speed", str(ANY_SPEED)]
            return main([*args, *extra]), capsys.readouterr().err

    code, err = collect_with(tmp_path / "s1")
    assert code == 2 and "gauge 3 is open" in err and "--exclude-gauge 3" in err, err
    assert not list((tmp_path / "s1").glob("chunk-*"))  # refused before any sample
    code, err = collect_with(tmp_path / "s2", "--exclude-gauge", "3", "--samples", "20", "--every", "1")
    assert code == 0 and "left out: 3" in err, err
    assert json.loads((tmp_path / "s2" / "session.json").read_text())["excluded_gauges"] == [3]
    assert len(Session.open(tmp_path / "s2").counts) >= 20  # the open channel does not make samples bad
    assert main(["commission", "adapt", "--session", str(tmp_path / "s2")]) == 0
    model = load_model(tmp_path / "s2" / "model")
    assert model.card["excluded_gauges"] == [3] and model.excluded == (3,)
    counts = np.array(Session.open(tmp_path / "s2").counts[:10])
    garbage = counts.copy()
    garbage[:, 3] += 3e6  # whatever the broken channel reads, the shape is the same
    np.testing.assert_allclose(model.predict(model.normalise(garbage)), model.predict(model.normalise(counts)))
