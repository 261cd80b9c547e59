# What IPIV-DQN saw and decided at one step (published on /ipiv/diagnostics).
std_msgs/Header header
uint32 episode
uint32 step
# Per action: Q = v*U + (1-v)*L, the lower bound L, the upper bound U, and U - L.
float64[] q
float64[] lower
float64[] upper
float64[] width
# Acceptable interval size (raw Q units): a step is flagged when the detector's statistic
# exceeds it.
float64 ais
# The detector's statistic: widest (the widest interval, max of width; the thesis's test) or
# motion (how far the widths moved since the previous step, sum of |width - previous width|).
string detector
# This step's value of that statistic.
float64 statistic
bool flagged
# Consecutive flagged steps up to and including this one.
uint32 consecutive
# Selection mode: none, rolling, backup, rolling+backup, estimate, filtered or hybrid.
string mode
# The selection's parameters: backup acts once this step and the previous backup_after are
# flagged (K); the rolling average blends the PI midpoints of the last `window` steps (W) with
# weight `blend` (w); a flag holds `hold` steps after the detector last fired.
uint32 backup_after
uint32 window
float64 blend
uint32 hold
# What acts: ipiv (the selection above), or a reference controller: lqr, lqr+kf or lqr+ekf.
string controller
# What chose the action: ipiv, rolling, backup, vanilla (the hybrid's unflagged steps) or
# estimate (the IPIV network on the state estimate).
string used
# The policy's Kalman-filter estimate of [x, x_dot, theta, theta_dot]; empty without a filter.
float64[] estimate
# The filter restarted from this observation (episode start, or its estimate had diverged).
bool estimator_reset
# The observation had non-finite components (read as 0 before acting).
bool invalid_input
uint8 action
# The observation noise's standard deviation per dimension [x, x_dot, theta, theta_dot] the
# filter assumes after this step's observation: told (--kf-sigma S: that noise model's) or
# estimated online from its innovations, this one's included (--kf-sigma auto); empty
# without a filter.
float64[] noise_std
# Observation components the filter did not measure this step: non-finite, or (auto) frozen
# or beyond its outlier gate. A non-finite one flags the step in every mode, the others in
# the modes that act on the estimate (estimate, filtered, model-backup).
uint8 skipped
# The second flag: `flagged` says the sensor is noisy (the intervals); plant_flagged says the
# plant is not the model (the filter's learned coefficients have moved beyond 15 % of those
# identified on the training plant, by 3 of their standard deviations). False without a
# learned model (--kf-model learned, the default).
bool plant_flagged
# The learned model's coefficients [a_x, b_x, a_theta, b_theta]: x_acc = a_x*theta + b_x*F and
# theta_acc = a_theta*theta + b_theta*F, F the commanded force (N); empty without one.
float64[] plant_model
# The sensor monitor (the default agent's; USAGE.md, "The sensor monitor"): the sensor against
# its own normal, which it learns from the readings 11-40 after power-on or a reset of the
# plant. Each part's statistic and threshold: the reading's largest innovation in units of the
# normal, the largest CUSUM in units of its calibrated scale, the intervals' statistic (the
# first two NaN while the normal is learnt; all NaN without a monitor: no filter, or a
# checkpoint without its thresholds). sensor_fired names the parts above their thresholds
# (innovation, cusum, intervals). sensor_flagged: a part fired or the reading could not be used
# (missing, frozen, past the filter's gate); it changes no action (`flagged` above is what the
# selection acts on). sensor_degraded: worse than its normal since power-on (latched).
# plant_left_to_sensor: plant_flagged came after sensor_degraded since power-on (a sensor
# fault whose onset the monitor saw first, not a plant change).
float64 sensor_innovation
float64 sensor_innovation_threshold
float64 sensor_cusum
float64 sensor_cusum_threshold
float64 sensor_intervals
float64 sensor_intervals_threshold
string[] sensor_fired
bool sensor_flagged
bool sensor_degraded
bool plant_left_to_sensor
