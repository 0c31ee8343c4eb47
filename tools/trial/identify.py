"""One identification run: plan the excitation, run it like a trial, fit, write the overlay.

:func:`run_identification` plans and checks the excitation
(:func:`control.excitation.plan_identification`: refused before any bus is opened), then
reuses the trial's pieces: the bus (embedded simulator over the wire, the twin, or the
given bus: :func:`tools.trial.runner.open_trial_bus`), the arm brought to the start pose
(the simulation-control node, or the operator on real hardware), the MCAP recorder
(:func:`tools.trial.runner.open_recording`), bring-up, the control loop with the existing
computed-torque controller and safety monitor, shutdown (:func:`control.trial.run_loop`).
While the loop runs, :class:`SampleSink` keeps the measured positions and the commanded
torques of every excitation cycle in preallocated arrays (O(1), never blocks). Once the
excitation has run to its end the fit (:func:`control.identification.fit_samples`) gives the
base parameters; :func:`model_overlay` turns them into a physically consistent ``[model]``
table appended to the configuration, validated by loading it back.
"""

from __future__ import annotations

import contextlib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.actuator import actuator_for
from control.coins import CoinOnPath
from control.excitation import EXCITATION_LABEL, IdentificationPlan, plan_identification
from control.identification import (
    CST_DELAY_PERIODS,
    FitResult,
    PhysicalModel,
    fit_samples,
    physical_model,
    standard_parameters,
)
from control.loop import LoopOutcome, Pacing
from control.safety import StopReason
from control.telemetry import CycleRecord, NullSink
from control.trial import loop_for, run_loop
from drivers.bus import BusSpec
from drivers.config import SeekerConfig
from drivers.errors import ConfigError, TrialError
from drivers.robot import Robot, load_robot
from drivers.validation import load_config, validate
from sim.sim_control import SimControlClient
from tools.trial.runner import Prompt, TrialRequest, connect_trial_bus, open_recording


@dataclass(frozen=True)
class IdentifyRequest:
    """What to run: as :class:`tools.trial.runner.TrialRequest` (bus None: the embedded
    simulator; twin: in-process; sim_model: its known model error), plus where the
    configuration overlay goes (model_out) and the measured-against-predicted plot (plot)."""

    config: SeekerConfig = field(default_factory=SeekerConfig)
    bus: BusSpec | None = None
    out_path: str | None = None
    model_out: str | None = None
    plot_path: str | None = None
    pace: Pacing = Pacing.LOCKSTEP
    seed: int = 0
    twin: bool = False
    sim_model: tuple[float, float] = (1.0, 1.0)
    sim_config_path: str | None = None

    def session(self) -> TrialRequest:
        """The trial request whose bus, simulator and recording this run shares."""
        return TrialRequest(
            policy=EXCITATION_LABEL,
            coin=CoinOnPath(0.0),  # no coin: the session only opens the bus and records
            pace=self.pace,
            config=self.config,
            bus=self.bus,
            out_path=self.out_path,
            seed=self.seed,
            twin=self.twin,
            sim_model=self.sim_model,
            sim_config_path=self.sim_config_path,
            tool="identify",
        )


class SampleSink(NullSink):
    """Keeps q [rad] and the commanded and actual torques [N·m] of every cycle the reference
    is in its excitation (phase "search"), in arrays preallocated for ``capacity`` cycles;
    the other telemetry is discarded (a :class:`~control.telemetry.TelemetrySink`, O(1) per
    call, never blocks)."""

    def __init__(self, capacity: int) -> None:
        self.q_rad = np.zeros((capacity, 2))
        self.tau_cmd_nm = np.zeros((capacity, 2))
        self.tau_meas_nm = np.zeros((capacity, 2))
        self.count = 0
        self.dropped = 0

    def cycle(self, rec: CycleRecord) -> None:
        if rec.phase != "search":
            return
        n = self.count
        if n >= self.q_rad.shape[0]:
            self.dropped += 1
            return
        self.q_rad[n, 0] = rec.q1_rad
        self.q_rad[n, 1] = rec.q2_rad
        self.tau_cmd_nm[n, 0] = rec.tau1_cmd_nm
        self.tau_cmd_nm[n, 1] = rec.tau2_cmd_nm
        self.tau_meas_nm[n, 0] = rec.tau1_meas_nm
        self.tau_meas_nm[n, 1] = rec.tau2_meas_nm
        self.count = n + 1


@dataclass
class IdentifyResult:
    """The outcome of one identification run."""

    plan: IdentificationPlan
    outcome: LoopOutcome
    fit: FitResult | None
    physical: PhysicalModel | None
    model_out: str | None
    recording_error: str | None = None
    #: why no fit was made (the excitation did not run to its end), else None
    no_fit_reason: str | None = None

    @property
    def completed(self) -> bool:
        return self.fit is not None

    @property
    def exit_code(self) -> int:
        if self.outcome.reason is StopReason.INTERRUPTED:
            return self.outcome.reason.exit_code
        if self.fit is None:
            return 1
        return 3 if self.recording_error else 0

    def to_json_dict(self) -> dict[str, Any]:
        plan = self.plan
        d: dict[str, Any] = {
            "identified": self.fit is not None,
            "stop_reason": self.outcome.reason.value,
            "stop_message": self.outcome.message,
            "excitation_s": plan.duration_s,
            "design_condition": plan.design.condition,
            "cycles": self.outcome.cycles,
            "max_tracking_error_m": self.outcome.max_tracking_error_m,
            "rms_tracking_error_m": self.outcome.rms_tracking_error_m,
            "model_out": self.model_out,
            "recording_error": self.recording_error,
            "no_fit_reason": self.no_fit_reason,
        }
        if self.fit is not None:
            f = self.fit
            d["condition"] = f.condition
            d["residual_rms_nm"] = list(f.residual_rms_nm)
            d["samples"] = f.samples
            d["rows_fitted"] = f.rows_fitted
            d["base_parameters"] = [
                {"name": n, "value": float(v), "stderr": float(e)}
                for n, v, e in zip(plan.base.names, f.beta, f.stderr, strict=True)
            ]
        return d


def _meta(cfg: SeekerConfig, plan: IdentificationPlan, req: IdentifyRequest) -> dict[str, Any]:
    return {
        "policy": EXCITATION_LABEL,
        "coin_s_m": 0.0,
        "coin_xy_m": list(plan.start_xy_m),
        "path_points_m": plan.reference.points_m(400).tolist(),
        "sensing_radius_m": cfg.sensor.sensing_radius_m,
        "pace": req.pace.value,
        "dry_run": False,
        "excitation": {
            "q0_rad": list(plan.start_q_rad),
            "base_frequency_hz": plan.design.excitation.base_frequency_hz,
            "a_rad_s": plan.design.excitation.a_rad_s.tolist(),
            "b_rad_s": plan.design.excitation.b_rad_s.tolist(),
            "periods": plan.design.excitation.periods,
            "condition": plan.design.condition,
        },
    }


def _prompt_operator(plan: IdentificationPlan, prompt: Prompt) -> None:
    q1, q2 = plan.start_q_rad
    x0, y0, x1, y1 = plan.motion_box_m
    prompt(
        f"Real hardware: bring the arm to q = ({q1:.4f}, {q2:.4f}) rad and clear the box "
        f"x {x0:.3f}..{x1:.3f} m, y {y0:.3f}..{y1:.3f} m (plus the workspace margin) for a "
        f"{plan.duration_s:g} s excitation; press Enter to start"
    )


def run_identification(
    req: IdentifyRequest,
    *,
    config_path: str | None = None,
    prompt: Prompt | None = None,
) -> IdentifyResult:
    """Plan (refusing before anything opens), run, fit and write (module docstring)."""
    cfg = validate(req.config)
    robot = load_robot(cfg)
    plan = plan_identification(cfg, robot)
    session = req.session()
    sim_cfg, sim_config_path = cfg, config_path
    if req.sim_config_path is not None:
        sim_cfg, sim_config_path = load_config(req.sim_config_path), req.sim_config_path
    period_s = cfg.control.period_ns / 1e9
    samples = SampleSink(int(plan.duration_s / period_s) + 16)
    with contextlib.ExitStack() as stack:
        bus, network = connect_trial_bus(stack, cfg, session, sim_cfg, sim_config_path)
        before_enable = None
        if cfg.sim_control.node_id:
            simctl = SimControlClient(network, cfg.sim_control.node_id)
            simctl.declare_pacing(req.pace is Pacing.LOCKSTEP)  # as a trial does
            simctl.reset_arm(*plan.start_q_rad)
        elif prompt is not None:
            ask = prompt

            def before_enable() -> None:
                _prompt_operator(plan, ask)

        else:
            raise ConfigError(
                "sim_control.node_id",
                0,
                "real hardware needs an operator prompt: run it from `seeker identify`",
            )
        recorder, out = open_recording(stack, cfg, session, _meta(cfg, plan, req), samples)
        assert out is not None
        loop = loop_for(
            cfg, robot, bus, plan.reference, plan.motion_box_m, req.pace, out, actuator_for(False)
        )
        outcome = run_loop(cfg, bus, loop, req.pace, network, before_enable)
        result = _fit(cfg, robot, plan, outcome, samples, req, config_path)
        if recorder is not None:
            recorder.summary(outcome.cycles * cfg.control.period_ns, result.to_json_dict())
            stats = recorder.close()
            result.recording_error = stats.error
        return result
    raise AssertionError("unreachable")  # pragma: no cover


def torque_delay_periods(cfg: SeekerConfig) -> tuple[float, float]:
    """Commanded to acting torque, per joint [periods]: the CST one-cycle delay (and half a
    period of hold) plus the drive's current-loop time constant ``current_loop_tau_s``."""
    period_s = cfg.control.period_ns / 1e9
    d0, d1 = cfg.drives
    return (
        CST_DELAY_PERIODS + d0.current_loop_tau_s / period_s,
        CST_DELAY_PERIODS + d1.current_loop_tau_s / period_s,
    )


def _fit(
    cfg: SeekerConfig,
    robot: Robot,
    plan: IdentificationPlan,
    outcome: LoopOutcome,
    samples: SampleSink,
    req: IdentifyRequest,
    config_path: str | None,
) -> IdentifyResult:
    """The fit of a complete excitation, its physical model, the overlay and the plot."""
    if not (outcome.reason is StopReason.NOT_FOUND and plan.reference.search_finished):
        why = f"the excitation did not run to its end ({outcome.reason.value}: {outcome.message})"
        return IdentifyResult(plan, outcome, None, None, None, no_fit_reason=why)
    idf = cfg.identify
    n = samples.count
    fit = fit_samples(
        robot.model,
        plan.base,
        samples.q_rad[:n],
        samples.tau_cmd_nm[:n],
        cfg.control.period_ns / 1e9,
        robot.coulomb_smoothing_rad_s,
        cutoff_hz=idf.filter_cutoff_hz,
        trim_s=idf.trim_s,
        min_speed_rad_s=idf.min_speed_rad_s,
        delay_periods=torque_delay_periods(cfg),
    )
    physical = physical_model(robot.model, plan.base, fit.beta)
    model_out = None
    if req.model_out is not None:
        model_out = write_overlay(req.model_out, config_path, cfg, plan, fit, physical)
    if req.plot_path is not None:
        plot_fit(req.plot_path, fit, cfg.control.period_ns / 1e9)
    return IdentifyResult(plan, outcome, fit, physical, model_out)


# --------------------------------------------------------------------------- the overlay


def _num(x: float) -> str:
    return repr(float(x))


def _pair(values: tuple[float, ...] | list[float]) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def model_table(plan: IdentificationPlan, fit: FitResult, physical: PhysicalModel) -> str:
    """The ``[model]`` table (with the fit as comments) of an identified model."""
    lines = [
        "# ---- written by `seeker identify`: the controller's identified dynamic model",
        f"# fit: {fit.samples} samples, condition number {fit.condition:.4g}, residual torque "
        f"RMS {fit.residual_rms_nm[0]:.4g} / {fit.residual_rms_nm[1]:.4g} N·m (shoulder / elbow)",
        "# base parameters (value ± standard error):",
    ]
    for name, v, e in zip(plan.base.names, fit.beta, fit.stderr, strict=True):
        lines.append(f"#   {name} = {v:.6g} ± {e:.2g}")
    lines += [
        "# the full set below reproduces them exactly; the moments a planar arm cannot show",
        "# are the URDF's (raised where physical consistency needs it)",
        "[model]",
        f"armature_kgm2 = {_pair(physical.armature_kgm2)}",
        f"viscous_nms_per_rad = {_pair(physical.viscous_nms_per_rad)}",
        f"coulomb_nm = {_pair(physical.coulomb_nm)}",
    ]
    for j in range(2):
        lines += [
            "",
            "[[model.links]]",
            f"mass_kg = {_num(physical.mass_kg[j])}",
            f"com_m = {_pair(physical.com_m[j])}",
            f"inertia_kgm2 = {_pair(physical.inertia_kgm2[j])}",
        ]
    return "\n".join(lines) + "\n"


_TABLE = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\"]+)\s*\]\]?")


def _without_model(text: str) -> str:
    """The TOML text without its ``[model]`` tables (a previous identification's)."""
    out, skip = [], False
    for line in text.splitlines():
        m = _TABLE.match(line)
        if m:
            skip = m.group(1) == "model" or m.group(1).startswith("model.")
        if not skip:
            out.append(line)
    return "\n".join(out).rstrip() + "\n"


def write_overlay(
    path: str,
    source: str | None,
    cfg: SeekerConfig,
    plan: IdentificationPlan,
    fit: FitResult,
    phys: PhysicalModel,
) -> str:
    """Write the configuration the run used (its file's text, relative paths resolved
    against the new file's directory) plus the identified ``[model]`` to ``path``, and load it
    back: the schema validates it like any configuration. Returns the path."""
    base_text = ""
    if source:
        base_text = _without_model(Path(source).read_text(encoding="utf-8-sig"))
    out = Path(path)
    relative_urdf = bool(cfg.arm.urdf) and not Path(cfg.arm.urdf).is_absolute()
    if source and relative_urdf and Path(source).resolve().parent != out.resolve().parent:
        raise ConfigError(
            "--model-out",
            path,
            "a file in the configuration's directory (its arm.urdf is a relative path)",
        )
    text = base_text + ("\n" if base_text else "") + model_table(plan, fit, phys)
    out.write_text(text, encoding="utf-8")
    try:
        load_config(out)
    except ConfigError as exc:
        raise TrialError(f"the written model {path} does not validate: {exc}") from None
    return str(out)


# --------------------------------------------------------------------------- report


#: a base parameter whose relative standard error exceeds this is flagged in the report
POORLY_IDENTIFIED = 0.10


def text_report(result: IdentifyResult) -> str:
    """The human-readable report of a run."""
    plan, o = result.plan, result.outcome
    exc = plan.design.excitation
    lines = [
        f"excitation  {plan.duration_s:g} s Fourier series ({exc.a_rad_s.shape[1]} harmonics, "
        f"{exc.base_frequency_hz:g} Hz), design condition number {plan.design.condition:.4g}",
        "result      the excitation ran to its end"
        if result.completed
        else f"result      {o.reason.value}: {o.message}",
        f"tracking    max {o.max_tracking_error_m * 1000:.2f} mm, "
        f"RMS {o.rms_tracking_error_m * 1000:.3f} mm",
    ]
    if result.fit is None:
        lines.append(f"no fit      {result.no_fit_reason}")
        return "\n".join(lines)
    f = result.fit
    lines += [
        f"fit         {f.rows_fitted} joint torques of {f.samples} samples; measured torque: "
        "the commanded torque delayed by the CST cycle and the current loop",
        f"condition   {f.condition:.4g}",
        f"residual    RMS {f.residual_rms_nm[0]:.4f} N·m shoulder, "
        f"{f.residual_rms_nm[1]:.4f} N·m elbow",
        "base parameters (value ± standard error):",
    ]
    for name, v, e in zip(plan.base.names, f.beta, f.stderr, strict=True):
        rel = abs(e / v) if v else math.inf
        poor = "  (poorly identified)" if rel > POORLY_IDENTIFIED else ""
        lines.append(f"  {v:12.6g} ± {e:8.2g} ({rel:6.2%})  {name}{poor}")
    if result.model_out:
        lines.append(f"model       {result.model_out} (seeker trial --config {result.model_out})")
    return "\n".join(lines)


def plot_fit(path: str, fit: FitResult, period_s: float) -> None:
    """Measured against predicted joint torques over time (PNG/PDF by the file name)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(fit.samples) * period_s
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
    for j, name in enumerate(("shoulder", "elbow")):
        ax = axes[j]
        ax.plot(t, fit.tau_measured_nm[:, j], label="measured (commanded, delayed)", lw=1.2)
        ax.plot(t, fit.tau_predicted_nm[:, j], "--", label="predicted (identified model)", lw=1.0)
        ax.set_ylabel(f"{name} torque [N·m]")
        ax.set_title(f"{name}: residual RMS {fit.residual_rms_nm[j]:.4f} N·m", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("time in the fitted excitation [s]")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def true_base_parameters(
    cfg: SeekerConfig, plan: IdentificationPlan, mass_scale: float, friction_scale: float
) -> np.ndarray:
    """The base parameters of the simulator's true arm (the URDF perturbed as ``seeker sim
    --mass-scale --friction-scale`` does): what an identification should find."""
    true = load_robot(cfg, mass_scale=mass_scale, friction_scale=friction_scale, identified=False)
    return plan.base.of(standard_parameters(true.model))
