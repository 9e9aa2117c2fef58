"""`netcatch table`: the paper's layout with the paper's numbers beside ours."""

from __future__ import annotations

from netcatch.training import table
from tests.conftest import run_cli


def fake_metrics(catch: float) -> dict:
    return {"catch_rate": catch, "evade_rate": 0.1, "timeout_rate": 0.0, "pursuer_crash_rate": 0.1,
            "evader_crash_rate": 0.0, "double_crash_rate": 0.0, "ttc_censored_mean_s": 2.5,
            "ttc_censored_std_s": 1.25}


def test_render_puts_ours_beside_the_paper():
    results = {("pp", "hover", "small"): fake_metrics(0.9), ("frpn", "apf", "large"): fake_metrics(0.5)}
    text = table.render(results, ["small", "large"], ["pp", "frpn"], ["hover", "apf"])
    lines = text.splitlines()
    pp_catch = next(line for line in lines if line.startswith("| Catch rate") and "90.0" in line)
    assert pp_catch.split("|")[2].strip() == "90.0 (96.4)"
    assert "n/a (19.5)" in pp_catch  # small APF was not run: the paper's number still shows
    assert "| Evader crash | 0.0 (-) |" in text  # the paper prints "-" against Hover
    frpn_block = text[text.index("**FRPN**"):]
    assert "50.0 (68.8)" in frpn_block and "2.50 (4.97)" in frpn_block


def test_table_rejects_a_missing_checkpoint(tmp_path):
    result = run_cli("table", "--arena", "small", "--episodes", "2", "--pursuer-checkpoint", "absent.ckpt",
                     "--out", str(tmp_path))
    assert result.returncode == 2 and "neither a heuristic" in result.stderr
