"""Identification benchmark (issue 26): `seeker identify` against a simulator with a known
model error, then the same trial with the nominal and the identified model.

    .venv/bin/python benchmarks/bench_identify.py [--mass-scale 1.5] [--friction-scale 3]

On the in-process twin: the identified base parameters against the simulator's true ones
(computed from its perturbed model), the fit's condition number and residual, and the RMS
tracking error of `seeker trial --policy optimal --coin 0.3 --seed 1` with each model. Prints
a Markdown section for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from control.coins import CoinOnPath  # noqa: E402
from control.loop import Pacing  # noqa: E402
from drivers.validation import config_from_dict, load_config  # noqa: E402
from tools.trial.identify import (  # noqa: E402
    IdentifyRequest,
    run_identification,
    true_base_parameters,
)
from tools.trial.runner import TrialRequest, run_trial  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mass-scale", type=float, default=1.5)
    ap.add_argument("--friction-scale", type=float, default=3.0)
    args = ap.parse_args()
    model_error = (args.mass_scale, args.friction_scale)
    # a shared machine can stall a process past the drives' 500 ms communication timeout in
    # a 20 s excitation: this benchmark measures the model, not the machine
    lenient = {"comm_timeout_ms": 5000}
    cfg = config_from_dict(
        {"nodes": {"shoulder": lenient, "elbow": lenient}, "control": {"watchdog_cycles": 100}}
    )
    with tempfile.TemporaryDirectory() as d:
        overlay = str(Path(d) / "identified.toml")
        t0 = time.monotonic()
        res = run_identification(
            IdentifyRequest(config=cfg, model_out=overlay, twin=True, sim_model=model_error)
        )  # no --config file: the overlay is the [model] table alone (the rest: defaults)
        wall = time.monotonic() - t0
        if res.fit is None:
            print(f"identification failed: {res.no_fit_reason}", file=sys.stderr)
            return 1
        true = true_base_parameters(cfg, res.plan, *model_error)
        trials = {}
        identified = dataclasses.replace(cfg, model=load_config(overlay).model)
        for name, c in (("nominal", cfg), ("identified", identified)):
            r = run_trial(
                TrialRequest(
                    "optimal",
                    CoinOnPath(0.3),
                    Pacing.LOCKSTEP,
                    c,
                    seed=1,
                    twin=True,
                    sim_model=model_error,
                )
            )
            trials[name] = r
    f = res.fit
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    print(
        f"## Identification (issue 26)\n\nMachine: {platform.processor() or platform.machine()}, "
        f"{now}. Command: `.venv/bin/python benchmarks/bench_identify.py` (simulator "
        f"`--mass-scale {args.mass_scale:g} --friction-scale {args.friction_scale:g}`, in-process "
        f"twin, lockstep, drives' comm timeout 5 s; {wall:.0f} s wall for design, "
        f"{res.plan.duration_s:g} s excitation and fit).\n"
    )
    print(
        f"Excitation condition number {res.plan.design.condition:.3g} (design), "
        f"{f.condition:.3g} (recorded data); {f.samples} samples, {f.rows_fitted} joint torques "
        "fitted; residual torque RMS "
        f"{f.residual_rms_nm[0] * 1e3:.2f} / {f.residual_rms_nm[1] * 1e3:.2f} mN·m "
        "(shoulder / elbow).\n"
    )
    print("| base parameter | identified ± standard error | simulator's true value | error |")
    print("|---|---:|---:|---:|")
    mx = abs(true[list(res.plan.base.names).index("link2.mx")])
    for name, b, e, t in zip(res.plan.base.names, f.beta, f.stderr, true, strict=True):
        err = (b - t) / t if abs(t) > 1e-12 else (b - t) / mx
        note = "" if abs(t) > 1e-12 else " (of link2.mx)"
        print(f"| {name} | {b:.6g} ± {e:.2g} | {t:.6g} | {err:+.2%}{note} |")
    print(
        "\n| trial (optimal, coin 0.3 m, seed 1) | found | RMS tracking error "
        "| max tracking error | total time |"
    )
    print("|---|---|---:|---:|---:|")
    for name, r in trials.items():
        print(
            f"| {name} model | {r.found} | {r.rms_tracking_error_m * 1e3:.3f} mm | "
            f"{r.max_tracking_error_m * 1e3:.3f} mm | {r.total_time_s:.3f} s |"
        )
    ratio = trials["nominal"].rms_tracking_error_m / trials["identified"].rms_tracking_error_m
    print(
        f"\nThe identified model tracks with {1 / ratio:.2f} × the nominal model's RMS error "
        f"(goal: at most 1/3)."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
