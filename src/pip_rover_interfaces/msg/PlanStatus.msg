# The path planner's plan and how its tracking goes, on plan/status, transient local:
# on every new plan, at every change of phase and once a second of samples.
# Poses are in header.frame_id (odom); lengths in m, angles in rad.  NaN: not known.

std_msgs/Header header      # stamp: the sample it describes (before the first: the node's clock)

# --- the plan ----------------------------------------------------------------------
uint32 plan_id              # 1 for the first plan, one more for each new one
string KIND_STRAIGHT=straight
string KIND_AVOID=avoid
string KIND_STOP=stop
string kind                 # KIND_*: the goal is on a clear line, is reached around the obstacle, or the plan stops short
string message              # why the plan is what it is ('' when there is nothing to say)

geometry_msgs/Pose start
string START_PARAMETERS=parameters
string START_POSE=pose
string START_REPLAN=replan
string start_source         # START_*: initial_pose.*, the pose topic at start (a restarted planner), or the pose at a replan

geometry_msgs/Pose goal     # where the plan is meant to end
geometry_msgs/Pose end      # where its references end (short of the goal by the wheel loops' lag)
float64 length_m
float64 duration_s
uint32 samples

geometry_msgs/Polygon obstacle       # the obstacle planned around (no points: none)
float64 rover_half_width_m
float64 clearance_m                  # asked for, between the rover's side and the obstacle
float64 min_clearance_m              # of the plan's lines and arcs
float64 expected_min_clearance_m     # of the path the wheel loops are expected to drive

# --- its tracking --------------------------------------------------------------------
string tracking_mode        # closed_loop | open_loop
string phase                # plan | approach | done | stopped
float64 weight              # 1: the pose loop in force, 0: open loop
string pose_problem         # why the pose is not tracked ('' if it is)
float64 along_track_m
float64 cross_track_m
float64 heading_rad
float64 max_along_track_m
float64 max_cross_track_m
float64 max_heading_rad
uint32 limited_samples      # samples whose references the wheel-speed limits cut
uint32 replans              # replans for the cross-track error so far

int8 GOAL_UNKNOWN=-1
int8 GOAL_MISSED=0
int8 GOAL_REACHED=1
int8 goal_reached -1        # GOAL_*: within the goal tolerances at the end, or not (unknown: no pose to tell)
float64 goal_error_m
float64 goal_heading_error_rad
string stop_reason          # why the rover was stopped ('' unless phase is stopped)
bool finished               # references 0 for good and both wheels at standstill since

# --- the pose loop's design, on the wheel loops' published models (none: slow_wheel '') ---
string slow_wheel
float64 bandwidth_rad_s
float64 k_x
float64 k_y
float64 k_theta
float64 spectral_radius

uint32 pose_wait_timeouts   # samples answered without their own pose (it came later than tracking.max_pose_age_s of wall time)
