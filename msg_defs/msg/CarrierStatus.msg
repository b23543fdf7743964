# One carrier's part of a MissionStatus (see MissionStatus.msg).

string carrier_id
# Passengers the carrier started the mission with.
uint32 passengers
# Passengers it still holds by the planner's count.
uint32 passengers_remaining
# Stages at which a deployment was commanded, ascending.
uint32[] deployed_stages
# True while the carrier is lost (missed a stage_timeout and has not reported since).
bool lost
# The planner's expected reward for this carrier at its last decision (NaN when unknown).
float64 expected_reward
# Stages the carrier decided itself and announced on the fleet topic (hybrid mode), ascending.
uint32[] local_stages
# Stages whose commanded decision did not happen: the carrier's announcement overrode it, ascending.
uint32[] overridden_stages
# True once the carrier's mission has ended (a DecisionPoint with last=true): no later stage is
# planned for it, and its passengers_remaining stay aboard (reported, not lost).
bool ended
