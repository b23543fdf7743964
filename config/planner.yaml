# deploy_planner parameters (ROS 2 params-file format):
#   deploy_planner --ros-args --params-file config/planner.yaml
#   ros2 run marsupial_deploy_ros deploy_planner --ros-args --params-file config/planner.yaml
# Without `scenario`, carrier_ids / passengers / num_stages / prior describe the mission; with
# `scenario: <name>.yaml` (a scenario installed with the package, e.g. subt_alpha_team.yaml, or a
# path) the scenario fixes them (leave them out then). prior_recording takes a path or a name too.
# The section key /**/deploy_planner reaches the node in any namespace (-r __ns:=/fleet_a, a launch
# file's namespace); a bare `deploy_planner:` would reach only /deploy_planner.
/**/deploy_planner:
  ros__parameters:
    carrier_ids: [c0, c1, c2]
    passengers: [3, 3, 3]          # per carrier (one value = every carrier)
    num_stages: 10
    prior: "poisson:lam=4"         # or cmp:lam=3,nu=0.7, normal:mean=1,std=2, ...
    prior_recording: ""            # fit the family of `prior` to this recording's values instead
    algorithm: rollout_fleet       # any online planner (docs/planners.md): rollout_fleet | rollout_ssap | lookahead_ssap |
                                   # mcts_ssap | mcts_random | ssap | ssap_conflict | exact | exact_binned | random | ...
    iterations: 0                  # samples (rollout) / iterations (MCTS) per decision (0 = planner default)
    time_budget: 0.0               # seconds per decision (0 = none; iterations keep it deterministic)
    exploration: 0.0               # MCTS exploration constant (0 = planner default)
    conflict_radius: 2.0           # points closer than this (m) overlap
    overlaps: ""                   # or explicit overlaps as a string, e.g. "[[[c0, 3], [c1, 4]]]";
                                   # on the command line quoted inside too: -p 'overlaps:="[[[c0, 3], [c1, 4]]]"'
                                   # (the rcl parser refuses nested lists: the value must be a string)
    scenario: ""
    stage_timeout: 5.0             # s; a carrier missing then counts invalid for that stage
    seed: 0
    journal: ""                    # append-only journal for restart recovery, e.g. planner.journal
    tick_period: 0.1
    diagnostics_period: 1.0
    exit_when_finished: false
    frame_id: map
    autostart: true                # configure + activate at start (false: wait for lifecycle transitions)
    fleet_topic: /fleet/state      # carriers' FleetState: their own decisions are taken as facts ("" = off)
    command_topic: deploy_command  # hybrid mode with carrier_planner nodes: central_command
