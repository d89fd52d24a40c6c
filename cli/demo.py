"""``shapesense demo``: a virtual patch, the daemon with the shipped base model, and a live text view.

Source: the twin's virtual patch (default) or the real firmware in simavr fed by the twin (`--source
firmware`). The daemon runs as a real `shapesense run` process on a pty and a Unix socket in a temporary
folder; this process is the client. `--png FILE` also draws the latest surface as an image; the live 3-D
view (`shapesense view`, view/README.md) is served too, on `--view` (127.0.0.1:8765), and its URL printed.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from shapesense.host import point_grid


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("--seconds", type=float, default=0, help="stop after this long (default: until Ctrl-C)")
    parser.add_argument(
        "--source",
        choices=("twin", "firmware"),
        default="twin",
        help="the twin's virtual patch, or the real firmware in simavr fed by the twin",
    )
    parser.add_argument("--array", default="a", help="the twin's sensor array: a, b, c or d")
    parser.add_argument("--png", type=Path, help="also draw the live surface into this PNG (every 0.5 s)")
    parser.add_argument("--model", type=Path, help="model directory (default: the shipped base model)")
    parser.add_argument(
        "--view",
        default="127.0.0.1:8765",
        help="also serve the live 3-D view (`shapesense view`) here, HOST:PORT; 'off' for none",
    )


def spawn_view(sock: Path, http: str) -> tuple[subprocess.Popen | None, str]:
    """Starts `shapesense view` on the demo's daemon; (process, its URL), or (None, why not)."""
    import threading

    process = subprocess.Popen(
        [sys.executable, "-m", "shapesense.main", "view", "--socket", str(sock), "--http", http],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    first: list[str] = []
    reader = threading.Thread(target=lambda: first.append(process.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout=15)
    line = first[0].strip() if first else ""
    if line.startswith("view: "):
        threading.Thread(target=process.stdout.read, daemon=True).start()  # keep its pipe drained
        return process, line.split()[1]
    process.kill()
    return None, line or "it did not start within 15 s"


def text_view(shape: dict) -> str:
    """The 4 × 5 grid of z values (mm), as the patch lies: columns left to right, rows top to bottom."""
    z = [p[2] for p in shape["points"]]
    rows = []
    for row in range(point_grid.ROWS):
        rows.append("  ".join(f"{z[point_grid.index(col, row)]:+6.2f}" for col in range(point_grid.COLUMNS)))
    return "\n".join(rows)


def draw_png(shape: dict, path: Path) -> None:
    """An oblique wireframe of the 20 points, coloured by height (OpenCV; no matplotlib needed)."""
    import cv2
    import numpy as np

    pts = np.array(shape["points"])  # (20, 3) mm
    image = np.full((480, 640, 3), 255, np.uint8)
    scale = 7.0

    def project(p: np.ndarray) -> tuple[int, int]:
        return int(320 + scale * (p[0] + 0.45 * p[1])), int(260 - scale * (0.45 * p[1] + 2.0 * p[2]))

    for col in range(point_grid.COLUMNS):
        for row in range(point_grid.ROWS):
            k = point_grid.index(col, row)
            for other in ([k + 4] if col < 4 else []) + ([k + 1] if row < 3 else []):
                cv2.line(image, project(pts[k]), project(pts[other]), (90, 90, 90), 2, cv2.LINE_AA)
    span = max(1.0, float(np.abs(pts[:, 2]).max()))
    for k, p in enumerate(pts):
        t = 0.5 + 0.5 * p[2] / span
        cv2.circle(image, project(p), 7, (int(255 * (1 - t)), 60, int(255 * t)), -1, cv2.LINE_AA)
        cv2.putText(
            image, str(k + 1), (project(p)[0] + 8, project(p)[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1
        )
    cv2.putText(
        image,
        f"seq {shape['seq']}  max |z| {np.abs(pts[:, 2]).max():.2f} mm  model {shape['model_id']}",
        (12, 24),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.55,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    tmp = path.with_name(path.name + ".tmp.png")
    cv2.imwrite(str(tmp), image)
    os.replace(tmp, path)


def run(args: argparse.Namespace) -> int:
    """Runs the demo until Ctrl-C or --seconds."""
    from shapesense.host.client import ShapeClient
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.host.run_cli import spawn_daemon
    from shapesense.sim.physics.sensor_array import builtin_array

    model = args.model or SHIPPED_BASE_MODEL
    if not (Path(model) / "model.onnx").exists() and not str(model).endswith(".onnx"):
        print(f"error: no model at {model} (make base-model builds the shipped one)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="shapesense-demo-") as tmp:
        link, sock = Path(tmp) / "ttyPATCH", Path(tmp) / "shapesense.sock"
        if args.source == "firmware":
            from shapesense.sim.firmware.patch import FirmwarePatch

            print("building and starting the firmware in simavr ...", flush=True)
            patch = FirmwarePatch(link, array=builtin_array(args.array))
        else:
            from shapesense.sim.devices.virtual_device import VirtualPatch

            patch = VirtualPatch(link, array=builtin_array(args.array), patch_id=f"demo-{args.array}")
        patch.start()
        shapes = 0
        try:
            daemon = spawn_daemon(link, sock, model, Path(tmp), log=Path(tmp) / "daemon.log")
        except RuntimeError as exc:
            patch.stop()
            print(f"error: {exc}", file=sys.stderr)
            return 2
        view = None
        if args.view != "off":
            view, url = spawn_view(sock, args.view)
            print(f"live 3-D view: {url}" if view else f"(no live 3-D view: {url})", flush=True)
        try:
            start = last_view = time.monotonic()
            with ShapeClient(sock, reconnect=False, timeout=5) as client:
                for message in client.watch():
                    now = time.monotonic()
                    if args.seconds and now - start >= args.seconds:
                        break
                    if message["class"] in ("DEVICE", "MODEL"):
                        print(
                            f"[{message['class'].lower()} {message['event']}] "
                            f"{message.get('message') or message.get('patch_id', '')}",
                            flush=True,
                        )
                    if message["class"] != "SHAPE" or message["points"] is None:  # None: status invalid
                        continue
                    if not shapes:
                        print(
                            f"patch {message['patch_id'] or '(no id)'}: shapes from model {message['model_id']}",
                            flush=True,
                        )
                    shapes += 1
                    if now - last_view >= 0.5:
                        last_view = now
                        print(
                            f"\nt={now - start:5.1f}s seq {message['seq']} {message['status']} "
                            f"({shapes / (now - start):.0f} shapes/s), z in mm:\n{text_view(message)}",
                            flush=True,
                        )
                        if args.png:
                            draw_png(message, args.png)
        except KeyboardInterrupt:
            pass
        except (ConnectionError, OSError) as exc:
            print(f"error: lost the daemon: {exc}", file=sys.stderr)
            return 2
        finally:
            if view is not None:
                view.terminate()
                try:
                    view.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    view.kill()
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(timeout=10)
            except subprocess.TimeoutExpired:
                daemon.kill()
            patch.stop()
    print(f"stopped: {shapes} shapes")
    return 0
