"""The virtual inductive proximity sensor at the tool (node 3, CiA 401-style digital input).

Model:

- The measured distance is from the sensor axis (the tool frame origin, ``Robot.tool_position``)
  to the **centre** of the coin (a 26.5 mm disc), in the plane [m], plus optional Gaussian
  noise (``SimControlConfig.sensor_noise_m``, seeded RNG: reproducible chatter).
- Comparator with hysteresis: switches ON when the distance drops below the switching
  distance ``SensorConfig.sensing_radius_m`` (15 mm), OFF when it rises above
  ``sensing_radius_m + hysteresis_m``.
- It is evaluated after every physics substep; the crossing time is interpolated linearly
  between substeps, so edge times are accurate to far better than a substep.
- The output follows the comparator after the switching delay ``switching_delay_s``
  (0.5 ms, a pure delay; a comparator pulse shorter than the delay still shows).
- On each output edge the sensor sends its event-driven TPDO (``drivers.sensor_io``): the
  input byte and the device time of the edge [µs] = simulated time (SYNC count x period).
  Frames go out at the first SYNC at or after the edge time (the simulator computes a
  period's physics at its start; releasing them later would be acausal), before that SYNC's
  drive TPDOs. Only in NMT OPERATIONAL; SDO 0x6000:01 and 0x2100 always read the present
  values.

Fault injection (simulation-control node): ``miss`` (the comparator never switches on),
:meth:`InductiveSensor.false_trigger` (an output pulse of ``FALSE_TRIGGER_PULSE_NS`` now).
"""

from __future__ import annotations

import bisect
import logging
import math
import random
from dataclasses import replace

import canopen
import numpy as np
from canopen.objectdictionary import ObjectDictionary

from drivers.cia402 import Obj
from drivers.config import SensorConfig
from drivers.errors import ConfigError
from drivers.nmt import NmtState
from drivers.robot import Robot
from drivers.sensor_io import TIME_WRAP_US, DetectionCodec
from sim.node import SendFn, SimNode

log = logging.getLogger(__name__)

#: width of an injected false trigger [ns]
FALSE_TRIGGER_PULSE_NS = 2_000_000
#: the coin of the experiment: diameter [m] (the sensor measures to its centre)
COIN_DIAMETER_M = 0.0265


class InductiveSensor(SimNode):
    """The sensor node (see the module docstring)."""

    def __init__(
        self,
        cfg: SensorConfig,
        robot: Robot,
        od: ObjectDictionary,
        network: canopen.Network,
        send: SendFn,
        *,
        seed: int = 0,
        noise_m: float = 0.0,
    ) -> None:
        super().__init__(
            cfg.node_id, od, network, send, identity=cfg.identity, heartbeat_ms=cfg.heartbeat_ms
        )
        self.cfg = cfg
        self.robot = robot
        self.codec = DetectionCodec.from_config(cfg)
        self._on_m = cfg.sensing_radius_m
        self._off_m = cfg.sensing_radius_m + cfg.hysteresis_m
        self._delay_ns = round(cfg.switching_delay_s * 1e9)
        self._seed = seed
        self._rng = random.Random(seed)
        self.noise_m = noise_m
        self.coin_m: tuple[float, float] | None = None
        self.miss = False
        self.comparator = False
        self.output = False
        self.last_edge_ns = 0
        self.distance_m = math.inf
        self._d_prev = math.inf
        self._t_prev_ns = 0
        self._period_start_ns = 0
        self._pending: list[tuple[int, bool]] = []  # sorted by time
        self._repeats_left = 0  # SYNCs at which the last edge's frame is sent again
        self.on_reset_application()
        #: every output edge (time [ns], state), for tests and the sim-control node
        self.edges: list[tuple[int, bool]] = []

    # ---- lifecycle

    def on_reset_application(self) -> None:
        self.comparator = False
        self.output = False
        self.last_edge_ns = 0
        self._d_prev = math.inf
        self._pending.clear()
        self._repeats_left = 0

    def on_reset_communication(self) -> None:
        self.store_identity_and_pdos(((self.cfg.tpdo_input, False),))
        self.codec = DetectionCodec.from_config(self.cfg)
        self.pdo_dirty = False

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        if new is NmtState.OPERATIONAL and self.pdo_dirty:
            self.pdo_dirty = False
            tpdos = self.pdos_from_store(False)
            try:
                if len(tpdos) != 1:
                    raise ConfigError("sensor TPDO", len(tpdos), "exactly one valid TPDO")
                self.codec = DetectionCodec.from_config(replace(self.cfg, tpdo_input=tpdos[0]))
            except ConfigError as exc:
                log.warning("sensor keeps its previous TPDO: %s", exc)

    def mappable(self, index: int, is_rpdo: bool) -> bool:
        return not is_rpdo and index in (Obj.DIGITAL_INPUTS_8, Obj.DETECTION_TIME_US)

    def read_object(self, index: int, subindex: int) -> int | float | bytes | None:
        if index == Obj.DIGITAL_INPUTS_8 and subindex == 1:
            level = self.output == self.cfg.active_high
            return (1 << self.cfg.input_bit) if level else 0
        if index == Obj.DETECTION_TIME_US:
            return (self.last_edge_ns // 1000) % TIME_WRAP_US
        return None

    # ---- the world

    def place_coin(self, coin_m: tuple[float, float] | None) -> None:
        """Put the coin centre at (x, y) [m], or remove it (None)."""
        self.coin_m = coin_m
        self.forget_history()

    def forget_history(self) -> None:
        """The world jumped (coin placed, arm teleported): do not interpolate across it."""
        self._d_prev = math.inf

    def reseed(self, seed: int) -> None:
        self._rng = random.Random(seed)

    def distance_at(self, q: tuple[float, float] | np.ndarray) -> float:
        """True distance [m] from the sensor axis to the coin centre at joint angles q."""
        if self.coin_m is None:
            return math.inf
        x, y = self.robot.tool_position(q)
        return math.hypot(x - self.coin_m[0], y - self.coin_m[1])

    # ---- evaluation (inside the physics step)

    def begin_period(self, t0_ns: int) -> None:
        """The physics step about to run starts at bus time t0 [ns]."""
        self._period_start_ns = t0_ns

    def observe(self, t_s: float, q: np.ndarray) -> None:
        """ArmSim observer: evaluate at t_s [s] into the period with joint angles q [rad]."""
        t_ns = self._period_start_ns + round(t_s * 1e9)
        coin = self.coin_m
        if coin is None:
            d = math.inf
        else:  # distance_at(q), inlined (the same operations: 4 calls per period)
            l1, l2 = self.robot.link_lengths_m
            q1 = float(q[0])
            q12 = q1 + float(q[1])
            d = math.hypot(
                l1 * math.cos(q1) + l2 * math.cos(q12) - coin[0],
                l1 * math.sin(q1) + l2 * math.sin(q12) - coin[1],
            )
        self.distance_m = d
        if self.noise_m > 0.0 and math.isfinite(d):
            d += self._rng.gauss(0.0, self.noise_m)
        d_prev, t_prev = self._d_prev, self._t_prev_ns
        self._d_prev, self._t_prev_ns = d, t_ns
        if self.comparator:
            if d > self._off_m:
                self._flip(False, self._crossing_ns(d_prev, d, t_prev, t_ns, self._off_m))
        elif d < self._on_m and not self.miss:
            self._flip(True, self._crossing_ns(d_prev, d, t_prev, t_ns, self._on_m))

    @staticmethod
    def _crossing_ns(d0: float, d1: float, t0_ns: int, t1_ns: int, threshold: float) -> int:
        if not math.isfinite(d0) or d0 == d1:
            return t1_ns
        frac = (d0 - threshold) / (d0 - d1)
        frac = 0.0 if frac < 0.0 else (1.0 if frac > 1.0 else frac)
        return t0_ns + round(frac * (t1_ns - t0_ns))

    def _flip(self, state: bool, t_ns: int) -> None:
        self.comparator = state
        bisect.insort(self._pending, (t_ns + self._delay_ns, state))

    def false_trigger(self, now_ns: int) -> None:
        """Inject a spurious output pulse starting now."""
        bisect.insort(self._pending, (now_ns, True))
        bisect.insort(self._pending, (now_ns + FALSE_TRIGGER_PULSE_NS, self.comparator))

    def release_edges(self, now_ns: int) -> None:
        """Emit the output edges whose time has come (called at every SYNC, time now)."""
        pending = self._pending
        sent = False
        while pending and pending[0][0] <= now_ns:
            t_ns, state = pending.pop(0)
            if state == self.output:
                continue
            self.output = state
            self.last_edge_ns = t_ns
            self.edges.append((t_ns, state))
            self._repeats_left = self.cfg.edge_repeats
            if self.operational:
                self.send(self.codec.cob_id, self.codec.encode(state, t_ns // 1000))
                sent = True
        if not sent and self._repeats_left:
            # the last edge's frame again, unchanged (cfg.edge_repeats)
            self._repeats_left -= 1
            if self.operational:
                self.send(
                    self.codec.cob_id, self.codec.encode(self.output, self.last_edge_ns // 1000)
                )
