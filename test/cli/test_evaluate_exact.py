"""`evaluate -a exact`: an instance too large for the exact solver is refused at once, in one line."""

from __future__ import annotations

from marsupial_deploy_ros.cli import main

SCENARIO = """\
carriers: [r1, r2, r3, r4]
passengers: 3
stages: 10
prior: {family: poisson, lam: 4.0}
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
