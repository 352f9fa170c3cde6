# mazebot's tri-state wall map (common/messages.py WallMap; docs/conventions.md).
# Each edge once, two edge grids, row-major:
#   h_walls[j * width + i], j in 0..height: the edge on the south side of cell (i, j)
#   v_walls[j * (width + 1) + i], i in 0..width: the edge on the west side of cell (i, j)
# header.frame_id is "map": the origin is the south-west corner of cell (0, 0).
int8 UNKNOWN=-1
int8 OPEN=0
int8 WALL=1
std_msgs/Header header
uint32 width
uint32 height
float64 cell_size_m
uint64 version
int8[] h_walls
int8[] v_walls
string sensing
