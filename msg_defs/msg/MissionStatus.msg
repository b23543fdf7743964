# The deploy_planner's mission state, on ~/mission_status (reliable, transient-local, depth 1):
# published again whenever anything below changes, so a late subscriber gets the current state.
# Fields may only be appended.

std_msgs/Header header
# Lifecycle state of the planner node: unconfigured, inactive, active or finalized.
string lifecycle_state
# Mission number of this node's run, counted from 1; ~/reset_mission and cleanup start the next.
uint32 mission
# The first undecided stage (num_stages once finished).
uint32 stage
uint32 num_stages
bool finished
# The planning algorithm deciding the next stage.
string algorithm
# The planner's expected reward of the mission at its last decision (NaN when unknown): the
# planner's mission estimate, or the sum of its per-carrier estimates.
float64 expected_reward
CarrierStatus[] carriers
