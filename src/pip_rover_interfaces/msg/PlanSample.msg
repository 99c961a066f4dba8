# The plan at one sample, beside the wheel references the planner sends for it: where
# the plan has the rover and how it moves it there (not the references, which the pose
# loop corrects and the equaliser shapes). One per sample, on plan/sample.
std_msgs/Header header     # stamp: the sample it is for; frame_id: the plan's frame
uint32 plan_id             # the plan it is of (PlanStatus.plan_id)
float64 x                  # m, the plan's pose at the sample
float64 y                  # m
float64 yaw                # rad
float64 v                  # m/s, the plan's forward speed at the sample
float64 w                  # rad/s, the plan's turn rate at the sample
