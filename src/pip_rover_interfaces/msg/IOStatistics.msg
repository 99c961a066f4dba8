# The wheel-I/O loop's figures (rover_sim, wheel_io), on io/statistics with every
# diagnostics report of the I/O node: what diagnostics shows people, typed for the
# programs that report it (the benches).  Times in ms; NaN: not measured in this mode.

std_msgs/Header header              # stamp: the newest sample

uint64 samples
uint64 missed_samples               # deadlines the loop overran
float64 sampling_lateness_p50_ms    # sampling instant error, over the recent window
float64 sampling_lateness_p99_ms
float64 sampling_lateness_max_ms    # since the start
float64 command_latency_p50_ms      # a sample's instant to a command for it reaching the loop
float64 command_latency_p99_ms      # (both wheels pooled)
float64 command_latency_max_ms
float64 relay_delay_p50_ms          # real time: the device process to the node
float64 relay_delay_p99_ms
float64 node_round_trip_p50_ms      # real time: the node's publish to the command's arrival
float64 node_round_trip_p99_ms

string[] wheels                     # the order of the per-wheel counts: left, right
uint64[] unanswered_samples         # samples no command answered
uint64[] rejected_commands
uint64[] old_commands
uint64[] watchdog_stops
