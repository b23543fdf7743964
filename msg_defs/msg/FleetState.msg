# What a carrier tells its teammates after deciding a stage, on the fleet topic (/fleet/state by
# default; best-effort, volatile): its stage, passengers left, deployments so far and its intent.
# Published by carrier_planner once per decided stage; a lost message is not sent again (the next
# one supersedes it). Fields may only be appended: recordings made elsewhere rely on this order.

std_msgs/Header header
# Sender (one of the fleet's carrier ids).
string carrier_id
# The sender's mission number, counted from 1 (~/reset_mission starts the next); carriers ignore
# teammates' messages of another mission than their own.
uint32 mission
# The last stage the sender decided (0-based).
uint32 stage
# What it did at that stage: true = deployed one passenger.
bool deploy
# True: decided locally, without a central command (an announcement the central planner must take
# as fact); false: it followed the central planner's deploy_command.
bool local
# Passengers it still carries after that stage.
uint32 passengers_remaining
# The stages <= stage at which it deployed, ascending.
uint32[] deployed_stages
# Per stage of the mission, the probability that the sender deploys there (its own rollouts; the
# base policy under the prior beyond its planning horizon); 0 at stages <= stage.
float32[] intent
# The value the sender saw at that stage (NaN when the stage was invalid for it).
float64 value
