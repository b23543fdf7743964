# decision_point_replay parameters (ROS 2 params-file format):
#   decision_point_replay --ros-args --params-file config/replay.yaml
/**/decision_point_replay:
  ros__parameters:
    bag: demo_synthetic.mcap       # .mcap / .db3 file, rosbag2 directory, or an installed recording
    output: out/deploy_commands.mcap                      # commands received ("" = not written)
    mode: lockstep                 # lockstep | clock
    rate: 1.0                      # clock mode speed factor (0 = as fast as possible)
    start_stage: 0                 # resume from this stage
    allow_partial: false           # replay the readable part of a damaged recording
    wait_for_subscribers: 120.0    # s to wait for the planner at bring-up (then: error, exit 1)
    lockstep_timeout: 30.0         # s to wait for one stage's commands
    resend_period: 5.0             # s between re-sends of unanswered points (0 = only to a new planner)
    drain_timeout: 10.0            # s to wait for outstanding commands at the end
    restamp: true                  # stamp points with the current time
    track_passengers: true         # passengers_remaining from the commands received
    mark_last: true                # each carrier's final recorded point ends its mission (last=true)
    publish_clock: true            # clock mode: publish the recorded clock on /clock
    clock_frequency: 50.0          # clock mode: /clock messages per second
