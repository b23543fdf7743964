# One carrier's on-robot nodes (launch/carrier_onboard.launch.py runs them in the carrier's
# namespace; every parameter and its range: docs/on_robot.md). Change the passenger names,
# the sensor offset and num_stages (= the planner's) for your carriers.
# The /**/<node> keys reach the nodes in every carrier's namespace (a bare key would reach only
# the root namespace).
/**/frontier_value_source:
  ros__parameters:
    input: 3d                 # 3d: lidar/points + odom; 2d: map + odom
    passengers: 2
    stage_rule: distance      # a route on `route` takes over when one arrives
    spacing: 2.5
    num_stages: 19
    max_range: 20.0
    sensor_x: 0.0
    sensor_y: 0.0
    sensor_z: 0.6
    resolution: 0.5
/**/passenger_release:
  ros__parameters:
    passengers: [drone_1, drone_2]
    release_topic: <passenger>/detach
    release_service: ""
    require_confirmation: false
    on_no_answer: deploy
    retry_period: 1.0
    release_deadline: 10.0
/**/carrier_planner:             # only with carrier_planner:=true (docs/decentralized.md)
  ros__parameters:
    scenario: ""                # or a scenario file fixing carriers, passengers, stages, prior, overlaps
    carrier_ids: [r1, r2, r3]
    passengers: [2]
    num_stages: 19              # = frontier_value_source's
    prior: poisson:lam=4
    overlaps: ""                # conflicts known in advance: [[[r1, 3], [r2, 3]], ...]
    seed: 0
    command_deadline: 0.0       # > 0: hybrid, follow the central planner's commands that come in time
    fleet_topic: /fleet/state
