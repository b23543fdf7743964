# carrier_simulator parameters (ROS 2 params-file format):
#   carrier_simulator --ros-args --params-file config/simulator.yaml
# Pair it with deploy_planner configured for the same carriers (conflict_radius = 2 * sensing_radius).
/**/carrier_simulator:
  ros__parameters:
    carrier_ids: [c0, c1, c2]
    passengers: [3]                # one value = every carrier
    num_stages: 10
    lam: 4.0                       # mean features per sensing disk (Poisson)
    sensing_radius: 1.0            # m
    step: 2.5                      # m between decision points
    spread: 0.6                    # rad between initial headings
    turn_std: 0.25                 # rad heading noise per stage
    invalid_probability: 0.0
    seed: 0
    period: 1.0                    # s per stage (or lockstep timeout)
    lockstep: true
    start_delay: 120.0             # s at most to wait for the planner before stage 0
    exit_when_finished: true
