# The true maze (ground truth), as the simulator serves it. Edge layout as WallMap.
std_msgs/Header header
string name
uint32 width
uint32 height
float64 cell_size_m
int8[] h_walls
int8[] v_walls
Cell start
Cell[] goals
