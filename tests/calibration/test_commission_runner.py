"""The runner both commissioning flows share (commission_steps.run_flow): step order, exit statuses, messages."""

from __future__ import annotations

import argparse

from shapesense.calibration.commission_steps import Flow, run_flow


def _args(step: str, tmp_path) -> argparse.Namespace:
    return argparse.Namespace(step=step, session=tmp_path, port="/dev/null", registry=None, socket=None, force=False)


def _flow(calls: list, collect=None, adapt=None, verdict="PASS") -> Flow:
    def step(name, then):
        def run():
            calls.append(name)
            return then() if then else None

        return run

    def verify():
        calls.append("verify")
        return {"verdict": verdict, "verdict_reasons": [] if verdict == "PASS" else ["too far off"]}

    return Flow(step("collect", collect), step("adapt", adapt), verify, "the samples are kept")


def test_the_steps_run_in_order_and_a_number_from_one_stops_the_run(tmp_path):
    calls: list = []
    assert run_flow(_args("all", tmp_path), _flow(calls, collect=lambda: 3)) == 3
    assert calls == ["collect"]
    calls.clear()
    assert run_flow(_args("adapt", tmp_path), _flow(calls)) == 0
    assert calls == ["adapt"]


def test_a_fail_verdict_exits_1_on_its_own_and_goes_on_to_install_in_a_whole_run(tmp_path, capsys):
    calls: list = []
    assert run_flow(_args("verify", tmp_path), _flow(calls, verdict="FAIL")) == 1
    assert "too far off" in capsys.readouterr().out
    # all: install runs after the FAIL (commission.install refuses a FAIL; here it stops first: no registry)
    assert run_flow(_args("all", tmp_path), _flow(calls, verdict="FAIL")) == 2
    assert calls[-3:] == ["collect", "adapt", "verify"]
    assert "error: install needs --registry" in capsys.readouterr().err


def test_an_error_exits_2_with_its_message_and_an_interruption_130_saying_what_is_kept(tmp_path, capsys):
    def broken():
        raise ValueError("the rig file is not a rig")

    def interrupted():
        raise KeyboardInterrupt

    calls: list = []
    assert run_flow(_args("all", tmp_path), _flow(calls, adapt=broken)) == 2
    assert "error: the rig file is not a rig" in capsys.readouterr().err
    assert calls == ["collect", "adapt"]
    assert run_flow(_args("collect", tmp_path), _flow(calls, collect=interrupted)) == 130
    assert "interrupted: the samples are kept; run again to resume" in capsys.readouterr().err
