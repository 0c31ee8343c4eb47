"""``seeker report TRIAL.mcap``: the report of one recorded trial (docs/DEPLOY.md step 7).

Writes, next to the file, ``<name>_report/speed.png`` (measured and reference speed along the
path against bus time, the detection marked: the one-trial view of the paper's Fig. 3a) and
``<name>_report/report.md`` (the trial summary the recorder stored, the messages per channel),
and returns the summary table. A damaged file is refused (McapReadError names it).
"""

from __future__ import annotations

import contextlib
from collections import Counter
from pathlib import Path
from typing import Any

from tools.recording.mcap_read import MCAP_MAGIC, McapContents, McapReadError, read_mcap
from tools.report.campaign import ReportOutcome, _plt, _series


def _row(result: dict[str, Any], key: str, unit: str = "", scale: float = 1.0) -> str:
    v = result.get(key)
    if isinstance(v, float):
        return f"| {key} | {v * scale:.4f}{unit} |"
    return f"| {key} | {'-' if v is None else v}{unit if v is not None else ''} |"


def _xy(point: Any) -> str:
    """(x, y) [m] rounded for people: "(-0.100, 0.450) m"; as given when it is not a pair."""
    if isinstance(point, list | tuple) and len(point) == 2:
        with contextlib.suppress(TypeError, ValueError):
            return f"({float(point[0]):.3f}, {float(point[1]):.3f}) m"
    return "-" if point is None else str(point)


def _is_mcap(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def _speed_figure(contents: McapContents, title: str, path: Path) -> Path:
    plt = _plt()
    t, v_act, v_ref, t_det = _series(contents)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(t, v_act, color="tab:red", lw=2, label="measured")
    ax.plot(t, v_ref, color="tab:red", lw=1, ls="--", alpha=0.7, label="reference (plan)")
    if t_det is not None:
        ax.axvline(t_det, color="0.3", ls=":", lw=1, label="detected")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("bus time [s]")
    ax.set_ylabel("speed along the path [m/s]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def make_trial_report(mcap_path: str | Path) -> ReportOutcome:
    """Write <name>_report/ beside the trial's MCAP file and return what was written."""
    src = Path(mcap_path)
    incomplete = ""
    try:
        contents = read_mcap(src)
    except McapReadError as exc:
        if not _is_mcap(src):
            raise
        contents = read_mcap(src, recover=True)  # a killed recording: report what is left
        if not contents.messages:
            raise exc from None
        incomplete = (
            f"{src} is incomplete ({exc.problem}): the report shows the "
            f"{len(contents.messages)} messages before the damage"
        )
    summaries = contents.topic("/trial/summary")
    result: dict[str, Any] = dict(summaries[-1].data["result"]) if summaries else {}
    meta = contents.trial_meta()
    rep = src.with_name(f"{src.stem}_report")
    rep.mkdir(exist_ok=True)
    out = ReportOutcome(incomplete=incomplete)
    policy = result.get("policy", meta.get("policy", "?"))
    coin = _xy(result.get("coin_xy_m") or meta.get("coin_xy_m"))
    title = f"{src.name}: {policy}, coin at {coin}"
    out.figures.append(_speed_figure(contents, title, rep / "speed.png"))
    lines = [f"Trial {src}: {policy}, coin at s = {meta.get('coin_s_m', '-')} m, xy {coin}", ""]
    lines += ["| field | value |", "|---|---|"]
    if not result:
        lines.append("| result | no /trial/summary in the file (the trial did not finish) |")
    for key in ("stop_reason", "found", "detect_time_s", "total_time_s"):
        lines.append(_row(result, key, " s" if key.endswith("_s") else ""))
    lines.append(_row(result, "predicted_total_time_s", " s"))
    lines.append(_row(result, "final_error_m", " mm", 1000))
    lines.append(_row(result, "max_tracking_error_m", " mm", 1000))
    for key in ("cycles", "deadline_misses", "dry_run", "recorder_dropped", "recording_error"):
        lines.append(_row(result, key))
    counts = Counter(m.topic for m in contents.messages)
    lines += ["", "| channel | messages |", "|---|---|"]
    lines += [f"| {topic} | {n} |" for topic, n in sorted(counts.items())]
    out.table_md = "\n".join(lines) + "\n"
    out.results_md = rep / "report.md"
    out.results_md.write_text(out.table_md + "\n![speed](speed.png)\n")
    return out
