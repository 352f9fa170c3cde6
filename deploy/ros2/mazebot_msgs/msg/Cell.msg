# A maze cell: x east, y north, (0, 0) the south-west cell.
int32 x
int32 y
