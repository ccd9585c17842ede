"""`mobets tune`: search the gains with Optuna against a stated objective over a campaign's runs.

Each trial is the campaign's runs (its axes: scenarios, controllers, rates) with the
trial's values added as configuration changes, on the same engines as a sweep. The
objective, smaller is better, is the campaign file's `[tune]`:

    worst over the runs of  (steady RMS error, mm            if the run converged
                             not_converged_mm + its RMS, mm  if it did not)
    + chattering_weight_mm x the runs' mean arm chattering (N m/period)
    + eso_weight_mm x the runs' mean ESO disturbance error (a ratio; none without an ESO)

The study lives in Optuna's storage (DIR/study.db, SQLite), so a second call goes on
where the first stopped; the best values are written as a configuration file
(DIR/tuned.toml) that `--config` takes.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

from mobets.campaign.engines import Engine, EngineError
from mobets.campaign.spec import Campaign, RunSpec, read_campaign_file, toml_value
from mobets.core.config import ConfigError, load_config

TUNE_KEYS = ("trials", "chattering_weight_mm", "eso_weight_mm", "not_converged_mm", "seed", "space")
STUDY_FILE, TUNED_FILE = "study.db", "tuned.toml"
ARM = ("1", "2", "3")


@dataclass(frozen=True)
class Dimension:
    key: str  # a configuration key, dotted
    low: float
    high: float
    log: bool = False


@dataclass(frozen=True)
class TuneSpec:
    space: tuple[Dimension, ...]
    trials: int = 50
    chattering_weight_mm: float = 0.0
    eso_weight_mm: float = 0.0
    not_converged_mm: float = 10.0
    seed: int = 1


@dataclass(frozen=True)
class TuneResult:
    best_value: float
    best_params: dict[str, float]
    trials_run: int
    trials_total: int
    tuned_config: Path
    wall_s: float


def load_tune(campaign: Campaign) -> TuneSpec:
    table = read_campaign_file(campaign.path).get("tune")
    where = f"{campaign.path}: [tune]"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: the campaign has no [tune] table; give [tune.space] with the keys to search")
    unknown = sorted(set(table) - set(TUNE_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {', '.join(TUNE_KEYS)}")
    space = table.get("space")
    if not isinstance(space, dict) or not space:
        raise ConfigError(f"{where}: give [tune.space], e.g. \"eso.w0\" = {{ low = 2.0, high = 40.0, log = true }}")
    dims = tuple(_dimension(k, v, where) for k, v in space.items())
    for d in dims:  # each bound must be a value the configuration takes: said now, not at trial 40
        for bound in (d.low, d.high):
            load_config(campaign.runs[0].config, campaign.fixed_overrides + (f"{d.key}={bound!r}",))
    numbers = {k: table[k] for k in TUNE_KEYS[:5] if k in table}
    for k, v in numbers.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise ConfigError(f"{where}: {k} = {v!r}: give a number >= 0")
    return TuneSpec(dims, **{k: (int(v) if k in ("trials", "seed") else float(v)) for k, v in numbers.items()})


def _dimension(key: str, value, where: str) -> Dimension:
    if not isinstance(value, dict) or set(value) - {"low", "high", "log"} or not {"low", "high"} <= set(value):
        raise ConfigError(f"{where}: space {key!r}: give {{ low = ..., high = ... [, log = true] }}")
    low, high, log = value["low"], value["high"], bool(value.get("log", False))
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (low, high)) or not low < high:
        raise ConfigError(f"{where}: space {key!r}: low and high are numbers with low < high")
    if log and low <= 0:
        raise ConfigError(f"{where}: space {key!r}: a log range needs low > 0")
    return Dimension(key, float(low), float(high), log)


# -- the objective ------------------------------------------------------------------------------

def run_score(row: dict, tune: TuneSpec) -> float:
    """One run's part of the objective, in mm."""
    if row["status"] != "done" or row.get("ee_rms_mm") is None:
        return math.inf  # a run that could not run is no candidate
    steady = row.get("steady_rms_mm")
    if row.get("converged") and steady is not None:
        return float(steady)
    return tune.not_converged_mm + float(row["ee_rms_mm"])


def objective(rows: list[dict], tune: TuneSpec) -> float:
    worst = max(run_score(r, tune) for r in rows)
    chattering = [sum(r[f"chattering_{j}"] for j in ARM) / len(ARM) for r in rows if r.get("chattering_1") is not None]
    eso = [r["eso_error"] for r in rows if r.get("eso_error") is not None]
    return worst + tune.chattering_weight_mm * _mean(chattering) + tune.eso_weight_mm * _mean(eso)


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else 0.0


# -- the study ----------------------------------------------------------------------------------

def tune_campaign(campaign: Campaign, tune: TuneSpec, out_root: Path, engine: Engine, trials: int | None = None,
                  say=lambda line: None) -> TuneResult:
    import time

    optuna = _optuna()
    out_root.mkdir(parents=True, exist_ok=True)
    storage = f"sqlite:///{(out_root / STUDY_FILE).resolve()}"
    study = optuna.create_study(study_name=campaign.name, storage=storage, load_if_exists=True, direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=tune.seed))
    total = trials if trials is not None else tune.trials
    done_before = len([t for t in study.trials if t.state.is_finished()])
    start = time.monotonic()
    batch = max(1, engine.workers // len(campaign.runs))  # trials at once: the engine's workers filled
    while len([t for t in study.trials if t.state.is_finished()]) < total:
        left = total - len([t for t in study.trials if t.state.is_finished()])
        asked = [study.ask() for _ in range(min(batch, left))]
        specs = {t.number: _trial_runs(campaign, t, tune) for t in asked}
        trial_of = {s.run_id: n for n, runs in specs.items() for s in runs}
        rows: dict[int, list[dict]] = {n: [] for n in specs}
        for r in engine.rows([s for runs in specs.values() for s in runs], out_root):
            rows[trial_of[r["run"]]].append(r)
        for t in asked:
            value = objective(rows[t.number], tune)
            study.tell(t, value if math.isfinite(value) else None,
                       state=None if math.isfinite(value) else optuna.trial.TrialState.FAIL)
            say(f"trial {t.number}: {value:.4g} with {_params_text(t.params)}")
    best = study.best_trial
    tuned = write_tuned(campaign, best.params, out_root / TUNED_FILE, best.value, len(study.trials))
    return TuneResult(best.value, dict(best.params), len(study.trials) - done_before, len(study.trials), tuned,
                      time.monotonic() - start)


def _optuna():
    try:
        import optuna
    except ImportError:
        raise EngineError("mobets tune needs Optuna: pip install 'mobets[tune]'") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def _trial_runs(campaign: Campaign, trial, tune: TuneSpec) -> list[RunSpec]:
    values = {d.key: trial.suggest_float(d.key, d.low, d.high, log=d.log) for d in tune.space}
    extra = tuple(f"{k}={toml_value(float(f'{v:.6g}'))}" for k, v in values.items())
    return [replace(s, run_id=f"trial{trial.number:04d}-{s.run_id}", overrides=s.overrides + extra)
            for s in campaign.runs]


def _params_text(params: dict) -> str:
    return ", ".join(f"{k} = {v:.4g}" for k, v in params.items())


def write_tuned(campaign: Campaign, params: dict[str, float], path: Path, value: float, trials: int) -> Path:
    """The campaign's base configuration with the best values: a file `--config` takes."""
    from mobets.provenance import resolved_toml

    first = campaign.runs[0]
    best = tuple(f"{k}={toml_value(float(f'{v:.6g}'))}" for k, v in params.items())
    cfg = load_config(first.config, campaign.fixed_overrides + best)
    base_dir = Path(first.config).parent
    scenario = os.path.relpath((base_dir / cfg.simulation.scenario).resolve(), path.parent.resolve())
    cfg = cfg.model_copy(update={"simulation": cfg.simulation.model_copy(update={"scenario": scenario})})
    head = (f"# mobets tune {campaign.path.name}: the best of {trials} trials, objective {value:.4g}\n"
            + "".join(f"#   {k} = {float(f'{v:.6g}')!r}\n" for k, v in params.items())
            + f"# Run with: mobets run --emulate --config {path}\n\n")
    path.write_text(head + resolved_toml(cfg))
    return path

