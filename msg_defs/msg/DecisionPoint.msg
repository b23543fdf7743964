# One carrier's decision point at one stage: the value of deploying a passenger here.
# Published by a carrier (or the replay/simulator node) on /<carrier_id>/decision_point.
# Fields may only be appended: recordings made elsewhere rely on this order.

std_msgs/Header header
# Carrier that reached the point (non-empty, one of the planner's carrier_ids).
string carrier_id
# 0-based stage index j < num_stages.
uint32 stage
# False when the carrier has no admissible deployment point at this stage.
bool valid
# Observed value of deploying here (e.g. frontier count); finite and >= 0 when valid.
float64 value
# Where the point is (used for overlaps via conflict_radius and for RViz markers).
geometry_msgs/Point position
# Passengers the carrier still carries before this stage's decision.
uint32 passengers_remaining
# True: the carrier's mission ends with this point (no later point will come; with valid=false,
# the mission has ended before this stage). Points recorded without the field read as false.
bool last
