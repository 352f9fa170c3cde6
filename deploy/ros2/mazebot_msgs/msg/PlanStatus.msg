# The planner's answer for one tick (common/messages.py Plan).
# status: "exploring", "reached" or "no_path".
# path: the cells from the robot's cell (first) to a goal cell (last); empty with no path.
# next_waypoint: the next cell centre in the map frame (metres, z = 0).
# phase: the competition task's phase (search, prove, return, speed_run, done); "" for reach.
# from_waypoint: speed run: the start of the segment being driven (a cell centre, map frame,
#   metres, z = 0); next_waypoint is its end.
std_msgs/Header header
string status
Cell[] path
geometry_msgs/Point next_waypoint
string planner
Cell cell
uint64 map_version
uint32 replans
bool diagonal
Cell arrived
string phase
geometry_msgs/Point from_waypoint
