# The policy's answer to one CartPole state.
std_msgs/Header header
uint32 episode
# The state step this command answers.
uint32 step
# 0 pushes the cart left, 1 pushes it right.
uint8 action
# The force (N) the action applies: -10 or +10.
float64 force
