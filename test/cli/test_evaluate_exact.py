"""`evaluate -a exact`: an instance too large for the exact solver, and a prior with more values than the
solver holds, are refused at once (before any solving), in one line."""

from __future__ import annotations

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.planning.planners import exact

SCENARIO = """\
carriers: [r1, r2, r3, r4]
passengers: 3
stages: 10
prior:
  family: pmf
  support: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  probs: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
overlaps:
  - [[r1, 1], [r2, 6], [r3, 8]]
  - [[r2, 2], [r3, 7], [r4, 9]]
  - [[r1, 3], [r4, 8]]
  - [[r3, 2], [r4, 5], [r1, 9]]
"""


def test_too_large_for_exact_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "big.yaml"
    path.write_text(SCENARIO)
    assert main(["evaluate", str(path), "-a", "exact", "--trials", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "too large" in err and "lookahead_ssap" in err


# Poisson(4) has more values than exact holds (10): trials sampled from it can show a value it left out.
WIDE = """\
carriers: [r1, r2, r3]
passengers: 3
stages: 16
prior: {family: poisson, lam: 4.0}
overlaps: [[[r1, 3], [r2, 7], [r3, 6]], [[r1, 6], [r3, 3]], [[r2, 10], [r3, 12]], [[r1, 12], [r2, 13]]]
"""


def test_a_prior_wider_than_the_solver_holds_exits_2_with_one_line_before_any_solve(
    tmp_path, capsys, monkeypatch
):
    def no_solve(*args, **kwargs):
        raise AssertionError("solved")

    monkeypatch.setattr(exact, "cached_solver", no_solve)
    path = tmp_path / "wide.yaml"
    path.write_text(WIDE)
    assert main(["evaluate", str(path), "-a", "exact"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (
        "marsupial-deploy evaluate: error: prior: {'family': 'poisson', 'lam': 4.0} has 29 values (carrier "
        "r1, stage 0) and the exact planner holds at most max_support=10; give a pmf of at most 10 values "
        "or a larger max_support\n"
    )
