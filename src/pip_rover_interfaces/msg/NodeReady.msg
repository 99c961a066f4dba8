# Whether a node is ready for the sample loop, on graph/ready, transient local: at start,
# whenever what it waits for changes, and once more when it becomes ready.  A node is ready once each of its writers has
# matched every reader discovered on its topic, each node it waits for subscribes to one
# of its topics, and what its own work needs has come (the path planner: both wheel
# loops).  A lock-step sim steps only once the nodes it waits for say ready.

std_msgs/Header header      # stamp: the node's clock when it said so

string node                 # the node's name
bool ready
string[] waiting_for        # what it still waits for (empty once ready)
