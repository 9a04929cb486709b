"""`wlm eval -o`: the file's name says its format (a .json name gets JSON rows, not CSV), and an
episode too short to score says NaN (empty in JSON) in its rows, as the summary does, not 0."""

import csv
import json
import math

from typer.testing import CliRunner

from wlm.experiments.cli import app

runner = CliRunner()


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_a_run_too_short_to_score_says_nan_in_rows_and_summary_and_json_is_json(tmp_path):
    summaries = {}
    for name in ("e.csv", "e.json"):
        r = runner.invoke(app, ["eval", "-n", "1", "--steps", "2", "-o", str(tmp_path / name),
                                "--json"])
        assert r.exit_code == 0, r.output
        summaries[name] = json.loads(r.output.strip().splitlines()[-1])
    assert math.isnan(summaries["e.csv"]["vx_rmse"]) and math.isnan(summaries["e.csv"]["energy_per_step"])
    with open(tmp_path / "e.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and all(row["vx_rmse"] == "nan" for row in rows)
    assert all(row["energy_per_step"] == "nan" for row in rows)
    rows = _strict((tmp_path / "e.json").read_text())
    assert len(rows) == 3 and all(row["vx_rmse"] is None for row in rows)
    assert {row["case"] for row in rows} == {0, 1, 2} and rows[0]["fell"] is False
