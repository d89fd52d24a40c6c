"""Camera-free commissioning with the jig: guide the presses, fit, verify by leaving formers out, install.

The steps mirror the camera flow (calibration/commission.py) and share its verdict rules (`judge`): PASS
needs the left-out error within the technician's limit and better than a from-scratch fit of the same
presses; besides, every former's left-out error must be within CONSISTENT_FACTOR of the median former's
(a press that fits none of the others was made on the wrong former or badly placed).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from shapesense.calibration.jig.fit import CANDIDATES, JigFit, reference_inputs
from shapesense.calibration.jig.formers import BEND_KINDS, Jig
from shapesense.calibration.jig.session import JigSession, PressDetector, check_press, saturated_channels
from shapesense.calibration.strain_recorder import StreamLostError
from shapesense.host import model_card as mc
from shapesense.host.inference import tared_counts

CONSISTENT_FACTOR = 4.0
CONSISTENT_FLOOR_MM = 1.0  # a former's left-out error under this never fails the consistency rule
PRESS_TIMEOUT_S = 120.0  # waiting this long for one press stops the session (it resumes)


def guide(session: JigSession, jig: Jig, recorder, base, presses: int, say=print, check: bool = True) -> JigSession:
    """Guides the technician through the presses still to do, reading the recorder's strain stream.

    recorder: a (Daemon)StrainRecorder already started; base: the base model (models/base_runtime.py; its
    card holds the reference recording). check=False: no reference to check against (recording the reference patch
    itself; saturation is still caught). Each accepted press is saved at once; TimeoutError when no press comes.
    """
    reference = reference_inputs(base.card, jig, base.norm) if check else None
    form = base  # the frozen base's points of normalised inputs (B, 6)
    plan = session.plan(jig, presses)
    total = len(session.former_ids) + len(plan)
    last = np.asarray(session.counts[-1]) if session.counts else None
    detector, seen = PressDetector(jig.hold_s, last), 0
    while plan:
        former = jig.former(plan[0])
        say(
            f"[{len(session.former_ids) + 1}/{total}] place the patch on former {former.id} ({former.name}),"
            f" gauge side down, press it into the recess and hold {jig.hold_s:g} s"
        )
        waited = time.monotonic()
        press = None
        while press is None:
            if time.monotonic() - waited > PRESS_TIMEOUT_S:
                raise TimeoutError(f"no steady press on former {former.id} within {PRESS_TIMEOUT_S:g} s")
            problem = recorder.fault()
            if problem:
                raise StreamLostError(
                    f"{problem}: the session stopped; its {len(session.former_ids)} accepted presses are saved in"
                    f" {session.folder}. Plug the patch in again and run the same command: it resumes"
                )
            time.sleep(0.05)
            log = recorder.log()
            while seen < len(log.times_s) and press is None:  # up to the press: later readings are the next one's
                press = detector.add(float(log.times_s[seen]), log.counts[seen])  # saturated ones too (below)
                seen += 1
        rails = saturated_channels(press)
        if rails and former.flat:
            raise ValueError(f"gauge {rails} reads the ADC's limit with the patch flat: check its bridge and leads")
        free = [c for c in range(6) if c not in rails] if rails else None
        reason = _check(session, jig, former.id, press, reference, base, form, free) if check else None
        if reason:  # judged on the gauges that read: a wrong or loose press is asked again, never skipped
            session.reject(former.id, reason)
            say(f"  rejected: {reason}; lift the patch and press again")
            continue
        if rails:
            gauges = ", ".join(str(c) for c in rails)
            session.skip(former.id, f"gauge {gauges} reads the ADC's limit on {former.name}")
            say(
                f"  skipped: gauge {gauges} reads the ADC's limit on former {former.id} ({former.name}; the bridge's"
                " offset leaves it no room for this bend); the fit goes on without it, and the verdict names a"
                " kind of former left with none"
            )
            plan = [k for k in plan if k != former.id]
            total = len(session.former_ids) + len(plan)
            continue
        session.patch_id = session.patch_id or log.patch_id
        session.add(former.id, press)
        plan.pop(0)
        say("  ok" + ("; lift the patch" if plan else ": every press done"))
    return session


def _check(
    session: JigSession, jig: Jig, former_id: int, press, reference: dict, base, form, channels=None
) -> str | None:
    """check_press on the session's presses so far (the flat ones give the tare; the first flat is taken)."""
    presses = session.presses()
    if not (presses.former_ids == jig.flat_former.id).any():
        return None
    rest = presses.rest(jig)
    norm = base.norm
    x = norm.inputs(tared_counts(np.asarray(press)[None], rest, norm.rest))[0]
    x_flat = norm.inputs(tared_counts(rest[None], rest, norm.rest))[0]
    xs = norm.inputs(tared_counts(presses.counts, rest, norm.rest))
    accepted = list(zip(presses.former_ids.tolist(), xs, strict=True))
    return check_press(jig, former_id, x, x_flat, reference, accepted, form, channels)


def adapt(session: JigSession, jig: Jig, base_dir: Path, out: Path) -> dict:
    """Fits every candidate, picks the one with the lowest left-out error, writes out/; returns the report."""
    from shapesense.models import model_files
    from shapesense.models.base_runtime import BaseRuntime

    t0 = time.perf_counter()
    base = BaseRuntime(base_dir)
    presses = session.presses()
    if len(set(presses.former_ids.tolist())) < 8:
        raise ValueError(f"presses on {len(set(presses.former_ids.tolist()))} formers: at least 8 are needed")
    fit = JigFit(base, jig, presses)
    scores = {c: fit.left_out_errors(c) for c in (*CANDIDATES, "ridge")}
    means = {c: float(np.mean(list(v.values()))) for c, v in scores.items()}
    winner = min(CANDIDATES, key=means.get)
    fitted = fit.fit(winner, np.ones(len(presses.former_ids), bool))  # a models/fitted.py Recalibrated form
    fit_s = time.perf_counter() - t0
    before = fit.base_errors()
    report = {
        "flow": "jig",
        "presses": len(presses.former_ids),
        "formers": len(scores[winner]),
        "installed": winner,
        "selection": {
            "winner": winner,
            "why": f"lowest mean error on left-out formers ({means[winner]:.3f} mm)",
            "left_out_mm": {c: {"mean": round(means[c], 4), "per_former": v} for c, v in scores.items()},
        },
        "before": {"mean_distance_mm": float(np.mean(list(before.values()))), "per_former": before},
        "after": {"mean_distance_mm": means[winner], "per_former": scores[winner]},
        "from_scratch": {"ridge": {"mean_distance_mm": means["ridge"]}},
        "rejected": session.rejected,
        "finetune_s": fit_s,
        "array_id": session.patch_id,
    }
    card = model_files.adapted_card(
        base,
        data_hash=_presses_hash(presses),
        report=report,
        array_id=session.patch_id,
        inputs=fit.x,  # every accepted press: SHAPE `in_range`
        tare_counts=fit.rest,
    )
    model_files.save_adapted(out, fitted, card)
    report["total_s"] = time.perf_counter() - t0
    return report


def record_reference(session: JigSession, jig: Jig, base_dir: Path) -> dict:
    """Writes the session's presses (the reference patch's, the one the base was trained on) into the base
    model's card as its jig reference recording, with the jig's fingerprint."""
    from shapesense.models import model_files

    presses = session.presses()
    missing = sorted({f.id for f in jig.formers} - set(presses.former_ids.tolist()))
    if missing:
        raise ValueError(f"the reference recording needs a press on every former; none on {missing}")
    doc = presses.to_dict() | {"source": f"patch {session.patch_id or '?'} on the jig", "jig": jig.fingerprint()}
    model_files.update_card(base_dir, {mc.JIG_REFERENCE: doc})
    return doc


def _presses_hash(presses) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(presses.to_dict()).encode()).hexdigest()


def verify(model_dir: Path, report_dir: Path, max_error_mm: float, jig: Jig) -> dict:
    """The verdict on the left-out formers (commission.judge plus the consistency rule); writes report.json and
    report.html."""
    from shapesense.calibration.commission import judge
    from shapesense.calibration.jig import report_html as jig_report_html

    card = json.loads((Path(model_dir) / "card.json").read_text())
    adaptation = card["metrics"]["adaptation"]
    after = adaptation["after"]
    scratch = {k: v["mean_distance_mm"] for k, v in adaptation["from_scratch"].items()}
    verdict, reasons = judge(after["mean_distance_mm"], scratch, max_error_mm, installed=adaptation["installed"])
    per_former = {int(k): v for k, v in after["per_former"].items()}
    median = float(np.median(list(per_former.values())))
    for k, error in sorted(per_former.items()):
        if error > max(CONSISTENT_FLOOR_MM, CONSISTENT_FACTOR * median):
            verdict = "FAIL"
            reasons.append(
                f"former {k}'s presses fit the others badly ({error:.2f} mm left out, the median former {median:.2f}"
                " mm): it was pressed on the wrong former, upside down or not into the recess; press it again"
                f" (`shapesense commission collect --jig --redo {k}`), then adapt and verify"
            )
    reasons += missing_kinds(jig, set(per_former), adaptation["rejected"])
    verdict = "FAIL" if reasons else verdict
    report = {
        "patch_id": card.get(mc.ARRAY_ID),
        "model_id": card[mc.MODEL_ID],
        "flow": "jig",
        "verdict": verdict,
        "verdict_reasons": reasons,
        "threshold_mm": max_error_mm,
        "method": adaptation["installed"],
        "selection": adaptation["selection"],
        "from_scratch_mm": scratch,
        "before": adaptation["before"],
        "after": after,
        "after_by_kind": jig.by_kind(per_former),  # bends (whole-width formers) and edges, each its own figure
        "bends_range": f"bends of {jig.radii_mm(BEND_KINDS)} along the long, short and diagonal axes",
        "presses": adaptation["presses"],
        "rejected": adaptation["rejected"],
    }
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    tmp = report_dir / "report.json.tmp"
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(report_dir / "report.json")
    jig_report_html.write(report, report_dir, jig)
    return report


def missing_kinds(jig: Jig, accepted: set[int], rejected: list[dict]) -> list[str]:
    """A reason for every kind of bent former (long, short, diagonal, edge) with no accepted press."""
    reasons = []
    for kind in dict.fromkeys(f.kind for f in jig.formers if not f.flat):
        formers = [f for f in jig.formers if f.kind == kind]
        if any(f.id in accepted for f in formers):
            continue
        why = {r["former_id"]: r["reason"] for r in rejected}
        said = "; ".join(f"former {f.id} ({f.name}): {why.get(f.id, 'not pressed')}" for f in formers)
        reasons.append(
            f"no {kind} former was accepted ({said}): the model has nothing of that bend; check the gauges' bridge"
            " offsets (`shapesense watch`), then press those formers again (`--redo N`)"
        )
    return reasons


def say_to_stderr(text: str) -> None:
    """The guide's voice on a terminal."""
    print(text, file=sys.stderr, flush=True)
