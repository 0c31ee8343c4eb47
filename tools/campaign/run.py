"""Campaigns: many trials of several policies, in parallel, summarised against the model.

A campaign places N coins over the search interval [0, L] (uniform random with a seed, or a
midpoint grid), runs every policy K times at each coin (the same coins for every policy, so
the policies are compared pairwise), each trial on its own simulator (an in-process twin
by default, ``wire=True`` for a ``seeker sim`` subprocess over socketcand), and writes::

    DIR/campaign.json              what was asked (policies, targets, repeats, seed, config file)
    DIR/<policy>/tNNN_rKK.mcap     one recording per trial
    DIR/<policy>/tNNN_rKK.json     the trial's result (``TrialResult.to_json_dict()``)
    DIR/summary.csv                one row per finished trial
    DIR/summary.json               per policy: mean ± standard error of the total time, the
                                   model's expected time, ratios to optimal (see summarise)

DIR is a local directory or an fsspec URL (``file://``, ``s3://``, ``memory://`` ...:
tools.campaign.store); each worker writes its trial's MCAP there itself and only the result
row travels back. A trial is finished when its result JSON exists; re-running the same
command skips finished trials (resume after an interruption). Trials run in this process
(one worker), in long-lived local worker processes, or on an existing Dask cluster
(``executor="dask://HOST:PORT"``, needs the ``distributed`` extra): tools.campaign.executors.

The function that runs one trial is injectable (``run_fn``); the default,
:func:`run_real_trial`, calls ``tools.trial.runner.run_trial``.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import json
import math
import os
import random
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from drivers.config import SeekerConfig, load_config
from drivers.errors import ConfigError, SeekerError
from tools.campaign import store
from tools.campaign.executors import TrialDone, iter_dask, iter_inline, iter_pool
from tools.campaign.stats import mean_sem

#: the paper's ratios to optimal with the ideal return (ERRATA: 1.146447 and √2)
PAPER_RATIOS: dict[str, float] = {
    "optimal": 1.0,
    "bang-bang": 1.146447,
    "certainty-equivalence": 1.414214,
}
DEFAULT_POLICIES: tuple[str, ...] = ("optimal", "bang-bang", "certainty-equivalence")
#: the stop_reason of a trial stopped by Ctrl-C/SIGTERM (control.safety.StopReason.INTERRUPTED)
INTERRUPTED = "interrupted"

#: leading columns of summary.csv (further scalar result fields follow, sorted)
CSV_COLUMNS: tuple[str, ...] = (
    "trial_id",
    "policy",
    "target_index",
    "repeat",
    "coin_s_m",
    "seed",
    "found",
    "detect_time_s",
    "total_time_s",
    "predicted_total_time_s",
    "final_error_m",
    "max_tracking_error_m",
    "stop_reason",
    "mcap",
)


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


@functools.lru_cache(maxsize=16)
def _config(path: str | None, mtime_ns: int, path_kind: str) -> SeekerConfig:
    """The configuration of a campaign's trials, read once per worker (and file version).

    Campaign trials are lockstep and do not lock memory (``control.lock_memory`` off):
    lockstep has no deadline to protect, and mlockall of a long-lived worker process takes
    0.1-0.6 s per trial on this machine, longer than some drives' communication-loss
    timeout in a worker that runs two trials in threads (Dask)."""
    cfg = load_config(path)
    if path_kind:
        cfg = replace(cfg, path=replace(cfg.path, kind=path_kind))
    return replace(cfg, control=replace(cfg.control, lock_memory=False))


def _config_of(spec: TrialSpec) -> SeekerConfig:
    mtime = os.stat(spec.config_path).st_mtime_ns if spec.config_path else 0
    return _config(spec.config_path, mtime, spec.path_kind)


def run_real_trial(spec: TrialSpec) -> dict[str, Any]:
    """Run one lockstep trial (on the twin, or over the wire with ``spec.wire``) and return
    its JSON result."""
    from control.loop import Pacing
    from tools.trial.runner import TrialRequest, run_trial

    cfg = _config_of(spec)
    req = TrialRequest(
        policy=spec.policy,
        coin_s_m=spec.coin_s_m,
        pace=Pacing.LOCKSTEP,
        config=cfg,
        bus=None,
        out_path=spec.out_path,
        dry_run=False,
        seed=spec.seed,
        twin=not spec.wire,
    )
    if spec.coin_xy_m is not None:
        from tools.trial.raster import run_area_trial

        result = run_area_trial(req, spec.coin_xy_m, config_path=spec.config_path)
        return {**result.to_json_dict(), "coin_xy_m": list(spec.coin_xy_m)}
    return dict(run_trial(req, config_path=spec.config_path).to_json_dict())


# --------------------------------------------------------------------------- planning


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
    optimum for the sensing radius and the Ruckig return, control.trial.RADIUS_OPTIMAL)."""
    from control.trial import RADIUS_OPTIMAL
    from planner.policies import Policy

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
        from control.area_trial import random_coins_m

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


def _check_existing_plan(out_dir: str, plan: CampaignPlan) -> None:
    """Refuse to resume into DIR when it holds a different campaign."""
    f = store.join(out_dir, "campaign.json")
    try:
        old = json.loads(store.read_text(f))
    except FileNotFoundError:
        return
    except (OSError, ValueError) as exc:
        raise CampaignError(
            f"{f} is unreadable ({exc}); remove it or choose another --out"
        ) from None
    new = plan.to_json()
    keys = ("targets_m", "repeats", "seed", "grid", "config_path", "coins_xy_m", "path_kind")
    absent = {"coins_xy_m": [], "path_kind": ""}  # campaign.json written before issue 7
    diff = [k for k in keys if old.get(k, absent.get(k)) != new[k]]
    if diff:
        raise CampaignError(
            f"{out_dir} holds a different campaign (differs in {', '.join(diff)}); "
            "repeat the original options to resume, or choose another --out"
        )


# --------------------------------------------------------------------------- execution


def is_finished(spec: TrialSpec) -> bool:
    try:
        json.loads(store.read_text(spec.result_path))
    except (OSError, ValueError):
        return False
    return True


def _jsonable(x: Any) -> Any:
    """x with non-finite floats as None (strict JSON has no NaN)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


def _write_json_atomic(address: str | Path, data: Any) -> None:
    text = json.dumps(_jsonable(data), indent=1, default=str, allow_nan=False)
    store.write_text(str(address), text)


def parse_executor(text: str) -> tuple[str, str]:
    """("local", "") or ("dask", "tcp://HOST:PORT")."""
    if text == "local":
        return "local", ""
    if text.startswith("dask://"):
        rest = text[len("dask://") :]
        host, _, port = rest.rpartition(":")
        if host and port.isdigit():
            return "dask", f"tcp://{rest}"
    raise ConfigError("--executor", text, "local or dask://HOST:PORT (an existing Dask scheduler)")


def default_workers() -> int:
    """The CPUs this process may run on (``--workers``' default)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@dataclass
class CampaignOutcome:
    """What run_campaign did."""

    planned: int
    skipped: int
    ran: int
    failed: list[tuple[str, str]] = field(default_factory=list)
    #: trials stopped by Ctrl-C/SIGTERM: not recorded as finished, so a re-run redoes them
    interrupted: list[str] = field(default_factory=list)
    #: trials that ran again after a worker process died under them
    retried: list[str] = field(default_factory=list)
    #: Ctrl-C/SIGTERM stopped the campaign before every trial ran (resume by re-running)
    stopped: bool = False
    summary: dict[str, Any] = field(default_factory=dict)


def run_campaign(
    plan: CampaignPlan,
    out_dir: str | Path,
    *,
    cfg: SeekerConfig | None = None,
    workers: int | None = None,
    executor: str = "local",
    run_fn: RunFn = run_real_trial,
    progress: bool = True,
    wire: bool = False,
) -> CampaignOutcome:
    """Run every unfinished trial of plan, then (re)write summary.csv and summary.json.

    out_dir: a directory or an fsspec URL. workers: trials at once with the local executor
    (default: the CPU count; 1 runs them in this process). wire: each trial over the wire (a
    ``seeker sim`` subprocess) instead of the in-process twin. Ctrl-C or SIGTERM (as
    KeyboardInterrupt, see tools.cli.campaign) stop the campaign: the finished trials are
    kept and summarised, ``outcome.stopped`` is set, and a re-run resumes."""
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ConfigError("--workers", workers, "at least 1 worker process")
    kind, address = parse_executor(executor)
    cfg = cfg if cfg is not None else load_config(plan.config_path)
    out = _prepare_dir(out_dir, plan)
    specs = plan.specs(out)
    if wire:
        specs = [replace(s, wire=True) for s in specs]
    todo = [s for s in specs if not is_finished(s)]
    outcome = CampaignOutcome(planned=len(specs), skipped=len(specs) - len(todo), ran=0)
    if todo:
        if kind == "dask":
            it = iter_dask(run_fn, todo, address)
        elif workers == 1:
            it = iter_inline(run_fn, todo)
        else:
            it = iter_pool(run_fn, todo, min(workers, len(todo)))
        try:
            _consume(it, outcome, len(specs), progress)
        except KeyboardInterrupt:
            outcome.stopped = True
    with _signals_deferred():  # a second Ctrl-C must not cut the summaries short
        outcome.summary = write_summaries(out, plan, cfg)
    _off_target_failed(out, plan, outcome)
    return outcome


#: a trial that came to rest off the coin: kept (it is finished) but counted failed
OFF_TARGET = "completed_off_target"


def _off_target_failed(out: str, plan: CampaignPlan, outcome: CampaignOutcome) -> None:
    """Every finished trial that ended off the coin (this run's and a resumed run's) is a
    failure of the campaign, as of the trial (exit 1), with its final error."""
    listed = {tid for tid, _ in outcome.failed}
    for spec, res in load_results(out, plan):
        if res.get("stop_reason") == OFF_TARGET and spec.trial_id not in listed:
            err = res.get("final_error_m")
            mm = f"{err * 1000:.2f} mm" if isinstance(err, int | float) else "an unknown distance"
            outcome.failed.append((spec.trial_id, f"completed off target, {mm} from the coin"))


def _prepare_dir(out_dir: str | Path, plan: CampaignPlan) -> str:
    """Create DIR (a path or URL), refuse another campaign's, write campaign.json."""
    out = str(out_dir)
    try:
        store.makedirs(out)
        for p in plan.policies:
            store.makedirs(store.join(out, p))
    except (OSError, ValueError, ImportError) as exc:  # ImportError: s3fs etc. missing
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ConfigError(
            "--out", out, f"a directory or fsspec URL we can create ({reason})"
        ) from None
    _check_existing_plan(out, plan)
    _write_json_atomic(store.join(out, "campaign.json"), plan.to_json())
    return out


def _consume(it: Iterator[TrialDone], outcome: CampaignOutcome, total: int, progress: bool) -> None:
    """Record each finished trial (its result JSON) as it comes in."""
    from tqdm import tqdm

    bar = tqdm(
        total=total, initial=outcome.skipped, desc="campaign", unit="trial", disable=not progress
    )
    try:
        for done in it:
            bar.update(1)
            tid = done.spec.trial_id
            if done.retried:
                outcome.retried.append(tid)
                bar.write(f"trial {tid}: its worker process died; retried")
            if done.result is None:
                outcome.failed.append((tid, done.error))
                bar.write(f"trial {tid} failed: {done.error}")
                continue
            if done.result.get("stop_reason") == INTERRUPTED:
                outcome.interrupted.append(tid)  # not finished: redo on resume
                outcome.stopped = True  # Ctrl-C stopped a trial of this process: stop
                break
            if done.result.get("recording_error"):  # a full disk: failed, redone on resume
                error = f"recording failed: {done.result['recording_error']}"
                outcome.failed.append((tid, error))
                bar.write(f"trial {tid} failed: {error}")
                continue
            _write_json_atomic(done.spec.result_path, done.result)
            outcome.ran += 1
    finally:
        close = getattr(it, "close", None)
        if close is not None:
            close()  # the executor stops its workers now
        bar.close()


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM ignored meanwhile (main thread only; elsewhere a no-op)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


# --------------------------------------------------------------------------- summaries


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


def model_for(cfg: SeekerConfig) -> tuple[Any, float]:
    """(return model, detection offset [m]) of the controller's own prediction
    (control.trial: the Ruckig return limits of cfg.ret, cfg.control.detect_offset_m)."""
    from control.trial import return_limits

    return return_limits(cfg), cfg.control.detect_offset_m


def _ratio_sem(pairs: list[tuple[float, float]], ratio: float) -> float:
    """Standard error of mean(p)/mean(o) from paired samples (delta method)."""
    n = len(pairs)
    if n < 2:
        return math.nan
    mo = sum(o for _, o in pairs) / n
    d = [p - ratio * o for p, o in pairs]
    md = sum(d) / n
    var = sum((x - md) ** 2 for x in d) / (n - 1)
    return math.sqrt(var / n) / mo


def _finite(x: object) -> float | None:
    if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
        return float(x)
    return None


def summarise(
    rows: list[tuple[TrialSpec, dict[str, Any]]], plan: CampaignPlan, cfg: SeekerConfig
) -> dict[str, Any]:
    """Per policy statistics of the found trials and the model's numbers (see module doc).

    For each policy: n_trials, n_found, mean_total_time_s and sem_total_time_s (over found
    trials), model_expected_time_s (planner.cost.expected_time_s with the controller's return
    model and sensing radius), model_mean_at_targets_s (the model's total time averaged over
    the same coins), ratio_to_optimal (mean / optimal's mean) with ratio_sem (paired by coin
    and repeat), model_ratio_to_optimal, ideal_ratio_to_optimal (ideal return, no radius: the
    paper's numbers) and paper_ratio_to_optimal.
    """
    if plan.coins_xy_m:
        from tools.report.raster import summarise_area

        return summarise_area(rows, plan, cfg)
    from control.trial import search_profile
    from planner.cost import expected_time_s, total_times_s

    ret, radius = model_for(cfg)
    found, counts = _found_by_policy(rows, plan)
    profiles = {p: search_profile(cfg, p) for p in plan.policies}
    model_expected: dict[str, float] = {}
    ideal_expected: dict[str, float] = {}
    for p, prof in profiles.items():
        model_expected[p] = expected_time_s(prof, return_model=ret, sensor_radius_m=radius)
        # the paper's J (ideal return, r = 0); none for a profile planned for a radius
        planned_r = prof.length_m - prof.search_end_m
        ideal_expected[p] = expected_time_s(prof) if planned_r <= 0.0 else math.nan
    opt = "optimal" if "optimal" in plan.policies else None
    policies: dict[str, Any] = {}
    for p in plan.policies:
        times = [t for t, _ in found[p].values()]
        coins = [z for _, z in found[p].values()]
        mean, sem = mean_sem(times)
        at_targets = (
            float(sum(total_times_s(profiles[p], coins, ret, radius))) / len(coins)
            if coins
            else math.nan
        )
        entry: dict[str, Any] = {
            "n_trials": counts[p],
            "n_found": len(times),
            "mean_total_time_s": mean,
            "sem_total_time_s": sem,
            "model_expected_time_s": model_expected[p],
            "model_mean_at_targets_s": at_targets,
            "ideal_expected_time_s": ideal_expected[p],
            "paper_ratio_to_optimal": PAPER_RATIOS.get(p),
        }
        if opt is not None:
            entry.update(_paired_ratio(found[p], found[opt], p == opt))
            entry["model_ratio_to_optimal"] = model_expected[p] / model_expected[opt]
            entry["ideal_ratio_to_optimal"] = ideal_expected[p] / ideal_expected[opt]
        policies[p] = entry
    return {"setup": _setup(cfg, radius), "campaign": plan.to_json(), "policies": policies}


#: a policy's found trials: (target index, repeat) -> (total time [s], coin [m])
_Found = dict[tuple[int, int], tuple[float, float]]


def _found_by_policy(
    rows: list[tuple[TrialSpec, dict[str, Any]]], plan: CampaignPlan
) -> tuple[dict[str, _Found], dict[str, int]]:
    """The found trials of each policy, and how many trials each policy has."""
    found: dict[str, _Found] = {p: {} for p in plan.policies}
    counts: dict[str, int] = {p: 0 for p in plan.policies}
    for spec, res in rows:
        counts[spec.policy] += 1
        t = _finite(res.get("total_time_s"))
        if res.get("found") and t is not None:
            found[spec.policy][(spec.target_index, spec.repeat)] = (t, spec.coin_s_m)
    return found, counts


def _paired_ratio(mine: _Found, optimal: _Found, is_optimal: bool) -> dict[str, Any]:
    """Mean time over optimal's at the same coins and repeats, with its standard error."""
    pairs = [(mine[k][0], optimal[k][0]) for k in mine if k in optimal]
    mo = sum(o for _, o in pairs) / len(pairs) if pairs else math.nan
    mp = sum(x for x, _ in pairs) / len(pairs) if pairs else math.nan
    ratio = mp / mo if pairs else math.nan
    return {
        "ratio_to_optimal": ratio,
        "ratio_sem": _ratio_sem(pairs, ratio) if not is_optimal else 0.0,
        "n_paired": len(pairs),
    }


def _setup(cfg: SeekerConfig, radius_m: float) -> dict[str, Any]:
    """The setup a campaign's numbers hold for (path, return model, sensing radius)."""
    return {
        "search_length_m": cfg.path.search_length_m,
        "accel_mps2": cfg.path.accel_mps2,
        "return_model": {
            "kind": cfg.ret.model,
            "accel_mps2": cfg.ret.accel_mps2,
            "speed_mps": cfg.ret.speed_mps,
            "jerk_mps3": cfg.ret.jerk_mps3,
        },
        "sensing_radius_m": radius_m,
    }


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v)
    return v


def write_summaries(out_dir: str | Path, plan: CampaignPlan, cfg: SeekerConfig) -> dict[str, Any]:
    """Rewrite DIR/summary.csv and DIR/summary.json from the finished trials; return the latter."""
    rows = load_results(out_dir, plan)
    extra = sorted(
        {
            k
            for _, r in rows
            for k, v in r.items()
            if k not in CSV_COLUMNS and isinstance(v, int | float | str | bool)
        }
    )
    f = io.StringIO(newline="")
    w = csv.writer(f)
    w.writerow([*CSV_COLUMNS, *extra])
    for spec, res in rows:
        base = {
            "trial_id": spec.trial_id,
            "policy": spec.policy,
            "target_index": spec.target_index,
            "repeat": spec.repeat,
            "coin_s_m": spec.coin_s_m,
            "seed": spec.seed,
            "mcap": spec.mcap_name,
        }
        w.writerow(
            [_csv_value(base.get(c, res.get(c, ""))) for c in CSV_COLUMNS]
            + [_csv_value(res.get(c, "")) for c in extra]
        )
    store.write_text(store.join(str(out_dir), "summary.csv"), f.getvalue())
    summary = summarise(rows, plan, cfg)
    _write_json_atomic(store.join(str(out_dir), "summary.json"), summary)
    return summary
