"""What a campaign runs: its trials, their coins and policies, and its directory's records.

:func:`plan_campaign` places N coins over the search interval [0, L] (uniform random with a
seed, or a midpoint grid; on a raster, uniform over the rectangle) and a
:class:`CampaignPlan` lists every :class:`TrialSpec` (each policy K times at each coin).
The plan is stored as ``DIR/campaign.json`` (:func:`load_plan` reads it back) and a trial is
finished when its result JSON exists (:func:`is_finished`, :func:`load_results`).
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from control.coins import CoinInPlane, CoinOnPath, random_coins_m
from control.path_setup import RADIUS_OPTIMAL
from drivers.config import SeekerConfig
from drivers.errors import ConfigError, SeekerError
from planner.policies import Policy
from tools.campaign import store

DEFAULT_POLICIES: tuple[str, ...] = ("optimal", "bang-bang", "certainty-equivalence")


class CampaignError(SeekerError):
    """A campaign cannot start (bad options, a DIR from a different campaign, no executor)."""


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a campaign. coin_s_m is the path coordinate of the coin [m]."""

    policy: str
    target_index: int
    repeat: int
    coin_s_m: float
    seed: int
    out_path: str
    config_path: str | None = None
    #: raster campaigns: the coin at a point (x, y) [m] of the rectangle (coin_s_m is NaN)
    coin_xy_m: tuple[float, float] | None = None
    path_kind: str = ""
    #: over the wire (a ``seeker sim`` subprocess on socketcand) instead of the twin
    wire: bool = False

    @property
    def coin(self) -> CoinOnPath | CoinInPlane:
        """The trial's typed coin (control.plans)."""
        if self.coin_xy_m is not None:
            return CoinInPlane(*self.coin_xy_m)
        return CoinOnPath(self.coin_s_m)

    @property
    def trial_id(self) -> str:
        return f"{self.policy}/t{self.target_index:03d}_r{self.repeat:02d}"

    @property
    def mcap_name(self) -> str:
        """The recording relative to the campaign directory."""
        return f"{self.policy}/t{self.target_index:03d}_r{self.repeat:02d}.mcap"

    @property
    def result_path(self) -> str:
        return store.with_suffix(self.out_path, ".json")


RunFn = Callable[[TrialSpec], dict[str, Any]]


def make_targets(n: int, length_m: float, seed: int, grid: bool) -> list[float]:
    """n coin positions in [0, length_m]: a midpoint grid, or uniform random with the seed."""
    if n < 1:
        raise ConfigError("--targets", n, "at least 1 target")
    if grid:
        return [(i + 0.5) * length_m / n for i in range(n)]
    rng = random.Random(seed)
    return [rng.uniform(0.0, length_m) for _ in range(n)]


def parse_policies(text: str) -> tuple[str, ...]:
    """Comma-separated policy names: planner.policies.Policy, or radius-optimal (the planner's
    optimum for the sensing radius and the Ruckig return, control.path_setup.RADIUS_OPTIMAL)."""
    names = tuple(p.strip() for p in text.split(",") if p.strip())
    valid = [p.value for p in Policy] + [RADIUS_OPTIMAL]
    bad = [p for p in names if p not in valid]
    if not names or bad:
        raise ConfigError("--policies", text, f"a comma-separated list of {', '.join(valid)}")
    if len(set(names)) != len(names):
        raise ConfigError("--policies", text, "each policy once")
    return names


@dataclass(frozen=True)
class CampaignPlan:
    """What a campaign runs; stored as DIR/campaign.json."""

    policies: tuple[str, ...]
    targets_m: tuple[float, ...]
    repeats: int
    seed: int
    grid: bool
    config_path: str | None = None
    #: raster campaigns: the coins (x, y) [m] (targets_m is empty) and the path kind
    coins_xy_m: tuple[tuple[float, float], ...] = ()
    path_kind: str = ""

    def specs(self, out_dir: str | Path) -> list[TrialSpec]:
        out: list[TrialSpec] = []
        coins: list[tuple[float, tuple[float, float] | None]] = (
            [(math.nan, c) for c in self.coins_xy_m]
            if self.coins_xy_m
            else [(z, None) for z in self.targets_m]
        )
        for r in range(self.repeats):
            for i, (z, xy) in enumerate(coins):
                for p in self.policies:
                    seed = (self.seed * 1_000_003 + i * 1009 + r) % (2**31)
                    path = store.join(str(out_dir), p, f"t{i:03d}_r{r:02d}.mcap")
                    out.append(
                        TrialSpec(p, i, r, z, seed, path, self.config_path, xy, self.path_kind)
                    )
        return out

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["policies"] = list(self.policies)
        d["targets_m"] = list(self.targets_m)
        d["coins_xy_m"] = [list(c) for c in self.coins_xy_m]
        return d


def plan_campaign(
    policies: Sequence[str],
    n_targets: int,
    repeats: int,
    seed: int,
    grid: bool,
    cfg: SeekerConfig,
    config_path: str | None = None,
    path_kind: str = "",
) -> CampaignPlan:
    """path_kind "raster" (or a raster configuration): coins uniform over the rectangle."""
    if repeats < 1:
        raise ConfigError("--repeats", repeats, "at least 1 repeat per target")
    config_file = str(Path(config_path).resolve()) if config_path else None
    if (path_kind or cfg.path.kind) == "raster":
        if tuple(policies) != ("optimal",):
            raise ConfigError(
                "--policies", ",".join(policies), "optimal (a raster runs the optimizer's profile)"
            )
        if grid:
            raise ConfigError("--grid", True, "line campaigns only; raster coins are random")
        pc = cfg.path
        coins = random_coins_m(pc.raster_origin_m, pc.raster_size_m, n_targets, seed)
        return CampaignPlan(
            tuple(policies), (), repeats, seed, False, config_file, tuple(coins), path_kind
        )
    targets = make_targets(n_targets, cfg.path.search_length_m, seed, grid)
    return CampaignPlan(
        tuple(policies), tuple(targets), repeats, seed, grid, config_file, (), path_kind
    )


def is_finished(spec: TrialSpec) -> bool:
    try:
        json.loads(store.read_text(spec.result_path))
    except (OSError, ValueError):
        return False
    return True


def load_results(out_dir: str | Path, plan: CampaignPlan) -> list[tuple[TrialSpec, dict[str, Any]]]:
    """(spec, result) of every finished trial of plan, in plan order."""
    rows = []
    for s in plan.specs(out_dir):
        try:
            rows.append((s, json.loads(store.read_text(s.result_path))))
        except (OSError, ValueError):
            continue  # not finished (or its result is damaged: the trial runs again)
    return rows


def load_plan(out_dir: str | Path) -> CampaignPlan:
    """The CampaignPlan stored in DIR/campaign.json (CampaignError when absent)."""
    f = store.join(str(out_dir), "campaign.json")
    try:
        d = json.loads(store.read_text(f))
        return CampaignPlan(
            tuple(d["policies"]),
            tuple(float(z) for z in d["targets_m"]),
            int(d["repeats"]),
            int(d["seed"]),
            bool(d["grid"]),
            d.get("config_path"),
            tuple((float(c[0]), float(c[1])) for c in d.get("coins_xy_m", ())),
            str(d.get("path_kind", "")),
        )
    except FileNotFoundError:
        raise CampaignError(
            f"{out_dir} is not a campaign directory (no campaign.json); "
            "run `seeker campaign --out DIR` first"
        ) from None
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise CampaignError(
            f"{f} is damaged ({exc}); re-run the campaign into a new --out"
        ) from None
