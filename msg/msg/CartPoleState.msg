# One CartPole-v1 state: the true state (simulator) or the perturbed one (noise injector).
std_msgs/Header header
# Episode index, from 0.
uint32 episode
# Environment steps taken in the episode before this state (the reset state has step 0).
uint32 step
# Cart position (m), cart velocity (m/s), pole angle (rad), pole angular velocity (rad/s).
float64 x
float64 x_dot
float64 theta
float64 theta_dot
# The pole fell or the cart left the track.
bool terminated
# The 500-step time limit was reached.
bool truncated
