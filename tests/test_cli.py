"""The ``shapesense`` console command lists and dispatches its subcommands."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from shapesense.main import COMMANDS, main

BIN = Path(sys.executable).parent


def test_help_lists_every_registered_subcommand():
    out = subprocess.run([BIN / "shapesense", "--help"], check=True, capture_output=True, text=True).stdout
    for name in COMMANDS:
        assert name in out


def test_no_subcommand_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_help_does_not_import_torch_or_opencv():
    probe = (
        "import sys; from shapesense.main import build_parser; build_parser(); "
        "print('torch' in sys.modules, 'cv2' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True).stdout
    assert out.split() == ["False", "False"]


def test_a_command_imports_its_own_module_and_no_other_commands():
    others = ("shapesense.demo", "shapesense.calibration.commission_cli", "shapesense.host.run_cli")
    probe = "\n".join(
        [
            "import contextlib, io, sys",
            "from shapesense.main import main",
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):",
            "    main(['-v', 'adapt', '--help'])",
            f"print(sorted(m for m in {others + ('shapesense.models.model_cli',)!r} if m in sys.modules))",
        ]
    )
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "['shapesense.models.model_cli']"


@pytest.mark.slow
def test_bench_writes_its_figures_as_json(tmp_path):
    import json

    from shapesense.bench import RESULTS

    committed = (RESULTS / "twin.md").read_text()
    assert main(["bench", "--only", "twin", "--quick", "--out", str(tmp_path), "--results", str(tmp_path)]) == 0
    assert (RESULTS / "twin.md").read_text() == committed  # a test never rewrites the committed results
    assert "--only twin --quick" in (tmp_path / "twin.md").read_text()
    result = json.loads((tmp_path / "twin.json").read_text())
    assert result["a"]["samples"] == 1285 and result["a"]["seconds"] > 0
    assert result["_meta"]["benchmark"] == "twin"


def test_protocol_command_decodes_a_capture(tmp_path, capsys):
    from shapesense.host import protocol as p

    capture = tmp_path / "capture.bin"
    capture.write_bytes(p.encode_frame(p.Sample(5, 6, (1, 2, 3, 4, 5, 6))) + b"\x01\x02\x00")
    assert main(["protocol", str(capture), "--json"]) == 1  # one bad frame
    out = capsys.readouterr()
    assert '"class": "Sample"' in out.out and '"framing_errors": 1' in out.err


@pytest.mark.slow
def test_demo_runs_patch_daemon_and_client_and_stops(capsys, tmp_path):
    import json
    import socket
    import threading
    import time
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    seen: dict = {}

    def fetch_view() -> None:  # the live 3-D view the demo serves, fetched while it runs
        for _ in range(60):
            try:
                seen["page"] = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1).read().decode()
                seen["status"] = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/status").read())
                if seen["status"]["shapes_forwarded"] > 10:
                    return
            except OSError:
                pass
            time.sleep(0.1)

    fetcher = threading.Thread(target=fetch_view, daemon=True)
    fetcher.start()
    png = tmp_path / "shape.png"
    assert main(["demo", "--seconds", "3", "--png", str(png), "--view", f"127.0.0.1:{port}"]) == 0
    fetcher.join(timeout=5)
    out = capsys.readouterr().out
    assert f"live 3-D view: http://127.0.0.1:{port}/" in out
    assert "<canvas" in seen["page"] or "view.js" in seen["page"]
    assert seen["status"]["daemon"] == "connected" and seen["status"]["shapes_forwarded"] > 10
    assert "patch demo-a: shapes from model base-" in out and "z in mm:" in out
    shapes = int(out.strip().splitlines()[-1].split()[1])
    assert shapes > 100  # 80 shapes/s through the daemon
    assert png.stat().st_size > 1000


@pytest.mark.firmware
def test_demo_can_use_the_firmware_in_simavr(capsys):
    assert main(["demo", "--seconds", "2", "--source", "firmware"]) == 0
    out = capsys.readouterr().out
    assert "firmware in simavr" in out and int(out.strip().splitlines()[-1].split()[1]) > 60


def test_commission_collect_checks_every_and_does_not_wait_for_torch(tmp_path):
    probe = (
        "import sys; from shapesense.main import main; "
        f"code = main(['commission', 'collect', '--session', {str(tmp_path / 's')!r}, '--rig', 'rig.json', "
        "'--video', 'v.avi', '--every', '0']); print(code, 'torch' in sys.modules, 'matplotlib' in sys.modules)"
    )
    run = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True)
    assert run.stdout.split() == ["2", "False", "False"]  # 4 s of imports a collection does not need
    assert "--every must be 1 or more" in run.stderr
