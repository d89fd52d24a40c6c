"""`shapesense calibrate stereo` on real images (OpenCV's pairs) and on the twin's rendered boards."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapesense.main import main
from shapesense.sim.render import stereo_capture

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "opencv-stereo"


def shared_pairs() -> Path:
    if not SHARED.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{SHARED} is missing")
        pytest.skip(f"{SHARED} is missing")
    return SHARED


@pytest.fixture(scope="module")
def twin_views(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("views")
    stereo_capture.write_calibration_views(out, 12, seed=3)
    return out


def test_real_opencv_pairs_reach_the_rms_bound(tmp_path):
    folder = shared_pairs()
    rig_path = tmp_path / "rig.json"
    lefts = sorted(folder.glob("left*.jpg"))
    rights = sorted(folder.glob("right*.jpg"))
    args = [
        "calibrate",
        "stereo",
        "--left",
        *map(str, lefts),
        "--right",
        *map(str, rights),
        "--board",
        "9x6",
        "--square",
        "1",
        "--out",
        str(rig_path),
    ]
    assert main(args) == 0
    rig = json.loads(rig_path.read_text())
    assert rig["stereo_rms"] <= 0.3
    assert rig["rms_left_px"] < 0.3 and rig["rms_right_px"] < 0.3
    assert rig["epipolar_error_px"] < 0.2  # rectified rows agree
    assert len(rig["pairs_used"]) == 13
    assert np.array(rig["K1"]).shape == (3, 3) and len(rig["D2"]) == 5 and np.array(rig["R"]).shape == (3, 3)
    assert 3.0 < np.linalg.norm(rig["T"]) < 3.7  # the sample rig's baseline, in squares


@pytest.mark.slow
def test_twin_rig_is_recovered(twin_views, tmp_path):
    rig_path = tmp_path / "rig.json"
    assert main(["calibrate", "stereo", "--folder", str(twin_views), "--square", "10", "--out", str(rig_path)]) == 0
    rig = json.loads(rig_path.read_text())
    truth = json.loads((twin_views / "truth.json").read_text())["rig"]
    assert rig["stereo_rms"] < 0.1
    assert np.linalg.norm(rig["T"]) == pytest.approx(np.linalg.norm(truth["T"]), rel=0.005)
    assert rig["K1"][0][0] == pytest.approx(truth["K1"][0][0], rel=0.005)
    assert np.abs(np.array(rig["R"]) - np.array(truth["R"])).max() < 2e-3


@pytest.mark.slow
def test_a_side_by_side_video_is_a_source(twin_views, tmp_path):
    video = tmp_path / "calib.mkv"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 5, (2560, 720), isColor=False)
    for k in range(1, 13):
        left = cv2.imread(str(twin_views / f"left{k:02d}.png"), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(twin_views / f"right{k:02d}.png"), cv2.IMREAD_GRAYSCALE)
        writer.write(np.hstack([left, right]))
    writer.release()
    rig_path = tmp_path / "rig.json"
    assert (
        main(["calibrate", "stereo", "--video", str(video), "--every", "1", "--square", "10", "--out", str(rig_path)])
        == 0
    )
    assert json.loads(rig_path.read_text())["stereo_rms"] < 0.1


@pytest.mark.slow
def test_poor_calibrations_are_refused_with_the_reason(twin_views, tmp_path, capsys):
    few = [str(twin_views / f"left{k:02d}.png") for k in (1, 2, 3)]
    few_r = [p.replace("left", "right") for p in few]
    out = tmp_path / "rig.json"
    assert main(["calibrate", "stereo", "--left", *few, "--right", *few_r, "--square", "10", "--out", str(out)]) == 3
    assert "only 3 usable pairs" in capsys.readouterr().err and not out.exists()
    four = [str(twin_views / f"left{k:02d}.png") for k in (1, 2, 3, 4)]
    every = sorted(str(p) for p in twin_views.glob("left*.png"))

    def wrong_board(lefts: list[str]) -> list[str]:
        rights = [p.replace("left", "right") for p in lefts]
        return ["calibrate", "stereo", "--left", *lefts, "--right", *rights, "--board", "7x5", "--square", "10"]

    assert main([*wrong_board(every), "--out", str(out)]) == 3  # refused after the first pairs, naming the board
    err = capsys.readouterr().err
    assert "board not found in the first 3 pairs: check --board" in err and "shows a board of 9x6" in err, err
    wrong = [*wrong_board(four), "--out", str(out)]
    assert main(wrong) == 3  # the wrong board is not found, and the message says what to check
    assert "board not found in the first 3 pairs: check --board" in capsys.readouterr().err
    missing = ["calibrate", "stereo", "--left", "missing.png", "--right", "x.png", "--square", "10"]
    assert main([*missing, "--out", str(out)]) == 2
    for bad, complaint in (
        (["--board", "9-6", "--square", "10"], "COLSxROWS"),
        (["--square", "-3"], "in mm"),
        ([], "--square"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(["calibrate", "stereo", "--left", *four, "--right", *four, *bad, "--out", str(out)])
        assert exit_info.value.code == 2 and complaint in capsys.readouterr().err
