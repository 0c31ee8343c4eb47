"""One complete trial: simulator (when none is given), coin placement, controller, result.

:func:`run_trial` composes the layers: it validates and plans the trial
(:func:`control.trial.plan_trial`, refusing bad input before anything moves), starts the
embedded simulator in a subprocess on a free port when the request names no bus, places the
coin and resets the arm to the path start through the simulation-control node (or asks the
operator on real hardware, ``sim_control.node_id = 0``), records to MCAP when asked, runs the
controller (:func:`control.trial.run_controller`) and reads the true final distance to the
coin back from the simulator. The simulator subprocess is stopped on every exit path.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import math
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import canopen

from control.actuator import actuator_for
from control.coins import Coin
from control.loop import LoopOutcome, Pacing
from control.safety import StopReason, judge_final_error
from control.telemetry import LocateRecord, LogLevel, TelemetrySink
from control.trial import TrialPlan, plan_trial, run_controller
from drivers.bus import BusSpec, open_bus, socketcand_spec
from drivers.cia301 import connect_network, release_network, resume_network
from drivers.config import SeekerConfig
from drivers.errors import BusError, ConfigError, DeviceError
from drivers.foreign import GuardedBus, guard_bus, listen_for_master
from drivers.link import bus_failures
from drivers.robot import load_robot
from drivers.validation import load_config, validate
from sim.sim_control import SimControlClient
from sim.simulator import FrameLoss
from tools.recording.recorder import Publisher, install_signal_finaliser, open_recorder
from tools.trial.twin import open_twin

#: how long the embedded simulator may take to print its ready line [s]
SIM_START_TIMEOUT_S = 60.0
#: exit code of a trial that completed but whose MCAP recording failed (e.g. a full disk)
RECORDING_FAILED_EXIT = 3

Prompt = Callable[[str], None]


@dataclass(frozen=True)
class TrialRequest:
    """What to run.

    bus: None starts an embedded simulator subprocess on a free port (stopped afterwards).
    out_path: MCAP file to record, or None. seed: passed to the embedded simulator.
    sim_args: extra command-line arguments for the embedded simulator (fault tests).
    sim_config_path: the embedded simulator's own TOML configuration (what the simulated
    hardware is: other identities, encoders, node ids); None = the trial's configuration
    file. Only with the embedded simulator (bus None).
    coin: where the coin is (:class:`control.coins.CoinOnPath` on a line,
    :class:`control.coins.CoinInPlane` on a raster, whichever the configuration's search
    takes; an area trial's result has coin_s_m = its predicted detection arc length).
    twin: with no bus, run the simulator in this process and thread (:mod:`tools.trial.twin`)
    instead of a ``seeker sim`` subprocess over socketcand: the same frames and result,
    several times faster, no process started. frame_loss: a seeded frame-loss fault of the
    twin from the first commanded torque (:class:`sim.simulator.FrameLoss`). sim_model: the
    embedded simulator's known model error (``seeker sim --mass-scale --friction-scale``).
    """

    policy: str
    coin: Coin
    pace: Pacing = Pacing.LOCKSTEP
    config: SeekerConfig = field(default_factory=SeekerConfig)
    bus: BusSpec | None = None
    out_path: str | None = None
    dry_run: bool = False
    seed: int = 0
    sim_args: tuple[str, ...] = ()
    sim_config_path: str | None = None
    twin: bool = False
    frame_loss: FrameLoss | None = None
    #: the embedded simulator's (wire or twin) model error: (mass scale, friction scale)
    sim_model: tuple[float, float] = (1.0, 1.0)
    #: the seeker command running it (its one-line messages name it)
    tool: str = "trial"

    def model_args(self) -> tuple[str, ...]:
        """``seeker sim``'s options for :attr:`sim_model` (none when nominal)."""
        if self.sim_model == (1.0, 1.0):
            return ()
        mass, friction = self.sim_model
        return ("--mass-scale", repr(mass), "--friction-scale", repr(friction))


@dataclass
class TrialResult:
    """The outcome of one trial (``to_json_dict`` is ``seeker trial --json``)."""

    policy: str
    coin_s_m: float
    pace: str
    found: bool
    detect_time_s: float | None
    total_time_s: float
    predicted_total_time_s: float
    predicted_detect_time_s: float
    final_error_m: float | None
    coin_estimate_m: float | None
    max_tracking_error_m: float
    cycles: int
    deadline_misses: int
    stop_reason: StopReason
    stop_message: str
    runout_m: float
    stats_us: dict[str, float]
    rt_features: tuple[str, ...]
    dry_run: bool
    #: RMS of the task-space tracking error over the trial [m]
    rms_tracking_error_m: float = math.nan
    recorder_dropped: int = 0
    #: "<file>: <error>" when writing the MCAP file failed (e.g. a full disk), else None
    recording_error: str | None = None
    #: the plan's own fields of the result (an area plan: the coin's point)
    plan_fields: dict[str, Any] = field(default_factory=dict)
    outcome: LoopOutcome | None = field(default=None, repr=False, compare=False)
    #: what was run (the result printer asks it about the search)
    plan: TrialPlan | None = field(default=None, repr=False, compare=False)

    @property
    def exit_code(self) -> int:
        """The stop reason's code; a completed trial whose recording failed exits 3."""
        code = self.stop_reason.exit_code
        return RECORDING_FAILED_EXIT if code == 0 and self.recording_error else code

    def to_json_dict(self) -> dict[str, Any]:
        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "policy": self.policy,
            "coin_s_m": self.coin_s_m,
            "pace": self.pace,
            "found": self.found,
            "detect_time_s": num(self.detect_time_s),
            "total_time_s": num(self.total_time_s),
            "predicted_total_time_s": num(self.predicted_total_time_s),
            "predicted_detect_time_s": num(self.predicted_detect_time_s),
            "final_error_m": num(self.final_error_m),
            "coin_estimate_m": num(self.coin_estimate_m),
            "max_tracking_error_m": num(self.max_tracking_error_m),
            "rms_tracking_error_m": num(self.rms_tracking_error_m),
            "cycles": self.cycles,
            "deadline_misses": self.deadline_misses,
            "stop_reason": self.stop_reason.value,
            "stop_message": self.stop_message,
            "runout_m": self.runout_m,
            "dry_run": self.dry_run,
            "recorder_dropped": self.recorder_dropped,
            "recording_error": self.recording_error,
            "rt_features": list(self.rt_features),
            **{k: round(v, 3) for k, v in self.stats_us.items()},
            **self.plan_fields,
        }


# --------------------------------------------------------------------------- simulator


def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def embedded_simulator(
    cfg: SeekerConfig,
    config_path: str | None = None,
    extra_args: tuple[str, ...] = (),
    seed: int = 0,
) -> Iterator[BusSpec]:
    """Run ``seeker sim --port N`` in a subprocess until the context exits; yields its bus."""
    port = free_port()
    cmd = [sys.executable, "-m", "tools.cli", "sim", "--port", str(port), "--seed", str(seed)]
    if config_path:
        cmd += ["--config", config_path]
    cmd += list(extra_args)
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    # stderr to a file (read only when the start fails); stdout is read for the ready line,
    # then drained by a thread so that the simulator can never block on a full pipe
    with tempfile.TemporaryFile(mode="w+") as err_file:
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=err_file,
            text=True,
            env=env,
            start_new_session=True,  # the terminal's Ctrl-C reaches the trial, not the simulator
            preexec_fn=_die_with_parent_hook(),
        )
        try:
            _wait_ready(proc, port, err_file)
            assert proc.stdout is not None
            threading.Thread(target=_drain, args=(proc.stdout,), daemon=True).start()
            yield socketcand_spec(
                "127.0.0.1", port, cfg.bus.channel, bitrate=cfg.bus.bitrate, embedded=True
            )
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5.0)


_PR_SET_PDEATHSIG = 1


def _die_with_parent_hook() -> Callable[[], None]:
    """A preexec hook for the simulator child: SIGTERM when the trial process dies, even by
    SIGKILL (Linux prctl PR_SET_PDEATHSIG; the signal follows the death of the thread that
    forks, so Popen it from the thread that lives as long as the trial). A trial that died
    between fork and prctl is caught by comparing the parent pid. libc is looked up here, in
    the parent."""
    name = ctypes.util.find_library("c")
    libc = ctypes.CDLL(name) if name else None
    parent = os.getpid()

    def hook() -> None:
        if libc is not None:
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the trial is gone already: do not start
            os._exit(1)

    return hook


def _drain(stream: Any) -> None:
    with contextlib.suppress(OSError, ValueError):
        for _ in stream:
            pass


def wait_for_line(
    proc: subprocess.Popen[str], words: tuple[str, ...], timeout_s: float
) -> str | None:
    """Read proc's stdout until a line containing one of ``words`` and return it; None when
    the process exits or closes its stdout first, or timeout_s passes."""
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < end:
            if not sel.select(timeout=0.2):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stdout.readline()
            if not line:
                break
            if any(w in line for w in words):
                return line
    finally:
        sel.close()
    return None


def _wait_ready(proc: subprocess.Popen[str], port: int, err_file: Any) -> None:
    if wait_for_line(proc, ("listening on",), SIM_START_TIMEOUT_S) is not None:
        return
    err = ""
    if proc.poll() is not None:
        err_file.seek(0)
        err = err_file.read()[-2000:]
    raise BusError(
        f"the embedded simulator on port {port} did not start "
        f"(exit {proc.poll()}): {err.strip() or 'no ready line'}"
    )


# --------------------------------------------------------------------------- the trial


def _stage_sim(
    cfg: SeekerConfig, network: canopen.Network, tp: TrialPlan, pace: Pacing
) -> Any:
    """Place the coin and reset the arm through the simulation-control node, and say how
    the trial paces its SYNCs (a lockstep trial on a loaded host does not trip the drives'
    communication watchdog); returns the client (for the final true state)."""
    client = SimControlClient(network, cfg.sim_control.node_id)
    client.declare_pacing(pace is Pacing.LOCKSTEP)
    client.place_coin(*tp.coin_xy_m)
    client.reset_arm(*tp.start_q_rad)
    return client


def _final_error_m(network: canopen.Network, bus: can.BusABC, client: Any) -> float | None:
    """True distance sensor axis → coin [m] from the simulator (notifier restarted briefly)."""
    resume_network(network)
    try:
        d = float(client.true_state().coin_distance_m)
        return d if d >= 0 else None
    except (DeviceError, BusError, can.CanError, OSError):  # e.g. the simulator is gone
        return None
    finally:
        release_network(network)


def _prompt_operator(tp: TrialPlan, prompt: Prompt) -> None:
    x, y = tp.coin_xy_m
    q1, q2 = tp.start_q_rad
    prompt(
        f"Real hardware: place the coin at ({x:.4f}, {y:.4f}) m (path s = {tp.coin_s_m:.4f} m) "
        f"and bring the arm to q = ({q1:.4f}, {q2:.4f}) rad; press Enter to start"
    )


class TeeSink:
    """Hands every telemetry call to two sinks (both must be non-blocking)."""

    def __init__(self, a: TelemetrySink, b: TelemetrySink) -> None:
        self.a = a
        self.b = b

    def can_frame(self, ts_ns: int, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        self.a.can_frame(ts_ns, arbitration_id, data, is_rx)
        self.b.can_frame(ts_ns, arbitration_id, data, is_rx)

    def cycle(self, *args: Any) -> None:
        self.a.cycle(*args)
        self.b.cycle(*args)

    def segments(self, ts_ns: int, phase: str, segments: list[dict[str, float]]) -> None:
        self.a.segments(ts_ns, phase, segments)
        self.b.segments(ts_ns, phase, segments)

    def sensor_edge(self, ts_ns: int, active: bool, device_time_us: int, s_ref_m: float) -> None:
        self.a.sensor_edge(ts_ns, active, device_time_us, s_ref_m)
        self.b.sensor_edge(ts_ns, active, device_time_us, s_ref_m)

    def locate(self, ts_ns: int, rec: LocateRecord) -> None:
        self.a.locate(ts_ns, rec)
        self.b.locate(ts_ns, rec)

    def event(self, ts_ns: int, level: LogLevel, text: str) -> None:
        self.a.event(ts_ns, level, text)
        self.b.event(ts_ns, level, text)

    def summary(self, ts_ns: int, result: dict[str, object]) -> None:
        self.a.summary(ts_ns, result)
        self.b.summary(ts_ns, result)


def trial_meta(cfg: SeekerConfig, tp: TrialPlan, req: TrialRequest) -> dict[str, Any]:
    """The recorder's metadata of a trial (with what the plan shows of itself: an area plan
    its raster densely enough to show every pass and switch-back in Foxglove's 3D panel)."""
    meta: dict[str, Any] = {
        "policy": tp.policy,
        "coin_s_m": tp.coin_s_m,
        "coin_xy_m": list(tp.coin_xy_m),
        "path_points_m": [],
        "sensing_radius_m": cfg.sensor.sensing_radius_m,
        "pace": req.pace.value,
        "dry_run": req.dry_run,
        "predicted_total_time_s": tp.predicted_total_time_s,
        "profile": tp.profile.to_dict(),
    }
    meta.update(tp.search.recording_meta())
    return meta


def run_trial(
    req: TrialRequest,
    *,
    config_path: str | None = None,
    prompt: Prompt | None = None,
    sink: TelemetrySink | None = None,
    live: Publisher | None = None,
) -> TrialResult:
    """Run one trial (see the module docstring). Raises TrialError/ConfigError for bad input
    before anything moves, BusError/DeviceError when the bus or a device fails bring-up.
    ``sink``: an extra telemetry sink (tests); with --out both receive it all. ``live``: the
    live view (``--live``) the recorder's writer thread also publishes every message to."""
    cfg = validate(req.config)
    sim_cfg, sim_config_path = cfg, config_path
    if req.sim_config_path is not None:
        sim_cfg, sim_config_path = _sim_config(req), req.sim_config_path
    robot = load_robot(cfg)
    tp = plan_trial(cfg, robot, req.policy, req.coin)
    with contextlib.ExitStack() as stack:
        bus, network = connect_trial_bus(stack, cfg, req, sim_cfg, sim_config_path)
        client = None
        before_enable = None
        if cfg.sim_control.node_id:
            client = _stage_sim(cfg, network, tp, req.pace)
        elif prompt is not None:
            ask = prompt

            def before_enable() -> None:  # after bring-up's checks, before enabling
                _prompt_operator(tp, ask)

        else:
            raise ConfigError(
                "sim_control.node_id",
                0,
                "real hardware needs an operator prompt: run it from `seeker trial`",
            )
        recorder, out = open_recording(stack, cfg, req, trial_meta(cfg, tp, req), sink, live)
        actuator = actuator_for(req.dry_run)  # the one place a dry run is decided
        outcome = run_controller(
            cfg, robot, bus, tp, req.pace, out, actuator, network, before_enable
        )
        final_error = None
        if client is not None:
            final_error = _final_error_m(network, bus, client)
        result = _result(cfg, tp, req, outcome, final_error)
        if recorder is not None:
            summary = result.to_json_dict()
            recorder.summary(outcome.cycles * cfg.control.period_ns, summary)
            stats = recorder.close()  # finalise now: a write error belongs to the result
            result.recorder_dropped = int(stats.dropped)
            result.recording_error = stats.error
        return result
    raise AssertionError("unreachable")  # pragma: no cover


def open_recording(
    stack: contextlib.ExitStack,
    cfg: SeekerConfig,
    req: TrialRequest,
    meta: dict[str, Any],
    sink: TelemetrySink | None,
    live: Publisher | None = None,
) -> tuple[Any, TelemetrySink | None]:
    """The MCAP recorder of ``req.out_path`` (publishing to the ``live`` view too),
    finalised by ``stack`` and on SIGINT/SIGTERM, and the sink the loop gets: the recorder,
    ``sink`` or both."""
    recorder = None
    if req.out_path or live is not None:
        opened: list[Any] = []  # closed by the stack, registered before the file exists
        stack.callback(lambda: [r.close() for r in opened])
        recorder = open_recorder(
            req.out_path,
            cfg,
            meta,
            live=live,
            opened=opened,
            # a lockstep cycle has no deadline: CPython's switch interval, not the
            # recorder's short one (a GIL handoff every 0.2 ms costs a lockstep trial ~13 %)
            **({"switch_interval_s": None} if req.pace is Pacing.LOCKSTEP else {}),
        )
        if may_handle_signals():
            stack.callback(install_signal_finaliser(recorder))
    out: TelemetrySink | None = sink
    if recorder is not None:
        out = recorder if sink is None else TeeSink(recorder, sink)
    return recorder, out


def connect_trial_bus(
    stack: contextlib.ExitStack,
    cfg: SeekerConfig,
    req: TrialRequest,
    sim_cfg: SeekerConfig,
    sim_config_path: str | None,
) -> tuple[GuardedBus, canopen.Network]:
    """The trial's bus behind the master's own-frame guard (drivers.foreign) and its canopen
    network, once nobody else is mastering it: on a bus it joins, the trial first listens
    ``bus.listen_first_ms`` and refuses (ForeignMasterError, nothing sent) when another
    master is active; its own simulator (twin, subprocess on a private port) has none."""
    bus = guard_bus(open_trial_bus(stack, req, sim_cfg, sim_config_path), cfg)
    # a bus lost at any point (the simulator killed) is one line, not a traceback
    stack.enter_context(bus_failures(bus, "the trial"))
    network = connect_network(bus)  # the notifier's cycle by the kind of bus
    stack.callback(release_network, network)
    listen_for_master(bus, cfg.bus.listen_first_ms if req.bus else 0, f"seeker {req.tool}")
    return bus, network


def may_handle_signals() -> bool:
    """Whether a trial may install signal handlers: only in the main thread of a process
    that does not ignore SIGINT (a campaign's worker processes ignore it: their parent
    decides when they stop; a Dask worker runs trials in threads)."""
    return (
        threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
    )


def open_trial_bus(
    stack: contextlib.ExitStack,
    req: TrialRequest,
    sim_cfg: SeekerConfig,
    sim_config_path: str | None,
) -> can.BusABC:
    """The trial's bus: the request's, an in-process twin (req.twin), or an embedded
    simulator subprocess; closed by ``stack``."""
    if req.frame_loss is not None and (req.bus is not None or not req.twin):
        raise ConfigError(
            "frame_loss", req.frame_loss, "only with the twin (for the wire: run_embedded)"
        )
    if req.bus is None and req.twin:
        if req.sim_args:
            raise ConfigError(
                "sim_args", req.sim_args, "only with the wire's simulator subprocess (not --twin)"
            )

        mass_scale, friction_scale = req.sim_model
        twin = stack.enter_context(
            open_twin(
                sim_cfg,
                seed=req.seed,
                frame_loss=req.frame_loss,
                mass_scale=mass_scale,
                friction_scale=friction_scale,
            )
        )
        return twin.bus
    spec = req.bus
    if spec is None:
        spec = stack.enter_context(
            embedded_simulator(sim_cfg, sim_config_path, req.sim_args + req.model_args(), req.seed)
        )
    bus = open_bus(spec)
    stack.callback(bus.shutdown)
    return bus


def _sim_config(req: TrialRequest) -> SeekerConfig:
    """The embedded simulator's configuration of ``req.sim_config_path`` (ConfigError naming
    --sim-config when it is unreadable or invalid, or when the trial has a bus of its own)."""
    path = req.sim_config_path
    if req.bus is not None:
        raise ConfigError(
            "--sim-config",
            path,
            "only with the embedded simulator: drop the bus options (-i/--port ...) or the "
            "--sim-config",
        )
    try:
        return load_config(path)
    except ConfigError as exc:
        raise ConfigError("--sim-config", path, str(exc)) from None


def _result(
    cfg: SeekerConfig, tp: TrialPlan, req: TrialRequest, o: LoopOutcome, final_error_m: float | None
) -> TrialResult:
    period_s = cfg.control.period_ns / 1e9
    reason, message = judge_final_error(
        o.reason, o.message, final_error_m, cfg.control.found_tolerance_m
    )
    found = reason is StopReason.COMPLETED_FOUND
    end_cycle = o.settle_cycle if o.settle_cycle >= 0 else o.cycles
    return TrialResult(
        policy=tp.policy,
        coin_s_m=tp.coin_s_m,
        pace=req.pace.value,
        found=found,
        detect_time_s=o.detect_cycle * period_s if o.detect_cycle >= 0 else None,
        total_time_s=end_cycle * period_s,
        predicted_total_time_s=tp.predicted_total_time_s,
        predicted_detect_time_s=tp.predicted_detect_time_s,
        final_error_m=final_error_m,
        coin_estimate_m=o.coin_estimate_m if o.detect_cycle >= 0 else None,
        max_tracking_error_m=o.max_tracking_error_m,
        rms_tracking_error_m=o.rms_tracking_error_m,
        cycles=o.cycles,
        deadline_misses=o.deadline_misses,
        stop_reason=reason,
        stop_message=message,
        runout_m=tp.runout_m,
        stats_us=o.stats_us(),
        rt_features=o.rt_features,
        dry_run=req.dry_run,
        plan_fields=tp.search.result_fields(tp.coin_xy_m),
        outcome=o,
        plan=tp,
    )
