"""The steps both commissioning flows share (the camera's and the jig's): one runner (collect → adapt →
verify → install, the exit statuses, the messages on an error or an interruption), the strain source, the
patch's identity, the verdict's exit status, and the install into the registry the running daemon serves."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

STEPS = ("all", "collect", "adapt", "verify", "install")


@dataclass(frozen=True)
class Flow:
    """One flow's own steps (the camera's in commission_cli.py, the jig's in jig/commission_cli.py); `run_flow`
    does the rest. A step that returns a number stops the run with it as the exit status."""

    collect: Callable[[], int | None]
    adapt: Callable[[], int | None]
    verify: Callable[[], dict]  # the verdict's report (report.json)
    saved: str  # what an interruption keeps, for its message
    errors: tuple[type[BaseException], ...] = (ValueError, OSError, TimeoutError)


def run_flow(args: argparse.Namespace, flow: Flow) -> int:
    """Runs the steps `args.step` names in order; exit status 0, 1 (a verify step on its own ends in FAIL), 2 (an
    error, said on stderr), 130 (interrupted: what was collected is kept and the same command resumes)."""
    steps = STEPS[1:] if args.step == "all" else (args.step,)
    try:
        for step in steps:
            if step == "verify":
                if not verdict_ok(flow.verify(), args.step):
                    return 1
            elif step == "install":
                install_step(args, args.session / "model", args.session / "report")
            else:
                status = getattr(flow, step)()
                if status is not None:
                    return status
    except flow.errors as exc:
        print(f"\nerror: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted: {flow.saved}; run again to resume", file=sys.stderr)
        return 130
    return 0


def open_recorder(args: argparse.Namespace):
    """The strain stream: through the running daemon (apps keep their shapes), or the port itself."""
    from shapesense.calibration.strain_recorder import DaemonStrainRecorder, StrainRecorder
    from shapesense.host.run_cli import default_socket

    if args.port:
        try:
            return StrainRecorder(args.port).start()
        except TimeoutError as exc:
            raise TimeoutError(
                f"{exc}; if `shapesense run` holds the port, leave out --port: commissioning then goes through the"
                " daemon, and apps keep their shapes"
            ) from exc
    path = args.socket or default_socket()
    print(f"recording through the daemon at {path}", file=sys.stderr)
    return DaemonStrainRecorder(path).start()


def check_identity(patch_id: str, session, args: argparse.Namespace) -> None:
    """Before any sample: the patch has an id, the session (a camera or jig session: its `patch_id`) is this
    patch's, and the install will reach the daemon."""
    if not patch_id:
        raise ValueError(
            "the patch has no id: name it first (`shapesense patch-id NAME`, through the running daemon), then run"
            " this command again"
        )
    if session.patch_id and session.patch_id != patch_id:
        raise ValueError(
            f"{args.session} holds patch {session.patch_id}'s samples, and the patch plugged in is {patch_id}: plug"
            f" {session.patch_id} back in, or start a new --session for {patch_id}"
        )
    session.patch_id = patch_id
    if args.step == "all":
        registry_to_install(args)  # refuses a registry the daemon does not serve before the session, not after


def verdict_ok(report: dict, step: str) -> bool:
    """Prints the verdict's reasons; False when a verify step on its own ends in FAIL (exit status 1)."""
    for reason in report["verdict_reasons"]:
        print(f"  {reason}")
    return report["verdict"] == "PASS" or step != "verify"


def served_model_dir(args: argparse.Namespace, model_dir: Path) -> Path | None:
    """Where the daemon finds the model it serves this patch now (an earlier commissioning's), or None."""
    patch_id = json.loads((model_dir / "card.json").read_text()).get("array_id")
    try:
        registry, _ = registry_to_install(args, quiet=True)  # verifying: nothing is installed, nothing to warn of
    except ValueError:
        return None
    return registry / patch_id if patch_id else None


def install_step(args: argparse.Namespace, model_dir: Path, report_dir: Path) -> None:
    """Installs the verified model into the registry the daemon serves (refused for a FAIL unless --force)."""
    from shapesense.calibration import commission

    registry, served = registry_to_install(args)
    report = json.loads((report_dir / "report.json").read_text())
    path = commission.install(model_dir, registry, report["patch_id"] or "", report, args.force)
    if served:
        print(f"installed {path}; the daemon serving {registry} switches to it within a second")
    else:
        print(f"installed {path}; a daemon started with --registry {registry} serves it")


def registry_to_install(args: argparse.Namespace, quiet: bool = False) -> tuple[Path, bool]:
    """(the registry to install into, whether the running daemon serves it): --registry checked against the
    daemon's own (INFO `registry`), or the daemon's when --registry is left out; ValueError for a registry the
    daemon would never read (unless --force); quiet: no warnings printed."""
    from shapesense.host.client import ShapeClient
    from shapesense.host.run_cli import default_socket

    if args.port:  # a bench with no daemon: nothing to ask
        if not args.registry:
            raise ValueError("install needs --registry (with --port there is no daemon to ask which one it serves)")
        return args.registry, False
    target = args.socket or default_socket()
    try:
        with ShapeClient(target, reconnect=False, timeout=5.0) as client:
            served = client.request({"class": "INFO"}).get("registry")
    except OSError:
        if not args.registry:
            raise ValueError(
                f"no daemon at {target} to ask which registry it serves: name one with --registry"
            ) from None
        if not quiet:
            print(f"warning: no daemon at {target} to ask; installing into {args.registry}", file=sys.stderr)
        return args.registry, False
    if args.registry is None:
        if served is None:
            raise ValueError(f"the daemon at {target} serves no registry (`shapesense run --registry DIR`): name one")
        return Path(served), True
    if served is not None and Path(served) == args.registry.resolve():
        return args.registry, True
    message = (
        f"the daemon at {target} serves {served or 'no registry'}, not {args.registry}: a model installed there is"
        f" never served. Leave --registry out (or give {served}); restart the daemon with --registry"
        f" {args.registry} to serve that one"
    )
    if not args.force:
        raise ValueError(message + "; --force installs there anyway")
    if not quiet:
        print(f"warning: {message}", file=sys.stderr)
    return args.registry, False
