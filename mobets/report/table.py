"""The runs' metrics side by side: Markdown for report.md, CSV for tools.

Pure functions of the metrics dicts (metrics.json as loaded); no plotting here, so the
table can be built and tested without matplotlib.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass

from mobets.loop.hold import LONG_HOLD
from mobets.timeseries import JOINTS

MISSING = "—"
_ABSENT = object()  # a key not in metrics.json at all, as opposed to one written as null

_JOINT_PARTS = tuple(range(len(JOINTS)))
_PERCENTILES = ("p50", "p99", "max")


@dataclass(frozen=True)
class Row:
    name: str
    unit: str  # printed in the row's name; "" for a count or a word
    path: tuple[str, ...]  # keys into metrics.json
    fmt: str = ".3f"
    scale: float = 1.0
    parts: tuple[int | str, ...] = ()  # elements of a list or dict value, shown joined by " / "
    null: str = MISSING  # the text for a key written as null (e.g. a convergence that never came)

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(JOINTS[p] if isinstance(p, int) else p for p in self.parts)

    @property
    def title(self) -> str:
        name = f"{self.name} {' / '.join(self.part_names)}" if self.parts else self.name
        return f"{name} ({self.unit})" if self.unit else name


@dataclass(frozen=True)
class Section:
    title: str
    rows: tuple[Row, ...]
    only_if: str = ""  # a top-level key: the section is shown only if some run has it


SECTIONS: tuple[Section, ...] = (
    Section("Run", (
        Row("scenario", "", ("scenario",), "s"),
        Row("rate", "Hz", ("rate_hz",), "g"),
        Row("duration", "s", ("duration_s",), "g"),
        Row("exit", "", ("exit",), "s"),
        Row("tracking measured by", "", ("tracking_source",), "s"),
    )),
    Section("Tracking", (
        Row("end-effector RMS error", "mm", ("tracking", "ee_rms_mm")),
        Row("RMS error after convergence", "mm", ("tracking", "ee_rms_mm_after_convergence")),
        Row("max error after convergence", "mm", ("tracking", "ee_max_mm_after_convergence")),
        Row("steady RMS error (1 s after convergence on)", "mm", ("tracking", "steady", "rms_mm"), null="n/a"),
        Row("steady max error", "mm", ("tracking", "steady", "max_mm"), null="n/a"),
        Row("convergence time", "s", ("tracking", "convergence_time_s"), null="never"),
        Row("converged", "", ("tracking", "converged"), "s"),
        Row("platform max error after convergence", "mm", ("tracking", "mp_max_mm")),
        Row("joint RMS error", "mrad", ("tracking", "joint_rms_rad"), ".2f", 1e3, _JOINT_PARTS),
    )),
    Section("Control", (
        Row("torque RMS", "N m", ("control", "torque_rms"), ".3f", parts=_JOINT_PARTS),
        Row("chattering", "N m/period", ("control", "chattering"), ".3f", parts=_JOINT_PARTS),
        Row("ESO disturbance error RMS(x3_hat - f)/RMS(f)", "ratio", ("eso", "disturbance_rel_rms_error")),
    )),
    Section("Loop (mobets run)", (
        Row("achieved rate", "Hz", ("loop", "achieved_rate_hz"), ".1f"),
        Row("ticks", "", ("loop", "ticks"), "d"),
        Row("missed periods", "", ("loop", "missed"), "d"),
        Row("lateness", "µs", ("loop", "lateness_us"), ".0f", parts=_PERCENTILES),
        Row("CPU", "%", ("loop", "cpu_percent"), ".0f"),
        Row("arm sample to torque", "µs", ("loop", "sample_to_torque_us", "arm"), ".0f", parts=_PERCENTILES),
        Row("wheel sample to torque", "µs", ("loop", "sample_to_torque_us", "wheels"), ".0f", parts=_PERCENTILES),
        Row("telemetry dropped", "rows", ("loop", "telemetry_dropped"), "d"),
        Row("approach to the start", "s", ("loop", "approach_s"), ".2f"),
        Row("deadlines missed in the worst second", "", ("loop", "worst_second", "missed"), "d", null="n/a"),
        Row(f"torques held past {LONG_HOLD:g} periods", "", ("loop", "holds", "long"), "d", null="n/a"),
        Row("longest torque hold", "periods", ("loop", "holds", "max"), ".2f", null="n/a"),
    ), only_if="loop"),
    Section("Against lock-step (mobets run --against-lockstep)", (
        Row("verdict", "", ("against_lockstep", "verdict"), "s"),
        Row("lock-step twin's RMS error after convergence", "mm", ("against_lockstep", "lockstep", "rms_after_mm"),
            null="never converged"),
        Row("real time over lock-step", "ratio", ("against_lockstep", "ratio"), ".2f", null="n/a"),
    ), only_if="against_lockstep"),
    Section("Servo bus (mobets run)", (
        Row("transactions", "", ("bus", "transactions"), "d"),
        Row("retries", "", ("bus", "retries"), "d"),
        Row("timeouts", "", ("bus", "timeouts"), "d"),
        Row("CRC errors", "", ("bus", "crc_errors"), "d"),
        Row("wheel replies late", "", ("bus", "wheel_replies_late"), "d"),
    ), only_if="bus"),
)


def lookup(metrics: dict, path: tuple[str, ...]) -> object:
    value: object = metrics
    for key in path:
        if not isinstance(value, dict) or key not in value:
            return _ABSENT
        value = value[key]
    return value


def _element(value: object, part: int | str) -> object:
    if isinstance(value, dict):
        return value.get(part, _ABSENT)
    if isinstance(value, (list, tuple)) and isinstance(part, int) and part < len(value):
        return value[part]
    return _ABSENT


def format_scalar(value: object, row: Row) -> str:
    if value is _ABSENT:
        return MISSING
    if value is None:
        return row.null
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            return MISSING
        if row.fmt == "d":
            return f"{round(value * row.scale):d}"
        return format(value * row.scale, row.fmt if row.fmt != "s" else "g")
    return str(value)


def format_cell(metrics: dict, row: Row) -> str:
    value = lookup(metrics, row.path)
    if not row.parts or value is _ABSENT or value is None:
        return format_scalar(value, row)
    return " / ".join(format_scalar(_element(value, p), row) for p in row.parts)


def visible_sections(runs: Sequence[dict]) -> list[Section]:
    return [s for s in SECTIONS if not s.only_if or any(s.only_if in m for m in runs)]


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(labels: Sequence[str], runs: Sequence[dict]) -> str:
    """One table per section, the runs as columns."""
    out: list[str] = []
    for section in visible_sections(runs):
        out += [f"### {section.title}", "",
                "| metric | " + " | ".join(_md_escape(lab) for lab in labels) + " |",
                "|---|" + "---:|" * len(labels)]
        out += ["| " + " | ".join([_md_escape(row.title)] + [_md_escape(format_cell(m, row)) for m in runs]) + " |"
                for row in section.rows]
        out.append("")
    reasons = [(lab, m.get("exit_reason")) for lab, m in zip(labels, runs) if m.get("exit", "completed") != "completed"]
    if reasons:
        out += ["Runs that did not complete:", ""] + [f"- {lab}: {m}" for lab, m in reasons] + [""]
    return "\n".join(out)


def _raw(value: object) -> str:
    """Full precision for tools; empty where the table says "—"."""
    if value is _ABSENT or value is None:
        return ""
    if isinstance(value, float) and not math.isfinite(value):
        return ""
    return str(value)


def metrics_csv(labels: Sequence[str], runs: Sequence[dict]) -> str:
    """The same rows at full precision, one scalar a line (a joint, a percentile), scaled as
    in the table so that the unit column holds; empty where the table says "—"."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["section", "metric", "unit", *labels])
    for section in visible_sections(runs):
        for row in section.rows:
            items = [(f"{row.name} {n}", p) for n, p in zip(row.part_names, row.parts)] or [(row.name, None)]
            for name, part in items:
                cells = []
                for m in runs:
                    v = lookup(m, row.path)
                    if part is not None and v is not _ABSENT and v is not None:
                        v = _element(v, part)
                    if isinstance(v, (int, float)) and not isinstance(v, bool) and row.scale != 1.0:
                        v = v * row.scale
                    cells.append(_raw(v))
                w.writerow([section.title, name, row.unit, *cells])
    return buf.getvalue()
