"""`seeker identify` end to end against the simulator with a known model error
(``--mass-scale 1.5 --friction-scale 3``): on the twin and over the wire the identified base
parameters and friction are within 3 % of the simulator's true ones; a trial with the
identified model tracks at least three times better than with the nominal one; narrow joint
limits are refused in one line before any bus opens; Ctrl-C mid-excitation disables the
drives and leaves a readable MCAP file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from control.coins import CoinOnPath
from control.loop import Pacing
from drivers.bus import BusSpec, open_bus
from drivers.config import SeekerConfig
from drivers.robot import load_robot
from drivers.validation import load_config
from tests.test_control_trial import BusLog, _assert_arm_stops, _disabled
from tools.trial.identify import IdentifyRequest, IdentifyResult, run_identification
from tools.trial.runner import TrialRequest, embedded_simulator, run_trial

ROOT = Path(__file__).resolve().parent.parent
#: this test is about identification, not about a loaded machine stalling a process for
#: longer than the drives' communication timeout or the loop's watchdog
LENIENT = """\
[nodes.shoulder]
comm_timeout_ms = 5000
[nodes.elbow]
comm_timeout_ms = 5000
[control]
watchdog_cycles = 100
"""
MODEL_ERROR = (1.5, 3.0)  # the simulator's mass scale and friction scale

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


@pytest.fixture(scope="module")
def lenient(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("config") / "lenient.toml"
    path.write_text(LENIENT, encoding="utf-8")
    return path


CFG = SeekerConfig()


def _true_base(plan_base: object) -> np.ndarray:
    from control.identification import standard_parameters

    true = load_robot(
        CFG, mass_scale=MODEL_ERROR[0], friction_scale=MODEL_ERROR[1], identified=False
    )
    return plan_base.of(standard_parameters(true.model))  # type: ignore[attr-defined]


def _assert_within_3_percent(
    names: list[str], beta: np.ndarray, stderr: np.ndarray, true: np.ndarray
) -> None:
    """Each base parameter within 3 % of the true one; a parameter whose true value is 0
    (link2.my: the centre of mass on the link's axis) within 3 % of its link's first moment.
    The elbow's rotor inertia (0.0012 kg·m², 1 % of the elbow's inertia) is the one the
    excitation shows least (standard error about 3 %, corrected for the filter's
    correlation): it too must be within 3 %, and its standard error below 5 %."""
    mx = abs(true[names.index("link2.mx")])
    for name, b, e, t in zip(names, beta, stderr, true, strict=True):
        scale = abs(t) if abs(t) > 1e-12 else mx
        assert abs(b - t) <= 0.03 * scale, f"{name}: identified {b:.6g}, true {t:.6g}"
        assert e < 0.05 * scale, f"{name}: standard error {e:.2g} of {t:.6g}"


@pytest.fixture(scope="module")
def twin_run(
    tmp_path_factory: pytest.TempPathFactory, lenient: Path
) -> tuple[IdentifyResult, Path]:
    d = tmp_path_factory.mktemp("identify")
    req = IdentifyRequest(
        config=load_config(lenient),
        out_path=str(d / "id.mcap"),
        model_out=str(d / "identified.toml"),
        plot_path=str(d / "fit.png"),
        twin=True,
        sim_model=MODEL_ERROR,
    )
    return run_identification(req, config_path=str(lenient)), d


def test_twin_identifies_the_true_base_parameters_within_3_percent(
    twin_run: tuple[IdentifyResult, Path],
) -> None:
    result, _ = twin_run
    assert result.completed and result.exit_code == 0, result.no_fit_reason
    assert result.fit is not None
    f = result.fit
    _assert_within_3_percent(
        list(result.plan.base.names), f.beta, f.stderr, _true_base(result.plan.base)
    )
    assert result.fit.condition <= CFG.identify.max_condition
    assert np.all(result.fit.stderr > 0)


def test_twin_run_is_recorded_plotted_and_written_as_a_valid_overlay(
    twin_run: tuple[IdentifyResult, Path],
) -> None:
    from tools.recording.mcap_read import read_mcap

    result, d = twin_run
    c = read_mcap(d / "id.mcap")
    assert c.complete
    assert len(c.topic("/joint_states")) > 0.9 * result.plan.duration_s * 1000
    (summary,) = c.topic("/trial/summary")
    names = [p["name"] for p in summary.data["result"]["base_parameters"]]
    assert names == list(result.plan.base.names)
    assert (d / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cfg = load_config(d / "identified.toml")  # the schema validates the overlay
    assert cfg.model.links is not None and cfg.model.coulomb_nm is not None
    assert cfg.drives[0].comm_timeout_ms == 5000  # the configuration it ran with, kept


def _trial(cfg: SeekerConfig) -> dict[str, object]:
    r = run_trial(
        TrialRequest(
            "optimal",
            CoinOnPath(0.3),
            Pacing.LOCKSTEP,
            cfg,
            seed=1,
            twin=True,
            sim_model=MODEL_ERROR,
        )
    )
    return r.to_json_dict()


def test_the_identified_model_tracks_at_least_three_times_better(
    twin_run: tuple[IdentifyResult, Path], lenient: Path
) -> None:
    _, d = twin_run
    nominal = _trial(load_config(lenient))
    identified = _trial(load_config(d / "identified.toml"))
    print("nominal", json.dumps(nominal), "identified", json.dumps(identified))  # BENCHMARKS
    assert nominal["found"] and identified["found"]
    rms_nominal = float(nominal["rms_tracking_error_m"])  # type: ignore[arg-type]
    rms_identified = float(identified["rms_tracking_error_m"])  # type: ignore[arg-type]
    assert rms_identified <= rms_nominal / 3.0, (rms_nominal, rms_identified)


def _cli(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "identify", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def wrong_sim(lenient: Path) -> Iterator[BusSpec]:
    """`seeker sim --mass-scale 1.5 --friction-scale 3` serving socketcand."""
    extra = ("--mass-scale", str(MODEL_ERROR[0]), "--friction-scale", str(MODEL_ERROR[1]))
    with embedded_simulator(load_config(lenient), str(lenient), extra_args=extra) as spec:
        yield spec


def test_over_the_wire_identifies_the_true_base_parameters_within_3_percent(
    wrong_sim: BusSpec, tmp_path: Path, lenient: Path
) -> None:
    from control.identification import base_parameters

    port = str(wrong_sim.kwargs["port"])
    model = tmp_path / "m.toml"
    p = _cli(
        "-i", "socketcand", "--port", port, "--config", str(lenient), "--json",
        "--model-out", str(model),
    )  # fmt: skip
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    d = json.loads(out)
    names = [b["name"] for b in d["base_parameters"]]
    robot = load_robot(CFG)
    base = base_parameters(robot.model, robot.coulomb_smoothing_rad_s)
    assert names == list(base.names)
    print("residual", d["residual_rms_nm"], "rows", d["rows_fitted"], "of", d["samples"])
    values = np.array([b["value"] for b in d["base_parameters"]])
    stderr = np.array([b["stderr"] for b in d["base_parameters"]])
    _assert_within_3_percent(names, values, stderr, _true_base(base))
    assert load_config(model).model.links is not None


def test_ctrl_c_mid_excitation_disables_the_drives_and_leaves_a_readable_file(
    wrong_sim: BusSpec, tmp_path: Path, lenient: Path
) -> None:
    from tools.recording.mcap_read import read_mcap

    port = str(wrong_sim.kwargs["port"])
    mcap = tmp_path / "interrupted.mcap"
    model = tmp_path / "never.toml"
    bus = open_bus(wrong_sim)
    log = BusLog()
    notifier = can.Notifier(bus, [log], 0.05)
    try:
        p = _cli(
            "-i", "socketcand", "--port", port, "--config", str(lenient),
            "--out", str(mcap), "--model-out", str(model),
        )  # fmt: skip
        deadline = time.monotonic() + 120
        torque_cob = CFG.drives[0].rpdo_torque.cob_id  # type: ignore[union-attr]
        while time.monotonic() < deadline and p.poll() is None:
            if log.counts.get(torque_cob, 0) > 2000:  # two seconds into the excitation
                break
            time.sleep(0.01)
        assert p.poll() is None, "the identification ended before it could be interrupted"
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        notifier.stop()
        bus.shutdown()
    assert p.returncode == 130, err
    assert _disabled(log)
    _assert_arm_stops(wrong_sim)
    c = read_mcap(mcap)  # finalised: reads without recovery
    assert c.complete and len(c.topic("/joint_states")) > 1000
    assert any("drives disabled" in m.data["message"] for m in c.topic("/log"))
    assert not model.exists()  # no fit of a broken-off excitation


def test_narrow_joint_limits_are_refused_in_one_line_before_any_bus_opens(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import tools.trial.identify as identify
    from tools.cli import main

    def no_bus(*args: object, **kwargs: object) -> None:
        raise AssertionError("a bus was opened")

    monkeypatch.setattr(identify, "connect_trial_bus", no_bus)
    q0 = load_robot(CFG).ik(*CFG.path.start_m, CFG.arm.elbow_sign)
    narrow = tmp_path / "narrow.toml"
    narrow.write_text(
        "[arm]\njoint_limits_rad = "
        f"[[{q0[0] - 0.15}, {q0[0] + 0.15}], [{q0[1] - 0.15}, {q0[1] + 0.15}]]\n",
        encoding="utf-8",
    )
    mcap = tmp_path / "never.mcap"
    code = main(["identify", "--config", str(narrow), "--twin", "--out", str(mcap)])
    out, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and "joint limits" in err and "arm.joint_limits_rad" in err
    assert not mcap.exists() and not out
