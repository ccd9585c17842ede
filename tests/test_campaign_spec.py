"""A campaign file read and expanded: the runs it names, what each sets, and one clear
line for each way a file can be wrong."""

from __future__ import annotations

from pathlib import Path

import pytest

from mobets.campaign.spec import load_campaign
from mobets.core.config import DEFAULT_CONFIG, ConfigError, load_config

SHIPPED = DEFAULT_CONFIG.parent / "campaigns"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_the_axes_product_names_every_combination_once(tmp_path):
    c = load_campaign(write(tmp_path, """
[campaign]
duration_s = 2.0
[axes]
controller = ["eso-nftsm", "nftsm"]
rate_hz = [100, 250.0]
"eso.w0" = [5.0, 20.0]
"""))
    assert len(c.runs) == 8
    combos = {(r.controller, r.rate_hz, r.overrides) for r in c.runs}
    assert len(combos) == 8
    assert ("nftsm", 100.0, ("eso.w0=20.0",)) in combos
    assert len({r.run_id for r in c.runs}) == 8 and all(r.duration_s == 2.0 for r in c.runs)
    assert dict(c.runs[0].labels) == {"controller": "eso-nftsm", "rate_hz": "100", "eso.w0": "5"}


def test_zip_takes_the_points_side_by_side_and_needs_one_length(tmp_path):
    c = load_campaign(write(tmp_path, """
[campaign]
combine = "zip"
[axes]
rate_hz = [50, 500]
"controller.boundary_layer" = [0.02, 0.0]
"""))
    assert [(r.rate_hz, r.overrides) for r in c.runs] == [(50.0, ("controller.boundary_layer=0.02",)),
                                                          (500.0, ("controller.boundary_layer=0.0",))]
    with pytest.raises(ConfigError, match="one length.*rate_hz 2, controller 1"):
        load_campaign(write(tmp_path, '[campaign]\ncombine = "zip"\n[axes]\nrate_hz = [50, 500]\ncontroller = ["nftsm"]\n'))


def test_scaled_gains_multiply_the_base_configuration(tmp_path):
    c = load_campaign(write(tmp_path, """
[campaign]
set = { controller = { k3 = 40.0 } }
[axes.gains]
scale = [0.5, 2.0]
keys = ["controller.k3", "eso.w0"]
"""))
    base = load_config()
    by_label = {dict(r.labels)["gains"]: r.overrides for r in c.runs}
    assert list(by_label) == ["base", "k3 x0.5", "w0 x0.5", "all x0.5", "k3 x2", "w0 x2", "all x2"]
    assert by_label["base"] == ("controller.k3=40.0",)  # [campaign] set applies to every run
    assert by_label["k3 x0.5"] == ("controller.k3=40.0", "controller.k3=20.0")  # of the campaign's base, not the file's
    assert by_label["all x2"][1:] == ("controller.k3=80.0", f"eso.w0={2 * base.eso.w0!r}")
    # and a run's configuration is what the label says
    run = next(r for r in c.runs if dict(r.labels)["gains"] == "all x2")
    cfg = load_config(run.config, run.overrides)
    assert cfg.controller.k3[0] == 80.0 and cfg.eso.w0 == 2 * base.eso.w0


def test_labelled_points_set_and_scale(tmp_path):
    c = load_campaign(write(tmp_path, """
[axes.law]
points = { sign = { set = { "controller.boundary_layer" = 0.0 } }, wide = { set = { controller = { boundary_layer = 0.02 } }, scale = { "controller.k4" = 0.5 } } }
"""))
    assert [(dict(r.labels)["law"], r.overrides) for r in c.runs] == [
        ("sign", ("controller.boundary_layer=0.0",)),
        ("wide", ("controller.boundary_layer=0.02", "controller.k4=107.5")),
    ]


def test_scenarios_by_name_or_by_path_from_the_campaign_file(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text((DEFAULT_CONFIG.parent / "scenarios" / "heavy.toml").read_text())
    c = load_campaign(write(tmp_path, '[axes]\nscenario = ["default", "mine.toml"]\n'))
    assert [Path(r.scenario) for r in c.runs] == [DEFAULT_CONFIG.parent / "scenarios" / "default.toml", mine]


def test_a_config_axis_runs_each_file_and_scales_stay_the_campaigns(tmp_path):
    other = tmp_path / "other.toml"
    other.write_text(DEFAULT_CONFIG.read_text().replace("w0 = 5.0", "w0 = 9.0").replace(
        'scenario = "scenarios/default.toml"', f'scenario = "{DEFAULT_CONFIG.parent / "scenarios" / "heavy.toml"}"'))
    c = load_campaign(write(tmp_path, f'[axes]\nconfig = ["{DEFAULT_CONFIG}", "other.toml"]\n'))
    assert [dict(r.labels)["config"] for r in c.runs] == ["mobets", "other"]
    assert [Path(r.config) for r in c.runs] == [DEFAULT_CONFIG, other]
    assert load_config(c.runs[1].config).eso.w0 == 9.0
    assert [Path(r.scenario).stem for r in c.runs] == ["default", "heavy"]  # each file's own scenario
    with pytest.raises(ConfigError, match="no configuration file 'gone.toml'"):
        load_campaign(write(tmp_path, '[axes]\nconfig = ["gone.toml"]\n'))


@pytest.mark.parametrize("text, says", [
    ('[axes]\ncontroller = ["pid"]\n', "'pid' is no controller; give one of"),
    ('[axes]\nscenario = ["nowhere"]\n', "no scenario 'nowhere'; the shipped ones are"),
    ('[axes]\nrate_hz = [0]\n', "a rate is a positive number"),
    ('[axes]\ngain = [1, 2]\n', "not an axis; give a run setting"),
    ('[axes]\n"controller.k9" = [1.0]\n', "controller.k9"),
    ('[axes]\n"eso.w0" = [-1.0]\n', "w0"),
    ('[axes.g]\nscale = [0.7]\nkeys = ["controller.nope"]\n', "'controller.nope' is no configuration key"),
    ('[axes.g]\nscale = [0.7]\nkeys = ["controller.discretization"]\n', "cannot be scaled"),
    ('[axes]\nlink = ["xbee"]\n', 'link need mode = "lockstep"'),
    ('[campaign]\nmode = "lockstep"\n[axes]\nfault = ["drop:bus=dynamixel,p=2"]\n', "drop"),
    ('[campaign]\nmode = "realtime"\n', "mode = 'realtime': give one of simulate, lockstep"),
    ('[campaign]\nrepeat = 3\n', "unknown key(s) ['repeat']"),
    ('[axis]\nrate_hz = [1]\n', "unknown table(s) ['axis']"),
    ('[axes]\nrate_hz = []\n', "non-empty list"),
    ('[axes\n', "not valid TOML"),
])
def test_a_bad_campaign_is_one_config_error_naming_the_key(tmp_path, text, says):
    with pytest.raises(ConfigError) as e:
        load_campaign(write(tmp_path, text))
    assert says in str(e.value) and "\n" not in str(e.value).strip()


def test_a_missing_campaign_file_says_where_the_shipped_ones_are(tmp_path):
    with pytest.raises(ConfigError, match="no such campaign file; the shipped ones are in configs/campaigns/"):
        load_campaign(tmp_path / "none.toml")


@pytest.mark.parametrize("path", sorted(SHIPPED.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_campaign_expands(path):
    c = load_campaign(path)
    assert c.runs and len({r.run_id for r in c.runs}) == len(c.runs)


def test_the_gains_campaign_is_the_papers_claim():
    c = load_campaign(SHIPPED / "gains-30.toml")
    gains = {dict(r.labels)["gains"] for r in c.runs}
    assert gains == {"base"} | {f"{k} x{s}" for k in ("k1", "k2", "k3", "k4", "all") for s in ("0.7", "1.3")}
    assert len(c.runs) == 2 * 2 * 11 and {r.controller for r in c.runs} == {"eso-nftsm", "nftsm"}
