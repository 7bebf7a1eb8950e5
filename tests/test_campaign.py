"""``dvmc campaign`` and the Dask engine: trials on a small local cluster, rows written, a re-run
skips them, failures listed with the command that reproduces them (issue 11 §3, §5)."""

from __future__ import annotations

import csv
import json
import math
import shlex

import pytest

from dvmc.cli import main
from dvmc.errors import ConfigError
from dvmc.experiments.campaign import (
    CampaignOptions,
    campaign_trial,
    draw_trial,
    parse_range,
    parse_scenarios,
    scenario_toml,
)
from dvmc.experiments.engine import Engine, run_trials


def _rows(out):
    with open(out / "trials.csv", newline="") as fh:
        return {r["trial"]: r for r in csv.DictReader(fh)}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """Three 2-robot trials of 2 s on a local cluster of 2 workers: too short to finish, so each
    is a failure (deadlocked at the time cap) listed with its command."""
    out = tmp_path_factory.mktemp("campaign")
    argv = ["campaign", "--trials", "3", "--seed", "5", "--robots", "1-2", "--humans", "0-1",
            "--scenarios", "A,B", "--max-time", "2", "--jobs", "2", "--no-progress",
            "--out", str(out)]
    assert main(argv) == 0
    return out, argv


def test_campaign_writes_one_row_per_trial(campaign):
    out, _ = campaign
    rows = _rows(out)
    assert sorted(rows) == ["t0000", "t0001", "t0002"]
    opts = CampaignOptions(out=out, trials=3, seed=5, robots=(1, 2), humans=(0, 1),
                           scenarios=("A", "B"), max_time_s=2.0)
    for i, (tid, r) in enumerate(sorted(rows.items())):
        cfg = draw_trial(opts, i)
        assert r["cell"] == cfg["cell"] == f"{r['robots']}R-{r['humans']}H-{r['scenario']}"
        assert int(r["seed"]) == cfg["seed"] and int(r["robots"]) in (1, 2)
        assert r["outcome"] == "deadlocked"  # 2 s cannot place 16 blocks
        assert "simulated-time cap" in r["deadlock_reason"]
        assert float(r["sim_time_s"]) == pytest.approx(2.0)
        assert float(r["wall_time_s"]) > 0 and int(r["blocks_total"]) == 16
        contacts = [int(r[f"contacts_{k}"]) for k in ("robot_robot", "robot_human",
                                                      "robot_table")]
        assert sum(contacts) == int(r["collisions"])  # the summary's table by kind, flattened
        if int(r["robots"]) > 1:
            assert 0 < float(r["d_min_rr_body_m"]) <= float(r["d_min_rr_m"])
        assert (out / "scenarios" / f"{tid}.toml").read_text() == scenario_toml(cfg, 2.0)
    md = (out / "summary.md").read_text()
    assert "| cell | trials | completed | deadlocked (reasons)" in md
    assert "## Failures (3)" in md
    for tid, r in rows.items():
        assert f"- {tid} (" in md and r["command"] in md  # every failure with its command


def test_rerun_skips_trials_and_extends(campaign, capsys):
    out, argv = campaign
    before = _rows(out)
    assert main(argv) == 0  # the same command: nothing left to run
    assert _rows(out) == before
    longer = [*argv]
    longer[longer.index("--trials") + 1] = "4"
    longer[longer.index("--jobs") + 1] = "1"  # the engine is not part of what is drawn
    assert main(longer) == 0
    after = _rows(out)
    assert sorted(after) == ["t0000", "t0001", "t0002", "t0003"]
    for tid in before:  # not run again: the same wall time to the millisecond
        assert after[tid]["wall_time_s"] == before[tid]["wall_time_s"]
    other = [*argv]
    other[other.index("--seed") + 1] = "6"
    capsys.readouterr()
    assert main(other) == 2  # another draw into the same folder is refused
    err = capsys.readouterr().err
    assert "--seed" in err and "use another --out" in err and "Traceback" not in err


def test_command_reproduces_the_trial(campaign):
    out, _ = campaign
    r = _rows(out)["t0001"]
    cmd = shlex.split(r["command"])
    assert cmd[:2] == ["dvmc", "run"]
    assert main([*cmd[1:], "--no-figures"]) == 0
    s = json.loads((out / "runs" / "t0001" / "summary.json").read_text())
    assert s["seed"] == int(r["seed"]) and s["robots"] == int(r["robots"])
    assert s["blocks_placed"] == int(r["blocks_placed"])
    for k in ("d_min_rr_m", "t_cross_s", "t_nm_s"):
        if r[k]:
            assert s[k] == pytest.approx(float(r[k]), abs=1e-9), k


def test_trial_failures_are_rows():
    base = {"config": {"trial": "t0009", "cell": "2R-0H-A"}, "path": "x.toml",
            "command": "dvmc run x.toml"}
    refused = campaign_trial({**base, "toml": "robots = 65\n"})
    assert refused["outcome"] == "refused" and "robots" in refused["error"]
    broken = campaign_trial({**base, "toml": "robots = = 2\n"})
    assert broken["outcome"] == "error" and broken["error"].startswith("TOMLDecodeError")
    assert broken["command"] == "dvmc run x.toml" and broken["trial"] == "t0009"


def test_engine_on_a_local_cluster_hands_back_failures():
    engine = Engine(jobs=2, progress=False)
    got = run_trials(math.sqrt, [4.0, -1.0, 9.0], engine,
                     on_error=lambda i, exc: f"{type(exc).__name__}")
    assert got == [2.0, "ValueError", 3.0]  # in the order of the tasks
    with pytest.raises(ValueError):
        run_trials(math.sqrt, [-1.0], Engine(jobs=1, progress=False))


def test_engine_refuses_a_scheduler_it_cannot_reach():
    with pytest.raises(ConfigError, match="--scheduler"):
        Engine(scheduler="localhost:8786")  # no tcp://
    with pytest.raises(ConfigError, match="cannot be reached"):
        run_trials(math.sqrt, [1.0], Engine(scheduler="tcp://127.0.0.1:9", progress=False))


def test_draws_are_per_trial_and_cover_the_ranges():
    a = CampaignOptions(out=None, trials=5, seed=3)
    b = CampaignOptions(out=None, trials=500, seed=3)
    assert [draw_trial(a, i) for i in range(5)] == [draw_trial(b, i) for i in range(5)]
    draws = [draw_trial(b, i) for i in range(500)]
    assert {d["robots"] for d in draws} == {1, 2, 3, 4}
    assert {d["humans"] for d in draws} == {0, 1, 2, 3, 4}
    assert {d["scenario"] for d in draws} == {"A", "B", "checkerboard"}
    assert all(d["humans"] > 0 for d in draws if d["scenario"] == "checkerboard")
    assert all(0.001 <= d["message_latency_s"] <= 0.015 for d in draws)
    assert len({d["seed"] for d in draws}) == 500


@pytest.mark.parametrize(("flag", "text"), [
    ("--robots", "0-3"), ("--robots", "5"), ("--robots", "x"), ("--humans", "3-1"),
    ("--humans", "-1"), ("--robots", "1-99999999999"),
])
def test_ranges_refused(flag, text):
    with pytest.raises(ConfigError) as exc:
        parse_range(flag, text, 1 if flag == "--robots" else 0, 4)
    assert exc.value.field == flag


def test_ranges_and_scenarios_parsed():
    assert parse_range("--robots", "1-4", 1, 4) == (1, 2, 3, 4)
    assert parse_range("--robots", "3,1", 1, 4) == (1, 3)
    assert parse_range("--humans", "0", 0, 4) == (0,)
    assert parse_scenarios("B,A,B") == ("B", "A")
    with pytest.raises(ConfigError, match="--scenarios"):
        parse_scenarios("A,C")
