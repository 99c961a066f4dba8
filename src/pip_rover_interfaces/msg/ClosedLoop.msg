# One wheel's speed loop as its PIP controller runs it, from reference to measured
# speed (rad/s to rad/s): G(z^-1) = num(z^-1) / den(z^-1), coefficients in powers of
# z^-1 from z^0 (den[0] = 1).  Published on wheel/<side>/closed_loop, transient local:
# at start, after every redesign or change of the drive limits, and whenever the wheel
# enters or leaves standstill.  The planner designs its pose loop on it.

std_msgs/Header header      # stamp: the node's clock when it took effect

string wheel                # left | right
float64[] num
float64[] den
float64 sample_time_s
uint32 settling_samples     # 2 % settling time of a step, in samples
float64[] gains             # the gains in force, k = [f0.., g1.., -k_I]

# The highest steady speed the drive limits allow (inf: no finite limit).
float64 max_speed_rad_s

# Held at rest: the reference has been exactly 0 for standstill_after_s, the command
# is 0 and nothing integrates until the reference leaves 0.
bool standstill

# The tachometer's noise, standard deviation in rad/s, as the controller measures it from
# its model's one-step residual (NaN until it has): odometry's covariance takes it. A new
# estimate goes out when it moves by more than 10 % from the one published.
float64 speed_noise_std_rad_s
