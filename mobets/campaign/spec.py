"""A campaign file, read and expanded into the runs it names.

A campaign is TOML: a `[campaign]` table of what every run shares, and `[axes]`, what
varies. Each axis is a list of points; the runs are the axes' product (or, with
`combine = "zip"`, their points side by side). An axis is one of:

- a run setting: `controller`, `scenario` (a name in configs/scenarios/ or a path from
  the campaign file), `rate_hz`, `link` (lock-step only), `fault` (a --fault spec, or a
  list of them, lock-step only), `latency_ms` (READ,WRITE[,WHEELS], lock-step only);
- `config`: configuration files (paths from the campaign file), e.g. the shipped gains
  beside tuned ones; a scale still multiplies the campaign's own `config`;
- a configuration key, dotted as --set takes it: `"eso.w0" = [5.0, 10.0, 20.0]`;
- a table of labelled points, each a set of configuration changes: `set` gives values,
  `scale` multiplies the base configuration's; or the shorthand `scale = [0.7, 1.3]`
  with `keys = [...]`: the base, each key alone at each scale, and all keys together.

The runs are deterministic (no input is random), so a campaign has no seed axis: the
same run gives the same metrics, which is what makes a campaign resumable.
"""

from __future__ import annotations

import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from mobets.core.config import DEFAULT_CONFIG, ConfigError, load_config
from mobets.core.control.names import CONTROLLER_NAMES
from mobets.firmware_mock.faults import parse_fault

MODES = ("simulate", "lockstep")
RUN_SETTINGS = ("controller", "scenario", "rate_hz", "link", "fault", "latency_ms")
LOCKSTEP_ONLY = ("link", "fault", "latency_ms")
CAMPAIGN_KEYS = ("name", "mode", "duration_s", "config", "combine", "recordings", "set", *RUN_SETTINGS)
CONFIG_AXIS = "config"  # an axis of configuration files: the shipped gains beside tuned ones
LINKS = ("serial", "xbee")


@dataclass(frozen=True)
class Point:
    """One value of an axis: its label (the campaign table's cell) and what it sets."""
    label: str
    setting: object = None  # a run setting's value
    overrides: tuple[str, ...] = ()  # KEY=VALUE, as --set


@dataclass(frozen=True)
class Axis:
    name: str
    points: tuple[Point, ...]


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign, whole: what `mobets simulate` or `mobets run` would be given."""
    index: int
    run_id: str
    labels: tuple[tuple[str, str], ...]  # (axis, label), in the axes' order
    mode: str
    controller: str
    scenario: str  # a path
    rate_hz: float
    duration_s: float
    config: str  # a path
    link: str = "serial"
    faults: tuple[str, ...] = ()
    latency_ms: str | None = None
    overrides: tuple[str, ...] = ()
    recording: bool = False

    def as_dict(self) -> dict:
        """What the run folder keeps (campaign_run.json): a finished run with the same
        dictionary is this run, and a resumed campaign does not run it again."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("index", "labels")}
        d["labels"] = dict(self.labels)
        d["faults"], d["overrides"] = list(self.faults), list(self.overrides)
        return d


@dataclass(frozen=True)
class Campaign:
    name: str
    path: Path
    axes: tuple[Axis, ...]
    runs: tuple[RunSpec, ...] = field(repr=False)
    fixed_overrides: tuple[str, ...] = ()  # [campaign] set: in every run


def load_campaign(path: Path) -> Campaign:
    """The campaign at path, every run expanded and its configuration checked."""
    data = read_campaign_file(path)
    head = data.get("campaign", {})
    _check_keys(head, CAMPAIGN_KEYS, path, "[campaign]")
    unknown = set(data) - {"campaign", "axes", "tune"}
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {sorted(unknown)}; a campaign has [campaign], [axes] "
                          "and, for mobets tune, [tune]")
    config = _resolve(path, head.get("config"), DEFAULT_CONFIG)
    base = load_config(config, _fixed_overrides(head, path))
    base_values = base.model_dump()  # what a scale multiplies: the file's, with [campaign] set applied
    axes = tuple(_axis(name, value, path, base_values) for name, value in data.get("axes", {}).items())
    runs = tuple(_expand(head, axes, path, config, base))
    if not runs:
        raise ConfigError(f"{path}: the campaign names no run (an axis with no points?)")
    return Campaign(head.get("name", path.stem), path, axes, runs, _fixed_overrides(head, path))


def read_campaign_file(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such campaign file; the shipped ones are in configs/campaigns/") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None


def _check_keys(table: dict, allowed: tuple[str, ...], path: Path, where: str) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{path}: {where}: unknown key(s) {unknown}; allowed: {', '.join(allowed)}")


def _resolve(campaign_path: Path, value, default: Path) -> Path:
    return default if value is None else (campaign_path.parent / str(value)).resolve()


def _fixed_overrides(head: dict, path: Path) -> tuple[str, ...]:
    fixed = head.get("set", {})
    if not isinstance(fixed, dict):
        raise ConfigError(f"{path}: [campaign] set: give a table of KEY = VALUE")
    return tuple(f"{k}={toml_value(v)}" for k, v in _flatten(fixed))


def _flatten(table: dict, prefix: str = ""):
    """Dotted keys of a nested table: {"eso": {"w0": 5}} and {"eso.w0": 5} alike."""
    for k, v in table.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


# -- axes ---------------------------------------------------------------------------------------

def _axis(name: str, value, path: Path, base: dict) -> Axis:
    where = f"[axes] {name}"
    if isinstance(value, dict):
        return Axis(name, _labelled_points(value, path, base, where))
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: {where}: give a non-empty list of values, or a table of labelled points")
    if name in RUN_SETTINGS:
        return Axis(name, tuple(Point(_label(v), _setting(name, v, path, where)) for v in value))
    if name == CONFIG_AXIS:
        return Axis(name, tuple(Point(Path(str(v)).stem, str(_config_file(str(v), path, where))) for v in value))
    if "." in name:  # a configuration key
        return Axis(name, tuple(Point(_label(v), None, (f"{name}={toml_value(v)}",)) for v in value))
    raise ConfigError(f"{path}: {where}: not an axis; give a run setting ({', '.join(RUN_SETTINGS)}), a dotted "
                      "configuration key (e.g. \"eso.w0\"), or a table of labelled points")


def _label(v) -> str:
    if isinstance(v, list) and not v:
        return "none"
    return ",".join(_label(x) for x in v) if isinstance(v, list) else (f"{v:g}" if isinstance(v, float) else str(v))


def _setting(name: str, v, path: Path, where: str):
    if name == "controller" and v not in CONTROLLER_NAMES:
        raise ConfigError(f"{path}: {where}: {v!r} is no controller; give one of {', '.join(CONTROLLER_NAMES)}")
    if name == "rate_hz" and (isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0):
        raise ConfigError(f"{path}: {where}: {v!r}: a rate is a positive number of Hz")
    if name == "link" and v not in LINKS:
        raise ConfigError(f"{path}: {where}: {v!r}: give one of {', '.join(LINKS)}")
    if name == "scenario":
        return str(_scenario_path(str(v), path, where))
    if name == "fault":
        faults = tuple(str(x) for x in v) if isinstance(v, list) else (str(v),)
        for spec in faults:
            parse_fault(spec)  # a FaultSpecError names the spec and the grammar
        return faults
    if name == "latency_ms" and not re.fullmatch(r"\d+(\.\d*)?(,\d+(\.\d*)?){1,2}", str(v)):
        raise ConfigError(f"{path}: {where}: {v!r}: give \"READ,WRITE[,WHEELS]\" in ms, e.g. \"0,3.6,0.2\"")
    return float(v) if name == "rate_hz" else v


def _config_file(value: str, campaign_path: Path, where: str) -> Path:
    candidate = (campaign_path.parent / value).resolve()
    if not candidate.is_file():
        raise ConfigError(f"{campaign_path}: {where}: no configuration file {value!r} (a path from the campaign file)")
    return candidate


def _scenario_path(value: str, campaign_path: Path, where: str) -> Path:
    """A shipped scenario's name, or a path from the campaign file."""
    named = DEFAULT_CONFIG.parent / "scenarios" / f"{value}.toml"
    candidate = named if "/" not in value and not value.endswith(".toml") else (campaign_path.parent / value).resolve()
    if not candidate.is_file():
        shipped = sorted(p.stem for p in (DEFAULT_CONFIG.parent / "scenarios").glob("*.toml"))
        raise ConfigError(f"{campaign_path}: {where}: no scenario {value!r}; the shipped ones are "
                          f"{', '.join(shipped)}, or give a path from the campaign file")
    return candidate


def _labelled_points(table: dict, path: Path, base: dict, where: str) -> tuple[Point, ...]:
    if "keys" in table or isinstance(table.get("scale"), list):
        return _scaled_points(table, base, path, where)
    points = table.get("points")
    if not isinstance(points, dict) or not points or set(table) - {"points"}:
        raise ConfigError(f"{path}: {where}: give points = {{ LABEL = {{ set = {{...}}, scale = {{...}} }} }}, "
                          "or scale = [...] with keys = [...]")
    out = []
    for label, change in points.items():
        if not isinstance(change, dict) or set(change) - {"set", "scale"}:
            raise ConfigError(f"{path}: {where}: point {label!r}: give a table with set and/or scale")
        sets = [f"{k}={toml_value(v)}" for k, v in _flatten(change.get("set", {}))]
        scales = [_scaled(k, s, base, path, where) for k, s in _flatten(change.get("scale", {}))]
        out.append(Point(str(label), None, tuple(sets + scales)))
    return tuple(out)


def _scaled_points(table: dict, base: dict, path: Path, where: str) -> tuple[Point, ...]:
    _check_keys(table, ("scale", "keys", "one_at_a_time", "all_together"), path, where)
    scales, keys = table.get("scale"), table.get("keys")
    if not isinstance(scales, list) or not scales or not isinstance(keys, list) or not keys:
        raise ConfigError(f"{path}: {where}: give scale = [0.7, 1.3] and keys = [\"controller.k1\", ...]")
    points = [Point("base")]
    for s in scales:
        if table.get("one_at_a_time", True):
            points += [Point(f"{_short(k)} x{s:g}", None, (_scaled(k, s, base, path, where),)) for k in keys]
        if table.get("all_together", True) and len(keys) > 1:
            points.append(Point(f"all x{s:g}", None, tuple(_scaled(k, s, base, path, where) for k in keys)))
    return tuple(points)


def _short(key: str) -> str:
    return key.rsplit(".", 1)[-1]


def _scaled(key: str, scale, base: dict, path: Path, where: str) -> str:
    node = base
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{path}: {where}: {key!r} is no configuration key (see configs/mobets.toml)")
        node = node[part]
    if isinstance(scale, bool) or not isinstance(scale, (int, float)):
        raise ConfigError(f"{path}: {where}: scale {scale!r} of {key}: give a number")
    if isinstance(node, (list, tuple)) and node and all(_number(x) for x in node):
        values = [_round(float(x) * scale) for x in node]
        # a per-joint value given as one number stays one: the file's own form, and a short line
        return f"{key}={values[0]!r}" if len(set(values)) == 1 else f"{key}={toml_value(values)}"
    if not _number(node):
        raise ConfigError(f"{path}: {where}: {key} is {node!r}, which cannot be scaled")
    return f"{key}={_round(float(node) * scale)!r}"


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _round(x: float) -> float:
    """12 significant digits: 0.001 x 0.7 is 0.0007, not 0.0007000000000000001."""
    return float(f"{x:.12g}")


# -- the runs -----------------------------------------------------------------------------------

def _combinations(axes: tuple[Axis, ...], combine: str, path: Path):
    if combine == "product":
        return itertools.product(*(a.points for a in axes))
    if combine == "zip":
        sizes = {len(a.points) for a in axes}
        if len(sizes) > 1:
            raise ConfigError(f"{path}: combine = \"zip\" needs axes of one length; they have "
                              + ", ".join(f"{a.name} {len(a.points)}" for a in axes))
        return zip(*(a.points for a in axes))
    raise ConfigError(f"{path}: [campaign] combine = {combine!r}: give \"product\" or \"zip\"")


def _expand(head: dict, axes: tuple[Axis, ...], path: Path, config: Path, base):
    mode = head.get("mode", "simulate")
    if mode not in MODES:
        raise ConfigError(f"{path}: [campaign] mode = {mode!r}: give one of {', '.join(MODES)}")
    fixed = _fixed_overrides(head, path)
    defaults = {name: _setting(name, head[name], path, "[campaign]") for name in RUN_SETTINGS if name in head}
    seen: set[str] = set()
    for index, points in enumerate(_combinations(axes, head.get("combine", "product"), path)):
        settings = dict(defaults)
        settings.update({a.name: p.setting for a, p in zip(axes, points) if p.setting is not None})
        overrides = fixed + tuple(o for p in points for o in p.overrides)
        run_config = Path(settings.pop(CONFIG_AXIS, config))
        if mode == "simulate" and any(k in settings for k in LOCKSTEP_ONLY):
            raise ConfigError(f"{path}: {', '.join(k for k in LOCKSTEP_ONLY if k in settings)} need mode = \"lockstep\"")
        cfg = load_config(run_config, overrides)  # a bad key or value: said now, before any run
        labels = tuple((a.name, p.label) for a, p in zip(axes, points))
        yield RunSpec(
            index=index, run_id=_unique(_slug(labels) or "run", index, seen), labels=labels, mode=mode,
            controller=settings.get("controller", "eso-nftsm"),
            scenario=settings.get("scenario") or str((run_config.parent / cfg.simulation.scenario).resolve()),
            rate_hz=float(settings.get("rate_hz", cfg.loop.rate_hz)),
            duration_s=float(head.get("duration_s", base.trajectory.duration_s)), config=str(run_config),
            link=settings.get("link", "serial"), faults=tuple(settings.get("fault", ())),
            latency_ms=settings.get("latency_ms"), overrides=overrides, recording=bool(head.get("recordings", False)))


def _slug(labels) -> str:
    text = "-".join(label for _, label in labels)
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("_")[:120]


def _unique(slug: str, index: int, seen: set[str]) -> str:
    run_id = slug if slug not in seen else f"{slug}-{index}"
    seen.add(run_id)
    return run_id
