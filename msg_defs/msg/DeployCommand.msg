# The planner's decision for one carrier at one stage, published on /<carrier_id>/deploy_command.
# Idempotent per (carrier_id, stage): a repeated command for the same pair is identical.
# Fields may only be appended: recordings made elsewhere rely on this order.

std_msgs/Header header
string carrier_id
uint32 stage
# True: deploy one passenger at this stage's decision point; False: continue.
bool deploy
# The decision point's value as the planner saw it (NaN when the stage was treated as invalid).
float64 value
# The value the planner required to deploy (SSAP threshold), NaN when not applicable.
float64 threshold
# The planner's expected reward of the mission from this state, NaN when unknown.
float64 expected_reward
# Name of the planning algorithm that decided (e.g. mcts_ssap).
string algorithm
