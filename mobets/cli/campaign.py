"""The campaign commands: sweep (mobets/campaign/ does the work)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from mobets import log
from mobets.exits import Exit
from mobets.signals import sigterm_as_interrupt


@click.command(short_help="Run a campaign's runs (a sweep) on this machine or a Ray cluster.")
@click.argument("campaign_file", type=click.Path(dir_okay=False, path_type=Path), metavar="CAMPAIGN.toml")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="The campaign's folder: campaign.csv, runs/<run>/, logs/. Given again, only the runs not "
                   "finished there are run.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: a process pool on this machine; ray: Ray tasks (pip install 'mobets[cluster]').")
@click.option("--address", default=None, metavar="ADDR",
              help="With --engine ray: the cluster's address (e.g. ray://head:10001, or auto) [default: a local "
                   "Ray instance].")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Runs at once [default: the CPUs here; with Ray, the cluster's].")
@click.option("--dry-run", is_flag=True, help="List the runs and what each sets; run nothing.")
def sweep(campaign_file, out_dir, engine, address, workers, dry_run) -> None:
    """Run every run a campaign file names, each into its usual folder, and write
    campaign.csv: one row per run, its axes and its metrics (configs/campaigns/ has
    examples; docs/campaigns.md the file's format)."""
    from mobets.campaign.engines import make_engine
    from mobets.campaign.spec import load_campaign
    from mobets.campaign.sweep import sweep as run_sweep

    campaign = load_campaign(campaign_file)
    if dry_run:
        click.echo("\n".join(_listing(campaign)))
        return
    chosen = make_engine(engine, address, workers)
    say = log.get()
    say.info(f"{campaign.name}: {len(campaign.runs)} runs on the {chosen.name} engine, {chosen.workers} at once")
    with sigterm_as_interrupt():  # SIGTERM as Ctrl-C: the pool stopped, the table written, exit 130
        result = run_sweep(campaign, out_dir, chosen, progress=not log.quiet() and sys.stderr.isatty())
    click.echo(f"mobets sweep: {campaign.name}: {result.ran} run, {result.resumed} already there, "
               f"{len(result.not_done)} not done, in {result.wall_s:.1f} s; the table: {result.table}")
    for line in result.not_done:
        say.warning(f"not done: {line}")
    if result.not_done:
        say.warning(f"run the same command again to run only these {len(result.not_done)}")
        sys.exit(Exit.INCOMPLETE)


def _listing(campaign) -> list[str]:
    lines = [f"{campaign.name}: {len(campaign.runs)} runs ({', '.join(a.name for a in campaign.axes)})"]
    for spec in campaign.runs:
        lines.append(f"  {spec.run_id}: {spec.mode} {spec.controller} at {spec.rate_hz:g} Hz, {spec.duration_s:g} s, "
                     f"scenario {Path(spec.scenario).stem}, config {Path(spec.config).name}" + (f", link {spec.link}" if spec.mode == "lockstep" else "")
                     + "".join(f", --fault {f}" for f in spec.faults)
                     + (f", --latency-ms {spec.latency_ms}" if spec.latency_ms else "")
                     + "".join(f", --set {o}" for o in spec.overrides))
    return lines


@click.command(short_help="Search the gains with Optuna against a campaign's objective.")
@click.argument("campaign_file", type=click.Path(dir_okay=False, path_type=Path), metavar="CAMPAIGN.toml")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="The study's folder: study.db (Optuna's storage: given again, the study goes on), tuned.toml "
                   "(the best values, for --config), runs/ (every trial's runs).")
@click.option("--trials", type=click.IntRange(min=1), default=None,
              help="Trials in the study, counting those already in it [default: the file's [tune] trials].")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: a process pool on this machine; ray: Ray tasks (pip install 'mobets[cluster]').")
@click.option("--address", default=None, metavar="ADDR", help="With --engine ray: the cluster's address.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Runs at once [default: the CPUs here; with Ray, the cluster's].")
def tune(campaign_file, out_dir, trials, engine, address, workers) -> None:
    """Search the configuration keys of the campaign file's [tune.space] with Optuna: each
    trial runs the campaign's runs with its values, scored by [tune]'s objective
    (docs/campaigns.md). Writes DIR/tuned.toml, a configuration --config takes."""
    from mobets.campaign.engines import make_engine
    from mobets.campaign.spec import load_campaign
    from mobets.campaign.tune import load_tune, tune_campaign

    campaign = load_campaign(campaign_file)
    spec = load_tune(campaign)
    chosen = make_engine(engine, address, workers)
    say = log.get()
    say.info(f"{campaign.name}: {len(campaign.runs)} runs per trial on the {chosen.name} engine, "
             f"{chosen.workers} at once")
    with sigterm_as_interrupt():
        result = tune_campaign(campaign, spec, out_dir, chosen, trials, say=say.info)
    best = ", ".join(f"{k} = {v:.4g}" for k, v in result.best_params.items())
    click.echo(f"mobets tune: {campaign.name}: {result.trials_run} trials run ({result.trials_total} in the study) in "
               f"{result.wall_s:.1f} s; best objective {result.best_value:.4g} with {best}; written to "
               f"{result.tuned_config}")
