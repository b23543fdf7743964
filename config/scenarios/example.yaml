# An example scenario: three carriers, three passengers each, ten stages.
# Run: .venv/bin/marsupial-deploy evaluate config/scenarios/example.yaml --algorithm mcts_ssap
name: example
carriers: [r1, r2, r3]
passengers: 3                        # per carrier, or {r1: 3, r2: 2, r3: 1}
stages: 10
prior: {family: poisson, lam: 4.0}   # cmp {lam, nu}; histogram {values: [...]}; pmf {support, probs}; normal {mean, std}
overlaps:                            # sets of [carrier, stage] points; or conflict_radius: 30 with positions
  - [[r1, 3], [r2, 7], [r3, 6]]
  - [[r1, 6], [r3, 3]]
observations:                        # optional; null = invalid stage (same stages in every trial)
  r1: [3, 5, 2, 7, 4, 1, 6, 3, 4, 5]
  r2: [null, 4, 6, 2, 3, 8, 5, 4, 2, 3]
  r3: [2, 3, 4, 5, 1, 9, 7, 2, null, null]
