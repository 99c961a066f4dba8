# The lock-step (fast) simulation's progress, on sim/lock_step, transient local:
# once when stepping begins, and after every tick that went on without its
# commands (a timeout makes the run depend on wall-clock timing).

std_msgs/Header header      # stamp: the tick's sample

uint64 tick                 # samples stepped so far
uint32 timeouts             # ticks stepped without both commands
